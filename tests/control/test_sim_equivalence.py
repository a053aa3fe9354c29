"""The offline loop with the rig's health monitor gives, on a healthy run, the old loop's trajectories bit for bit.

The vcan tier compares a lockstep run on vcan0 with ``hil sim`` to the last bit, so adding the
monitor to the offline loop must leave the healthy path unchanged. The loop offline runs had before
the monitor was added (no health monitor, every channel healthy) is kept here, and only here, as the
reference the new loop is held to.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.control.laws import ControlLaw
from hil.control.registry import LAW_NAMES, make_law
from hil.reference import Reference
from hil.sim import (
    MeasureFn,
    SimResult,
    feedback_schedule,
    make_measure,
    resolve_scenario,
    run_closed_loop,
    run_scenario,
)
from plant_emulator.model import Plant

FIELDS = ("t", "theta_ref", "theta", "theta_dot", "force", "position", "pressure", "spool", "current", "healthy")


def old_loop(
    plant: Plant,
    law: ControlLaw,
    reference: Reference,
    *,
    duration_s: float,
    control_period_s: float,
    measure: MeasureFn,
) -> dict[str, np.ndarray]:
    """The offline loop before the health monitor (every channel healthy), as it was."""
    n_ticks = round(duration_s / control_period_s)
    periods, phases = feedback_schedule(control_period_s)
    n = n_ticks + 1
    rows: dict[str, list[object]] = {name: [] for name in FIELDS}
    law.reset()
    inp = law.inputs
    t0 = float(plant.time_s)

    def due(group: str, k: int) -> bool:
        return k % periods[group] == phases[group] % periods[group]

    for k in range(n):
        tk = t0 + k * control_period_s
        state = plant.state
        m = measure(state, tk)
        ref = float(reference(tk))
        inp.theta_ref_rad = ref
        inp.force_N[:] = m.force_N if due("force", k) else np.nan
        inp.position_m[:] = m.position_m if due("position", k) else np.nan
        inp.pressure_Pa[:] = m.pressure_Pa if due("pressure", k) else np.nan
        inp.spool_m[:] = m.spool_m if due("spool", k) else np.nan
        rudder_due = due("rudder", k)
        inp.rudder_angle_rad = float(m.rudder_angle_rad) if rudder_due else math.nan
        inp.rudder_rate_rad_s = float(m.rudder_rate_rad_s) if rudder_due else math.nan
        inp.healthy[:] = True
        cmd = law.step(inp).current_A.copy()
        for name, value in (
            ("t", tk),
            ("theta_ref", ref),
            ("theta", state.theta_rad),
            ("theta_dot", state.theta_dot_rad_s),
            ("force", state.force_N),
            ("position", state.position_m),
            ("pressure", state.load_pressure_Pa),
            ("spool", state.spool_m),
            ("current", cmd),
            ("healthy", inp.healthy.copy()),
        ):
            rows[name].append(value)
        if k < n - 1:
            plant.step(cmd, control_period_s)
    return {name: np.array(values) for name, values in rows.items()}


def _both(scenario: str, law: str, duration_s: float) -> tuple[dict[str, np.ndarray], SimResult]:
    setup = resolve_scenario(scenario)
    new, design = run_scenario(scenario, law, duration_s=duration_s)
    plant = Plant(setup.params, faults=setup.faults)
    plant.reset()
    old = old_loop(
        plant,
        make_law(law, design),
        setup.reference,
        duration_s=duration_s,
        control_period_s=setup.control_period_s,
        measure=make_measure(setup, setup.faults),
    )
    return old, new


@pytest.mark.parametrize("law", LAW_NAMES)
def test_healthy_paper_run_is_the_old_loop_bit_for_bit(law: str) -> None:
    old, new = _both("paper", law, 0.5)
    assert new.health_events == []
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(new, name), old[name], err_msg=name)


@pytest.mark.parametrize("scenario", ["sine", "sensor_bias", "chirp"])
def test_other_fault_free_runs_are_unchanged(scenario: str) -> None:
    old, new = _both(scenario, "paper", 0.3)
    assert new.health_events == []
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(new, name), old[name], err_msg=name)


def test_the_comparison_can_fail_when_the_monitor_acts() -> None:
    """On a fault the monitor detects, the new loop leaves the old one (the equality above is not vacuous)."""
    old, new = _both("silent_channel", "paper", 0.5)
    assert new.failed_channels
    assert not np.array_equal(new.healthy, old["healthy"])


def test_run_closed_loop_rejects_a_too_short_run() -> None:
    from hil.sim import SimError

    setup = resolve_scenario("paper")
    plant = Plant(setup.params)
    plant.reset()
    with pytest.raises(SimError, match="shorter than one control period"):
        run_closed_loop(
            plant,
            make_law("paper", run_scenario("paper", "paper", duration_s=0.001)[1]),
            setup.reference,
            duration_s=1e-4,
            control_period_s=1e-3,
        )
