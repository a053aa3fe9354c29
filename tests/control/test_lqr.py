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
