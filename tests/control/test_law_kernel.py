"""The compiled law step (:func:`hil.control.kernels.law_step`) against its readable reference.

``ControlLaw.step`` is one call of the kernel; ``ControlLaw.step_reference`` is the same tick
in numpy and floats. Two laws on one design get the same inputs tick by tick, one stepped
by each; every output and the whole state must agree to 1e-12 relative (the products sum
in a different order than BLAS does), on every branch of the tick: boundary layer and pure
sign, explicit and literal reading, the linear probe, force equalisation with integration
and anti-windup at the current limit, every pattern of healthy channels (0..3 active),
channels re-initialised on re-admission, and samples that did not arrive (NaN).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hil.jit
from hil.control import kernels
from hil.control.design import ControllerDesign, build_design
from hil.control.laws import ControlLaw
from hil.control.registry import _FEATURES, LAW_NAMES, settings_for_law
from hil.params import RigParameters
from tests.compiled import dispatcher

PARAMS = RigParameters.paper()
RTOL = 1e-12
TICK_FIELDS = ("x_hat", "x_ref", "control_error", "sync_error", "sliding_error")
CURRENT_FIELDS = ("current_A", "current_unsaturated_A", "switching_A", "z_A", "force_eq_A")

# Settings that reach every branch: boundary layer (default) and pure sign, literal reading
# with a sync coefficient, force equalisation with a proportional and an integral gain.
VARIANTS: dict[str, dict[str, Any]] = {
    "default": {},
    "pure-sign": {"boundary_layer": 0.0, "h": 0.01},
    "literal-ks": {"reading": "literal", "k_s": 2.0},
    "pi-force": {"kp_force": 1e-5, "ki_force": 5e-3, "boundary_layer": 0.0, "h": 0.01},
}

_DESIGNS: dict[tuple[str, str], ControllerDesign] = {}


def _design(law: str, variant: str) -> ControllerDesign:
    key = (law, variant)
    if key not in _DESIGNS:
        _DESIGNS[key] = build_design(PARAMS, 1e-3, settings_for_law(law, VARIANTS[variant]))
    return _DESIGNS[key]


def _pair(law: str, variant: str) -> tuple[ControlLaw, ControlLaw]:
    sync, force_eq = _FEATURES[law]
    design = _design(law, variant)
    return (
        ControlLaw(design, law, sync=sync, force_eq=force_eq),
        ControlLaw(design, law, sync=sync, force_eq=force_eq),
    )


def _close(name: str, a: Any, b: Any, scale: Any) -> None:
    """``|b - a| <= RTOL (|a| + scale)`` elementwise, NaN only where the reference has NaN."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    np.testing.assert_array_equal(np.isnan(b), np.isnan(a), err_msg=f"{name}: NaN pattern differs")
    ok = ~np.isnan(a)
    bound = RTOL * (np.abs(a[ok]) + np.broadcast_to(np.asarray(scale, dtype=float), a.shape)[ok])
    excess = np.abs(b[ok] - a[ok]) - bound
    assert not excess.size or float(excess.max()) <= 0.0, f"{name}: kernel {b} vs reference {a}"


def _assert_same(reference: ControlLaw, fast: ControlLaw) -> None:
    ref, out = reference.outputs, fast.outputs
    assert out.n_active == ref.n_active
    state = reference.design.for_n(3).model.state_scale
    limit = reference.current_limit_A
    for name in TICK_FIELDS:
        _close(name, getattr(ref, name), getattr(out, name), state)
    for name in CURRENT_FIELDS:
        _close(name, getattr(ref, name), getattr(out, name), limit)
    _close("sigma", ref.sigma, out.sigma, 1.0)
    if ref.n_active:
        np.testing.assert_array_equal(out.saturated, ref.saturated)
    _close("state", reference.state_vector(), fast.state_vector(), reference.state_scale())
    if not reference._integrating:  # otherwise part of the state vector
        np.testing.assert_array_equal(fast._force_integral, reference._force_integral)
    np.testing.assert_array_equal(fast._flags, reference._flags)
    _close("command", reference._command, fast._command, 1.0)


def _feed(law_obj: ControlLaw, k: int, healthy: Any, rng_values: dict[str, Any], theta_ref: float) -> None:
    inp = law_obj.inputs
    inp.theta_ref_rad = theta_ref
    inp.position_m[:] = rng_values["x"]
    inp.force_N[:] = rng_values["force"]
    if k % 7 == 3:
        inp.force_N[k % 3] = np.nan  # a sample that did not arrive
    if k % 11 == 5:
        inp.position_m[(k + 1) % 3] = np.nan
    inp.rudder_rate_rad_s = 0.1 if k % 4 == 0 else np.nan
    inp.rudder_angle_rad = rng_values["theta"] if k % 4 == 0 else np.nan
    inp.pressure_Pa[:] = 1e5 if k % 4 == 0 else np.nan
    inp.pressure_Pa[k % 3] = np.nan
    inp.spool_m[:] = 1e-6 if k % 10 == 0 else np.nan
    inp.healthy[:] = healthy


