"""Closed-loop floors in the paper scenario (nonlinear plant, offline loop).

Floors (issue): every law settles within 1 %; the paper law and the best law cut the
peak force spread against ``none`` at least 5x; with a 10 um position-sensor bias on
one channel the best law leaves a static spread at least 50x smaller than ``none``.
"""

from __future__ import annotations

import functools
from typing import Any

import pytest

from hil.control.registry import LAW_NAMES
from hil.sim import run_scenario

BIAS_M = 10e-6


@functools.cache
def _metrics(law: str, bias: bool) -> dict[str, Any]:
    extra: tuple[Any, ...] = ()
    if bias:
        from plant_emulator.faults import SensorBias

        extra = (SensorBias("position", 0, BIAS_M),)
    result, _ = run_scenario("paper", law, duration_s=1.0 if bias else 0.5, extra_faults=extra)
    return result.metrics()


@pytest.mark.parametrize("law", LAW_NAMES)
def test_every_law_settles_within_one_percent(law: str) -> None:
    m = _metrics(law, False)
    ref = m["theta_ref_final_rad"]
    assert abs(m["theta_final_rad"] - ref) <= 0.01 * abs(ref)
    assert m["settling_time_s"] is not None and m["settling_time_s"] < 0.5


def test_paper_law_cuts_peak_spread_five_times() -> None:
    ratio = _metrics("none", False)["peak_force_spread_N"] / _metrics("paper", False)["peak_force_spread_N"]
    assert ratio >= 5.0


def test_best_law_cuts_peak_spread_five_times() -> None:
    best = min(_metrics(law, False)["peak_force_spread_N"] for law in LAW_NAMES if law != "none")
    assert _metrics("none", False)["peak_force_spread_N"] / best >= 5.0


def test_position_bias_static_spread_fifty_times_smaller() -> None:
    none = _metrics("none", True)["final_force_spread_N"]
    best = _metrics("force-eq", True)["final_force_spread_N"]
    assert none > 10.0  # the bias does make the channels fight without synchronisation
    assert best * 50.0 <= none
