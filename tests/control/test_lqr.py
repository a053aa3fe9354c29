"""The coupled peer ``lqr``: designed for the latency, checked like every law, offset-free."""

from __future__ import annotations

import numpy as np
import pytest

from hil.analysis.compare import run_law
from hil.control.check import check_coupled
from hil.control.laws import LawInputs
from hil.control.lqr import N_COUPLED, array_shapes, delay_layout
from hil.control.registry import design_law, law_factory, make_law, settings_for_law
from hil.params import RigParameters

PARAMS = RigParameters.paper()


@pytest.mark.parametrize("latency_s", [0.0, 300e-6, 1e-3, 1.3e-3])
def test_designed_for_any_latency_and_checked(latency_s: float) -> None:
    settings = settings_for_law("lqr", {"command_latency_s": latency_s})
    design = design_law("lqr", PARAMS, 1e-3, settings).design
    assert {k: v.shape for k, v in design.law_arrays.items()} == array_shapes(1e-3, latency_s)
    assert len(design.coupled) == 14 and all(c.slowest_rad_s <= -5.0 for c in design.coupled)
    # the law's feedback covers exactly the commands in flight
    _, n_d = delay_layout(1e-3, latency_s)
    assert design.law_arrays["p7/K"].shape == (3, N_COUPLED + 3 * n_d)


def test_the_latency_model_matters_to_the_lqr() -> None:
    # designed for 0 s, checked on a plant that applies the command two periods late: a slower loop
    design = design_law("lqr", PARAMS, 1e-3, settings_for_law("lqr", {"command_latency_s": 0.0})).design
    import dataclasses

    late = dataclasses.replace(design, settings=dataclasses.replace(design.settings, command_latency_s=2e-3))
    late_check = check_coupled(late, lambda d: make_law("lqr", design), (0, 1, 2))
    ok_check = check_coupled(design, law_factory("lqr"), (0, 1, 2))
    assert late_check.slowest_rad_s > ok_check.slowest_rad_s


def test_a_channel_out_gets_zero_and_the_rest_keep_the_rudder() -> None:
    law = design_law("lqr", PARAMS, 1e-3, settings_for_law("lqr")).law
    inputs = LawInputs()
    inputs.theta_ref_rad = 0.05
    inputs.position_m[:] = 0.0
    inputs.force_N[:] = 0.0
    inputs.healthy[:] = [True, False, True]
    out = law.step(inputs)
    assert out.current_A[1] == 0.0 and out.n_active == 2
    assert np.all(np.abs(out.current_A[[0, 2]]) > 0.0)
    inputs.healthy[:] = False
    assert np.all(law.step(inputs).current_A == 0.0)


def test_a_valve_null_bias_leaves_no_static_fight() -> None:
    # 2 mA null bias on channel 2 from 0.1 s: the estimated flow offset cancels it
    none = run_law("valve_null_bias", "none")
    lqr = run_law("valve_null_bias", "lqr")
    assert none.metrics is not None and lqr.metrics is not None
    assert none.metrics["final_force_spread_N"] > 1000.0
    assert lqr.metrics["final_force_spread_N"] < 0.01 * none.metrics["final_force_spread_N"]
    assert lqr.metrics["settling_time_s"] is not None


def _script(k: int, rng: np.random.Generator, inputs: LawInputs) -> None:
    """Feedback of a loop in motion, with missing samples, channels out and back, and saturation."""
    inputs.theta_ref_rad = 0.05 if k < 150 else (0.6 if k < 200 else -0.02)
    inputs.position_m[:] = 2e-3 * np.sin(0.02 * k) + rng.normal(0.0, 1e-6, 3)
    inputs.force_N[:] = rng.normal(0.0, 500.0, 3)
    if k % 7 == 3:
        inputs.force_N[1] = np.nan
    if k % 11 == 5:
        inputs.position_m[2] = np.nan
    inputs.rudder_rate_rad_s = np.nan if k % 4 else 0.01
    inputs.pressure_Pa[:] = np.nan if k % 4 else 1e5
    inputs.spool_m[:] = np.nan if k % 10 else 1e-5
    healthy = [True, True, True]
    if 60 <= k < 90:
        healthy[1] = False
    if 120 <= k < 125:
        healthy = [False, False, False]
    if 230 <= k < 260:
        healthy = [True, False, False]
    inputs.healthy[:] = healthy


@pytest.mark.parametrize("latency_s", [0.0, 300e-6, 1.3e-3])
def test_the_compiled_tick_is_the_reference_tick(latency_s: float) -> None:
    design = design_law("lqr", PARAMS, 1e-3, settings_for_law("lqr", {"command_latency_s": latency_s})).design
    fast, slow = make_law("lqr", design), make_law("lqr", design)
    rng_fast, rng_slow = np.random.default_rng(9), np.random.default_rng(9)
    saturated = 0
    for k in range(300):
        _script(k, rng_fast, fast.inputs)
        _script(k, rng_slow, slow.inputs)
        a = fast.step(fast.inputs)
        b = slow.step_reference(slow.inputs)
        # to 1e-11 of each quantity's envelope: the currents are sums of terms up to 10x larger that
        # cancel, and a 1-ulp difference of one tick (BLAS's summation order) feeds back through the estimate
        limit = design.settings.current_limit_A
        tol = 1e-11
        np.testing.assert_allclose(a.current_A, b.current_A, rtol=0.0, atol=tol * limit)
        np.testing.assert_allclose(a.current_unsaturated_A, b.current_unsaturated_A, rtol=tol, atol=tol * limit)
        np.testing.assert_array_equal(a.saturated, b.saturated)
        assert a.n_active == b.n_active
        envelope = design.for_n(3).model.state_scale
        assert np.all(np.abs(fast.tick_rows - slow.tick_rows) <= tol * envelope)
        assert np.all(np.abs(fast.state_vector() - slow.state_vector()) <= tol * fast.state_scale())
        saturated += int(b.saturated.any())
    assert saturated > 0, "the script reaches the current limit"
