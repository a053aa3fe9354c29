"""Closed-loop floors in the paper scenario (nonlinear plant, offline loop, the rig's command latency).

Floors (issue 13): every law settles within 1 %; the best law cuts the peak force spread
against ``none`` at least 10x, the best of the paper's family at least 5x; the paper's law
as written (scalar ``k``) does not cut it (``k`` cancels inside the boundary layer); with
a 10 um position-sensor bias on one channel force equalisation leaves a static spread at
least 50x smaller than ``none``. The plant applies every command
``DEFAULT_COMMAND_LATENCY_S`` after its sample (:class:`hil.analysis.compare.CommandLatencyPlant`).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import pytest

from hil.analysis.compare import run_law
from hil.control.registry import LAW_NAMES
from hil.params import DEFAULT_COMMAND_LATENCY_S
from hil.scenario import load_scenario

BIAS_M = 10e-6


@functools.cache
def _metrics(law: str, bias: bool) -> dict[str, Any]:
    extra: tuple[Any, ...] = ()
    if bias:
        from plant_emulator.faults import SensorBias

        extra = (SensorBias("position", 0, BIAS_M),)
    scenario = load_scenario("paper")
    if extra:
        scenario = dataclasses.replace(scenario, faults=scenario.faults.with_fault(*extra))
    run = run_law(scenario, law, duration_s=1.0 if bias else 0.5)
    assert run.metrics is not None, run.refused
    assert run.latency_s == DEFAULT_COMMAND_LATENCY_S
    return run.metrics


@pytest.mark.parametrize("law", LAW_NAMES)
def test_every_law_settles_within_one_percent(law: str) -> None:
    m = _metrics(law, False)
    ref = m["theta_ref_final_rad"]
    assert abs(m["theta_final_rad"] - ref) <= 0.01 * abs(ref)
    assert m["settling_time_s"] is not None and m["settling_time_s"] < 0.5


def _ratio(law: str) -> float:
    return float(_metrics("none", False)["peak_force_spread_N"] / _metrics(law, False)["peak_force_spread_N"])


def test_the_papers_law_as_written_does_not_cut_the_spread() -> None:
    # scalar k and exact eta: k cancels inside the boundary layer (docs/controller.md s. 5a)
    assert 0.95 <= _ratio("paper") <= 1.1


def test_the_papers_family_cuts_peak_spread_five_times() -> None:
    assert max(_ratio(law) for law in ("paper", "paper-diag", "deflection", "paper+force-eq")) >= 5.0


def test_best_law_cuts_peak_spread_ten_times() -> None:
    assert max(_ratio(law) for law in LAW_NAMES if law != "none") >= 10.0
    assert _ratio("lqr") >= 10.0


def test_position_bias_static_spread_fifty_times_smaller() -> None:
    none = _metrics("none", True)["final_force_spread_N"]
    best = _metrics("force-eq", True)["final_force_spread_N"]
    assert none > 10.0  # the bias does make the channels fight without synchronisation
    assert best * 50.0 <= none
