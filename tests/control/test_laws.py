"""Law behaviour: health handling, bumpless re-admission, current limit, registry."""

from __future__ import annotations

import numpy as np
import pytest

from hil.control.design import build_design
from hil.control.model import IDX_P, IDX_SPOOL, IDX_THETA, IDX_X
from hil.control.registry import LAW_NAMES, UnknownLawError, make_law
from hil.params import RigParameters

PARAMS = RigParameters.paper()
DESIGN = build_design(PARAMS, 1e-3)
K_STIFF = PARAMS.channels[0].stiffness
R = PARAMS.rudder.lever_arm


def _fill(law, theta: float, x: np.ndarray, ref: float, healthy: np.ndarray) -> None:  # type: ignore[no-untyped-def]
    inp = law.inputs
    inp.theta_ref_rad = ref
    inp.position_m[:] = x
    inp.force_N[:] = K_STIFF * (x - R * theta)
    inp.healthy[:] = healthy


@pytest.mark.parametrize("name", LAW_NAMES)
def test_unhealthy_channel_gets_zero_and_readmission_is_bumpless(name: str) -> None:
    law = make_law(name, DESIGN)
    x = np.full(3, R * 0.01)
    healthy = np.array([True, True, True])
    for _ in range(20):
        _fill(law, 0.01, x, 0.02, healthy)
        out = law.step(law.inputs)
    healthy[1] = False
    for _ in range(5):
        _fill(law, 0.01, x, 0.02, healthy)
        out = law.step(law.inputs)
        assert out.current_A[1] == 0.0
        assert out.n_active == 2
    healthy[1] = True
    _fill(law, 0.01, x, 0.02, healthy)
    law.inputs.spool_m[:] = 2e-5
    law.inputs.pressure_Pa[:] = 1e5
    out = law.step(law.inputs)
    # Re-initialised from this tick's measurements (no stale estimate, integral reset).
    assert out.x_hat[1, IDX_X] == pytest.approx(x[1], abs=1e-12)
    assert out.x_hat[1, IDX_THETA] == pytest.approx(0.01, abs=1e-9)
    assert out.x_hat[1, IDX_SPOOL] == pytest.approx(2e-5, rel=1e-9)
    assert out.x_hat[1, IDX_P] == pytest.approx(1e5, rel=1e-9)
    assert out.force_eq_A[1] == pytest.approx(0.0, abs=1e-12)
    assert np.isfinite(out.current_A).all()


def test_current_limit_is_applied() -> None:
    law = make_law("paper", DESIGN)
    _fill(law, 0.0, np.zeros(3), 0.0, np.ones(3, dtype=bool))
    law.step(law.inputs)
    _fill(law, 0.0, np.zeros(3), 1.0, np.ones(3, dtype=bool))  # a 1 rad command would need >0.5 A
    for _ in range(50):
        out = law.step(law.inputs)
    assert np.all(np.abs(out.current_A) <= DESIGN.settings.current_limit_A)
    assert np.any(out.saturated)


def test_missing_samples_do_not_poison_the_estimate() -> None:
    law = make_law("force-eq", DESIGN)
    _fill(law, 0.0, np.zeros(3), 0.01, np.ones(3, dtype=bool))
    law.step(law.inputs)
    law.inputs.force_N[:] = np.nan
    law.inputs.position_m[:] = np.nan
    out = law.step(law.inputs)
    assert np.all(np.isfinite(out.current_A)) and np.all(np.isfinite(out.x_hat))


def test_unknown_law_is_refused() -> None:
    with pytest.raises(UnknownLawError, match="unknown law 'pid'"):
        make_law("pid", DESIGN)
