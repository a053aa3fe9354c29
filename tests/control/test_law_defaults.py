"""Each law's default gains: designed for the command latency, and the paper's law as written.

* ``paper-diag`` and ``deflection`` default to the largest value of the search grid the
  coupled check accepts at 1, 2 and 5 ms: the default passes, the next grid step is refused;
* the paper's law as written: with the scalar ``k`` and a boundary layer the currents do not
  depend on ``k`` at all (``k`` cancels), and inside the layer ``h sat(s / phi)`` is the linear
  feedback ``-(h / phi) w . e_n``.
"""

from __future__ import annotations

import numpy as np
import pytest

from hil.control.design import DesignError
from hil.control.laws import LawInputs
from hil.control.registry import DEFLECTION_K, LAW_NAMES, PAPER_DIAG_K, design_law, make_law, settings_for_law
from hil.params import DEFAULT_COMMAND_LATENCY_S, RigParameters

PARAMS = RigParameters.paper()
GRID_STEP = 25.0
PERIODS_S = (1e-3, 2e-3, 5e-3)


@pytest.mark.parametrize("law", LAW_NAMES)
def test_every_default_is_checked_for_the_rigs_latency(law: str) -> None:
    design = design_law(law, PARAMS, 1e-3, settings_for_law(law)).design
    assert design.settings.command_latency_s == DEFAULT_COMMAND_LATENCY_S
    assert all(c.gain_margin_high >= 1.2 and c.slowest_rad_s <= -5.0 for c in design.coupled)


@pytest.mark.parametrize(
    ("law", "key", "value"),
    [("paper-diag", "k_per_state", PAPER_DIAG_K[2]), ("deflection", "k_deflection", DEFLECTION_K)],
)
def test_the_defaults_are_the_last_grid_step_the_check_accepts(law: str, key: str, value: float) -> None:
    def settings(v: float) -> dict[str, object]:
        return {key: f"0,0,{v},0,0,0"} if key == "k_per_state" else {key: v}

    for period in PERIODS_S:
        design_law(law, PARAMS, period, settings_for_law(law, settings(value)))
    refused = 0
    for period in PERIODS_S:
        try:
            design_law(law, PARAMS, period, settings_for_law(law, settings(value + GRID_STEP)))
        except DesignError:
            refused += 1
    assert refused >= 1


def _currents(law_name: str, overrides: dict[str, object], ticks: int = 150) -> np.ndarray:
    """Currents of a small move on made-up feedback; every switching variable stays inside the layer."""
    design = design_law(law_name, PARAMS, 1e-3, settings_for_law(law_name, overrides)).design
    law = make_law(law_name, design)
    inputs = LawInputs()
    out = []
    rng = np.random.default_rng(5)
    for k in range(ticks):
        inputs.theta_ref_rad = 1e-4
        inputs.position_m[:] = 4e-6 * (1 - np.exp(-k / 40.0)) + rng.normal(0.0, 1e-8, 3)
        inputs.force_N[:] = rng.normal(0.0, 1.0, 3)
        step = law.step(inputs)
        assert np.all(np.abs(step.sigma) < design.settings.boundary_layer)
        out.append(step.current_A.copy())
    return np.array(out)


def test_the_scalar_k_cancels_inside_the_boundary_layer() -> None:
    base = _currents("paper", {"k_s": 0.0})
    for k_s in (1.0, 10.0, 100.0):
        np.testing.assert_allclose(_currents("paper", {"k_s": k_s}), base, rtol=1e-9, atol=1e-12)
    # but a diagonal k does act
    assert np.max(np.abs(_currents("paper-diag", {}) - base)) > 0.1 * np.max(np.abs(base))


def test_inside_the_layer_the_switching_term_is_a_linear_gain() -> None:
    design = design_law("paper", PARAMS, 1e-3, settings_for_law("paper")).design
    law = make_law("paper", design)
    inputs = LawInputs()
    inputs.theta_ref_rad = 0.0
    inputs.position_m[:] = [1e-7, -2e-7, 0.5e-7]
    inputs.force_N[:] = [10.0, -4.0, 3.0]
    out = law.step(inputs)
    assert np.all(np.abs(out.sigma) < design.settings.boundary_layer), "the probe stays inside the layer"
    w = design.for_n(3).switching_direction
    gain = design.h_A / design.settings.boundary_layer
    np.testing.assert_allclose(out.z_A, -gain * out.control_error @ w, rtol=1e-9, atol=1e-15)