def _run_pair(law: str, variant: str, schedule: Any, ticks: int, seed: int = 7) -> tuple[ControlLaw, ControlLaw]:
    reference, fast = _pair(law, variant)
    rng = np.random.default_rng(seed)
    r = PARAMS.rudder.lever_arm
    stiffness = PARAMS.channels[0].stiffness
    saturated_seen = False
    for k in range(ticks):
        theta = 0.02 * np.sin(k * 0.01) + 1e-4 * rng.standard_normal()
        x = r * theta + 1e-6 * rng.standard_normal(3)
        values = {"theta": theta, "x": x, "force": stiffness * (x - r * theta) + 50.0 * rng.standard_normal(3)}
        theta_ref = 0.05 if k < ticks - 100 else 1.0  # the last ticks saturate the current
        for law_obj in (reference, fast):
            _feed(law_obj, k, schedule(k), values, theta_ref)
        reference.step_reference(reference.inputs)
        fast.step(fast.inputs)
        _assert_same(reference, fast)
        saturated_seen |= bool(np.any(fast.outputs.saturated))
    assert saturated_seen
    return reference, fast


PATTERNS = [np.array([bool(bits >> n & 1) for n in range(3)]) for bits in range(8)]


def _every_pattern(k: int) -> Any:
    """All healthy for a while, then every pattern of healthy channels (none included) in turn."""
    if k < 100 or k >= 340:
        return PATTERNS[7]
    return PATTERNS[(k - 100) // 30]


@pytest.mark.parametrize("variant", sorted(VARIANTS))
@pytest.mark.parametrize("law", LAW_NAMES)
def test_kernel_matches_reference_on_every_pattern_with_missing_samples_and_limits(law: str, variant: str) -> None:
    _, fast = _run_pair(law, variant, _every_pattern, 480)
    if fast._integrating:
        assert np.any(fast._force_integral != 0.0)  # the integral did act


def test_anti_windup_freezes_the_integral_in_the_kernel_as_in_the_reference() -> None:
    """A large force spread at the current limit: the reference freezes at least one integral."""
    reference, fast = _pair("force-eq", "pi-force")
    frozen = 0
    for k in range(130):  # open loop (no plant): the estimates leave their envelope if run much longer
        for law_obj in (reference, fast):
            inp = law_obj.inputs
            inp.theta_ref_rad = 1.0  # drives every channel into the limit
            inp.position_m[:] = 0.0
            inp.force_N[:] = (3e4, -3e4, 0.0) if k > 10 else 0.0
            inp.pressure_Pa[:] = np.nan
            inp.spool_m[:] = np.nan
            inp.rudder_rate_rad_s = np.nan
            inp.healthy[:] = True
        before = reference._force_integral.copy()
        reference.step_reference(reference.inputs)
        fast.step(fast.inputs)
        _assert_same(reference, fast)
        spread = reference.inputs.force_N - reference.inputs.force_N.mean()
        moved = reference._force_integral - before
        expected = spread * reference.period_s
        frozen += int(np.any(np.abs(moved - (expected - expected.mean())) > 1e-9 * np.abs(expected).max()))
    assert np.all(fast.outputs.saturated)
    assert frozen > 0


@pytest.mark.parametrize("variant", ["default", "pure-sign"])
def test_linear_probe_in_the_kernel_as_in_the_reference(variant: str) -> None:
    reference, fast = _pair("paper+force-eq", variant)
    for law_obj in (reference, fast):
        law_obj.linear_probe = True
    _run_pair_probe(reference, fast)
    if variant == "pure-sign":
        assert np.all(fast.outputs.switching_A == 0.0)  # the pure sign has no linear part


def _run_pair_probe(reference: ControlLaw, fast: ControlLaw) -> None:
    rng = np.random.default_rng(3)
    state = rng.standard_normal(reference.state_vector().shape) * reference.state_scale() * 1e-3
    healthy = np.array([True, False, True])
    for law_obj in (reference, fast):
        law_obj.set_state_vector(state, healthy)
        inp = law_obj.inputs
        inp.theta_ref_rad = 0.0
        inp.position_m[:] = 1e-6
        inp.force_N[:] = 10.0
        inp.pressure_Pa[:] = np.nan
        inp.spool_m[:] = np.nan
        inp.rudder_rate_rad_s = np.nan
        inp.healthy[:] = healthy
    for _ in range(5):
        reference.step_reference(reference.inputs)
        fast.step(fast.inputs)
        _assert_same(reference, fast)


@settings(max_examples=25, deadline=None)
@given(
    law=st.sampled_from(LAW_NAMES),
    variant=st.sampled_from(sorted(VARIANTS)),
    patterns=st.lists(st.integers(0, 7), min_size=1, max_size=12),
    seed=st.integers(0, 2**16),
)
def test_kernel_matches_reference_on_any_sequence_of_patterns(
    law: str, variant: str, patterns: list[int], seed: int
) -> None:
    """Any sequence of healthy patterns (each held 5 ticks): re-initialisations in any order."""
    reference, fast = _pair(law, variant)
    rng = np.random.default_rng(seed)
    for k in range(5 * len(patterns)):
        values = {
            "theta": 1e-3 * rng.standard_normal(),
            "x": 1e-4 * rng.standard_normal(3),
            "force": 1e3 * rng.standard_normal(3),
        }
        theta_ref = 0.05 * rng.standard_normal()
        for law_obj in (reference, fast):
            _feed(law_obj, k + seed, PATTERNS[patterns[k // 5]], values, theta_ref)
        reference.step_reference(reference.inputs)
        fast.step(fast.inputs)
        _assert_same(reference, fast)


def test_the_kernel_writes_into_bound_telemetry_buffers() -> None:
    """Buffers bound as views of one telemetry row receive the outputs; nothing is copied after."""
    reference, fast = _pair("paper+force-eq", "default")
    row = np.full(200, np.nan)
    tick_rows = row[10 : 10 + 78].reshape(13, 6)
    out_rows = row[100 : 100 + 18].reshape(6, 3)
    fast.bind_output_buffers(tick_rows, out_rows)
    for k in range(50):
        values = {"theta": 0.0, "x": np.full(3, 1e-5), "force": np.array([10.0, -5.0, 2.0]) * k}
        for law_obj in (reference, fast):
            _feed(law_obj, k, PATTERNS[7], values, 0.05)
        reference.step_reference(reference.inputs)
        fast.step(fast.inputs)
        _assert_same(reference, fast)
    np.testing.assert_array_equal(row[10:88].reshape(13, 6), fast.tick_rows)
    np.testing.assert_array_equal(row[100:103], fast.outputs.current_A)
    assert np.shares_memory(fast.outputs.current_A, row)
    _close("row currents", reference.outputs.current_A, row[100:103], reference.current_limit_A)
    assert np.isnan(row[:10]).all() and np.isnan(row[118:]).all()  # nothing written outside the views


def test_after_warm_up_a_law_step_compiles_nothing_new() -> None:
    took = hil.jit.warm_up()
    assert kernels.__name__ in took
    step, step_from = dispatcher(kernels.law_step), dispatcher(kernels.law_step_from)
    compiled = list(step.signatures), list(step_from.signatures)
    assert all(compiled)
    from hil.control.laws import LawInputs

    callers_own = LawInputs()  # as the controller node keeps its own
    for law in LAW_NAMES:
        sync, force_eq = _FEATURES[law]
        law_obj = ControlLaw(_design(law, "default"), law, sync=sync, force_eq=force_eq)
        row = np.zeros(200)
        law_obj.bind_output_buffers(row[:78].reshape(13, 6), row[78:96].reshape(6, 3))
        inp = law_obj.inputs
        inp.theta_ref_rad = 0.05
        inp.position_m[:] = 1e-4
        inp.force_N[:] = 100.0
        law_obj.step(inp)
        law_obj.linear_probe = True
        law_obj.step(inp)
        assert np.isfinite(law_obj.outputs.current_A).all()
        callers_own.position_m[:] = 1e-4
        callers_own.force_N[:] = 100.0
        law_obj.step(callers_own)
        assert np.isfinite(law_obj.outputs.current_A).all()
    assert (list(step.signatures), list(step_from.signatures)) == compiled


def test_inputs_not_in_the_laws_buffers_are_copied_in_first() -> None:
    """A caller's own ``LawInputs``, or a replaced array of ``law.inputs``, gives the same tick."""
    from hil.control.laws import LawInputs

    reference, fast = _pair("paper+force-eq", "default")
    own = LawInputs()
    for k in range(40):
        values = {"theta": 0.0, "x": np.full(3, 1e-5 * k), "force": np.array([10.0, -5.0, 2.0]) * k}
        _feed(reference, k, PATTERNS[7 if k < 20 else 5], values, 0.05)
        own.theta_ref_rad = reference.inputs.theta_ref_rad
        own.rudder_rate_rad_s = reference.inputs.rudder_rate_rad_s
        for name in ("force_N", "position_m", "pressure_Pa", "spool_m", "healthy"):
            getattr(own, name)[:] = getattr(reference.inputs, name)
        reference.step_reference(reference.inputs)
        if k % 2:
            fast.step(own)
        else:
            fast.inputs.force_N = own.force_N.copy()  # replaced, not filled in place
            fast.inputs.position_m[:] = own.position_m
            fast.inputs.pressure_Pa[:] = own.pressure_Pa
            fast.inputs.spool_m[:] = own.spool_m
            fast.inputs.healthy[:] = own.healthy
            fast.inputs.theta_ref_rad = own.theta_ref_rad
            fast.inputs.rudder_rate_rad_s = own.rudder_rate_rad_s
            fast.step(fast.inputs)
        _assert_same(reference, fast)
