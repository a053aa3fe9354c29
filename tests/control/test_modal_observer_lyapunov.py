"""Pole placement, feed-forward, observer and Lyapunov matrix of the design."""

from __future__ import annotations

import numpy as np
import pytest

from hil.control.design import build_design
from hil.control.lyapunov import LyapunovError, solve_lyapunov
from hil.control.modal import PolePlacementError, place_scaled
from hil.control.model import IDX_THETA, channel_model
from hil.params import RigParameters

PARAMS = RigParameters.paper()
DESIGN = build_design(PARAMS, 1e-3)


@pytest.mark.parametrize("n_active", [1, 2, 3])
def test_pole_placement_hits_the_poles(n_active: int) -> None:
    d = DESIGN.for_n(n_active)
    got = np.sort_complex(np.linalg.eigvals(d.model.A - d.model.B @ d.K[np.newaxis, :]))
    want = np.sort_complex(d.modal_poles)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6 * np.max(np.abs(want)))
    assert -30.0 in np.round(want.real, 6) and -150.0 in np.round(want.real, 6)


def test_placement_of_other_poles() -> None:
    model = channel_model(PARAMS.nominal_channel(), PARAMS.rudder, 3, 0.5)
    poles = np.array([-50, -200, -300 + 1300j, -300 - 1300j, -100 + 6500j, -100 - 6500j])
    K = place_scaled(model, poles)
    got = np.sort_complex(np.linalg.eigvals(model.A - model.B @ K))
    np.testing.assert_allclose(got, np.sort_complex(poles), rtol=1e-6)


def test_uncontrollable_model_is_refused() -> None:
    model = channel_model(PARAMS.nominal_channel(), PARAMS.rudder, 3, 0.5)
    broken = type(model)(
        A=model.A,
        B=np.zeros_like(model.B),
        C=model.C,
        state_scale=model.state_scale,
        output_scale=model.output_scale,
        input_scale=model.input_scale,
        n_active=3,
    )
    with pytest.raises(PolePlacementError, match="not controllable"):
        place_scaled(broken, np.array([-1.0, -2, -3, -4, -5, -6]))


def test_feedforward_gives_commanded_steady_angle() -> None:
    d = DESIGN.for_n(3)
    theta_ref = 0.05
    x_ss = -np.linalg.solve(d.A_M, d.model.B[:, 0] * d.feedforward_A_per_rad * theta_ref)
    assert x_ss[IDX_THETA] == pytest.approx(theta_ref, rel=1e-9)
    # The sampled reference model has the same steady state (ZOH keeps DC gain).
    x_ssd = np.linalg.solve(np.eye(6) - d.A_Md, d.B_d * d.feedforward_A_per_rad * theta_ref)
    assert x_ssd[IDX_THETA] == pytest.approx(theta_ref, rel=1e-7)


def test_observer_poles_placed_and_estimate_converges() -> None:
    d = DESIGN.for_n(3)
    T = DESIGN.period_s
    C = d.model.C
    got = np.sort_complex(np.linalg.eigvals(d.A_d - d.L @ C))
    np.testing.assert_allclose(got, np.sort_complex(np.exp(d.observer_poles * T)), atol=1e-7)
    # Current estimator on the nominal model from a wrong initial estimate.
    rng = np.random.default_rng(3)
    s = d.model.state_scale
    x = rng.normal(size=6) * s
    x_pred = np.zeros(6)
    err0 = np.linalg.norm((x - x_pred) / s)
    for _ in range(60):
        u = rng.uniform(-0.3, 0.3)
        x_hat = x_pred + d.M @ (C @ x - C @ x_pred)
        x_pred = d.A_d @ x_hat + d.B_d * u
        x = d.A_d @ x + d.B_d * u
    assert np.linalg.norm((x - x_pred) / s) < 1e-6 * err0


@pytest.mark.parametrize("n_active", [1, 2, 3])
def test_lyapunov_matrix_solves_13_and_is_positive_definite(n_active: int) -> None:
    d = DESIGN.for_n(n_active)
    A_s, B_s, _ = d.model.scaled()
    K_s = d.K * d.model.state_scale / d.model.input_scale
    A_Ms = A_s - B_s @ K_s[np.newaxis, :]
    P = d.P_scaled
    Q = np.diag(DESIGN.settings.q_diag)
    residual = A_Ms.T @ P + P @ A_Ms + Q
    assert np.max(np.abs(residual)) < 1e-8 * np.max(np.abs(A_Ms.T @ P))
    np.testing.assert_allclose(P, P.T)
    assert np.min(np.linalg.eigvalsh(P)) > 0.0


def test_lyapunov_refuses_unstable_matrix() -> None:
    with pytest.raises(LyapunovError, match="positive definite"):
        solve_lyapunov(np.array([[2.0, 0.0], [0.0, -1.0]]), np.eye(2))
