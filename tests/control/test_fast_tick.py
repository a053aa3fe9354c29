"""``ControlLaw.step`` (the compiled kernel) gives the results of the slow reference implementation.

``reference_law.ReferenceControlLaw`` is the law as it was before the tick was fused
(one numpy call per operation); ``test_law_kernel.py`` holds the kernel to the fused numpy
tick ``ControlLaw.step_reference`` as well. Both run on the same inputs, tick by tick, and in the
offline closed loop; currents, estimates and trajectories must agree to 1e-12 relative
(only the summation order of a few products differs); quantities behind the stiff
attachment in the closed loop to the rounding floor of the reference itself.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from hil.control.design import ControllerDesign, build_design
from hil.control.laws import ControlLaw
from hil.control.registry import _FEATURES, LAW_NAMES, settings_for_law
from hil.params import RigParameters
from hil.sim import SimResult, make_measure, resolve_scenario, run_closed_loop
from tests.control.reference_law import ReferenceControlLaw

PARAMS = RigParameters.paper()
RTOL = 1e-12
OUTPUT_FIELDS = (
    "current_A",
    "current_unsaturated_A",
    "x_hat",
    "x_ref",
    "control_error",
    "sync_error",
    "sliding_error",
    "sigma",
    "switching_A",
    "z_A",
    "force_eq_A",
)


def _pair(law: str, design: ControllerDesign) -> tuple[ReferenceControlLaw, ControlLaw]:
    sync, force_eq = _FEATURES[law]
    return (
        ReferenceControlLaw(design, law, sync=sync, force_eq=force_eq),
        ControlLaw(design, law, sync=sync, force_eq=force_eq),
    )


def _close(a: Any, b: Any, scale: Any = None) -> None:
    """``|b - a| <= RTOL (|a| + scale)``; ``scale``: the quantity's natural size (default ``max |a|``)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if scale is None:
        scale = float(np.max(np.abs(a))) if a.size else 0.0
    bound = RTOL * (np.abs(a) + np.asarray(scale, dtype=float))
    worst = float(np.max(np.abs(b - a) - bound)) if a.size else 0.0
    assert worst <= 0.0, f"differs beyond {RTOL:g} relative: {b} vs {a}"


# Settings that reach every branch of the tick: boundary layer and pure sign, both
# readings, a scalar k, a saturating command.
VARIANTS: dict[str, dict[str, Any]] = {
    "default": {},
    "pure-sign": {"boundary_layer": 0.0, "h": 0.01},
    "literal-ks": {"reading": "literal", "k_s": 2.0},
}


@pytest.mark.parametrize("variant", sorted(VARIANTS))
@pytest.mark.parametrize("law", LAW_NAMES)
def test_tick_matches_reference_with_faults_missing_samples_and_limits(law: str, variant: str) -> None:
    design = build_design(PARAMS, 1e-3, settings_for_law(law, VARIANTS[variant]))
    reference, fast = _pair(law, design)
    state = design.for_n(3).model.state_scale  # envelope of each state: the size rounding is relative to
    limit = design.settings.current_limit_A
    scales = {"current_A": limit, "current_unsaturated_A": limit, "switching_A": limit, "z_A": limit}
    scales.update({"force_eq_A": limit, "sigma": 1.0})
    rng = np.random.default_rng(7)
    r = PARAMS.rudder.lever_arm
    stiffness = PARAMS.channels[0].stiffness
    for k in range(400):
        theta = 0.02 * np.sin(k * 0.01) + 1e-4 * rng.standard_normal()
        x = r * theta + 1e-6 * rng.standard_normal(3)
        force = stiffness * (x - r * theta) + 5.0 * rng.standard_normal(3)
        healthy = np.ones(3, dtype=bool)
        if 120 <= k < 160:
            healthy[1] = False  # a channel out, then re-admitted
        if 200 <= k < 210:
            healthy[:] = [False, False, True]
        if 250 <= k < 253:
            healthy[:] = False
        for law_obj in (reference, fast):
            inp = law_obj.inputs
            inp.theta_ref_rad = 0.05 if k < 300 else 1.0  # the last ticks saturate
            inp.position_m[:] = x
            inp.force_N[:] = force
            if k % 7 == 3:
                inp.force_N[k % 3] = np.nan  # a sample that did not arrive
            if k % 11 == 5:
                inp.position_m[(k + 1) % 3] = np.nan
            inp.rudder_rate_rad_s = 0.1 if k % 4 == 0 else np.nan
            inp.rudder_angle_rad = theta if k % 4 == 0 else np.nan
            inp.pressure_Pa[:] = 1e5 if k % 4 == 0 else np.nan
            inp.spool_m[:] = 1e-6 if k % 10 == 0 else np.nan
            inp.healthy[:] = healthy
        ref_out = reference.step(reference.inputs)
        fast_out = fast.step(fast.inputs)
        assert fast_out.n_active == ref_out.n_active
        np.testing.assert_array_equal(fast_out.saturated, ref_out.saturated)
        for name in OUTPUT_FIELDS:
            _close(getattr(ref_out, name), getattr(fast_out, name), scales.get(name, state))
        _close(reference.state_vector(), fast.state_vector(), fast.state_scale())
    assert np.any(fast.outputs.saturated)


def _run(law_obj: Any, setup: Any, duration_s: float, healthy: Any) -> SimResult:
    from plant_emulator.faults import FaultSet
    from plant_emulator.model import Plant

    faults = setup.faults if setup.faults is not None else FaultSet()
    plant = Plant(setup.params, faults=faults)
    plant.reset()
    return run_closed_loop(
        plant,
        law_obj,
        setup.reference,
        duration_s=duration_s,
        control_period_s=setup.control_period_s,
        measure=make_measure(setup, faults),
        healthy=healthy,
    )


@pytest.mark.parametrize("law", LAW_NAMES)
def test_sim_trajectories_match_reference(law: str) -> None:
    setup = resolve_scenario("paper")
    design = build_design(setup.params, setup.control_period_s, settings_for_law(law))
    reference, fast = _pair(law, design)

    def healthy(k: int) -> np.ndarray:
        return np.array([True, not 150 <= k < 200, True])  # channel 2 out for 50 ms

    a = _run(reference, setup, 0.3, healthy)
    b = _run(fast, setup, 0.3, healthy)
    for name in ("theta", "position", "spool"):
        _close(getattr(a, name), getattr(b, name))
    # Force, pressure, rate and current sit behind the 4e8 N/m attachment stiffness: in the
    # reference itself, ONE 1-ulp change of one tick's current moves them by 7e-12 of their
    # peak (measured, law paper). Closer than that only bit-for-bit would be.
    for name in ("theta_dot", "force", "pressure", "current"):
        ref = getattr(a, name)
        assert float(np.max(np.abs(getattr(b, name) - ref))) <= 2e-11 * float(np.max(np.abs(ref)))
    assert abs(b.theta[-1] - 0.05) < 0.005  # the run did move the rudder
