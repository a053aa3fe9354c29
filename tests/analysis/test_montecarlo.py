"""Monte Carlo: draws within tolerance, batch loop equal to the single-rig loop, stability rule."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hil.analysis.montecarlo import (
    CHANNEL_TOLERANCES,
    RUDDER_TOLERANCES,
    STABLE_BAND,
    LawSpread,
    draw_rigs,
    rig_stable,
    run_batch,
)
from hil.control.registry import design_law, settings_for_law
from hil.params import DEFAULT_COMMAND_LATENCY_S, ChannelParameters, RigParameters, RudderParameters
from hil.reference import Step
from hil.sim import run_scenario


def test_draws_stay_within_tolerances_and_repeat() -> None:
    rigs = draw_rigs(30, seed=3)
    nominal, rudder = ChannelParameters(), RudderParameters()
    for rig in rigs:
        for ch in rig.channels:
            for key, tol in CHANNEL_TOLERANCES.items():
                assert abs(getattr(ch, key) / getattr(nominal, key) - 1.0) <= tol + 1e-12
        for key, tol in RUDDER_TOLERANCES.items():
            assert abs(getattr(rig.rudder, key) / getattr(rudder, key) - 1.0) <= tol + 1e-12
    kqx = np.array([[c.kqx for c in r.channels] for r in rigs])
    assert kqx.std() > 0.01 * 2.8  # actually spread, not all nominal
    assert draw_rigs(30, seed=3) == rigs
    assert draw_rigs(30, seed=4) != rigs


SUBSTEP_S = 1e-4
"""The plant substep of both loops (BatchPlant's and Plant's default)."""


@pytest.mark.parametrize(
    ("law", "latency_substeps"),
    [("paper", 0), ("paper", 4), ("force-eq", 4), ("lqr", 4), ("paper", 7)],
)
def test_batch_loop_matches_single_rig_loop(law: str, latency_substeps: int) -> None:
    latency_s = latency_substeps * SUBSTEP_S
    settings = settings_for_law(law, {"command_latency_s": latency_s})
    design = design_law(law, RigParameters.paper(), 1e-3, settings).design
    single, _ = run_scenario("paper", law, duration_s=0.03, design=design, command_latency_substeps=latency_substeps)
    other = RigParameters.paper().with_channel(0, kqx=2.5)
    batch = run_batch(
        law,
        design,
        [RigParameters.paper(), other],
        Step(0.05, 0.0),
        duration_s=0.03,
        control_period_s=1e-3,
        command_latency_s=latency_s,
    )
    assert batch.force.shape == (2, single.t.size, 3)
    np.testing.assert_allclose(batch.force[0], single.force, atol=1e-6 * np.abs(single.force).max())
    np.testing.assert_allclose(batch.current[0], single.current, atol=1e-9)
    # the second rig is a different plant: different forces
    assert np.abs(batch.force[1] - batch.force[0]).max() > 10.0
    assert not batch.diverged.any()


def test_stability_rule_on_hand_made_angles() -> None:
    t = np.arange(0.0, 0.5, 1e-3)
    ref = np.full(t.size, 0.05)
    settled = 0.05 * (1.0 - np.exp(-t / 0.03))
    assert rig_stable(t, ref, settled)
    assert not rig_stable(t, ref, 0.9 * settled)  # ends 10 % short
    oscillating = settled + 0.05 * STABLE_BAND * 2 * np.sin(2 * np.pi * 50 * t)
    assert not rig_stable(t, ref, oscillating)
    diverging = settled.copy()
    diverging[-1] = np.nan
    assert not rig_stable(t, ref, diverging)


def test_summary_percentiles_over_stable_rigs() -> None:
    peaks = np.array([*np.arange(1.0, 101.0), np.nan])  # 100 stable rigs, one unstable
    s = LawSpread("x", 101, 100, peaks, peaks / 10, np.full(101, 0.2))
    m = s.summary()
    assert m["stable_share"] == pytest.approx(100 / 101)
    assert m["peak_force_spread_N"]["p50"] == pytest.approx(50.5)
    assert m["peak_force_spread_N"]["p95"] == pytest.approx(95.05)
    assert m["peak_force_spread_N"]["max"] == pytest.approx(100.0)
    assert dataclasses.asdict(s)["law"] == "x"


def test_latency_changes_the_batch_run() -> None:
    """The latency reaches the plants: the same law and rigs run differently at 0 and at 400 us."""
    design = design_law("paper", RigParameters.paper(), 1e-3, settings_for_law("paper")).design
    runs = [
        run_batch(
            "paper",
            design,
            [RigParameters.paper()],
            Step(0.05, 0.0),
            duration_s=0.02,
            control_period_s=1e-3,
            command_latency_s=latency_s,
        )
        for latency_s in (0.0, DEFAULT_COMMAND_LATENCY_S)
    ]
    # the first sample after the step: the delayed plant has had 0.4 ms less of the first command
    assert np.abs(runs[0].force[0, 1:] - runs[1].force[0, 1:]).max() > 1.0
