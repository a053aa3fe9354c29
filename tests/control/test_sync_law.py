"""The exact eta_n: the closed forms equal the solution of the algebraic equation (23)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.control.design import build_design
from hil.control.settings import ControllerSettings
from hil.control.sync_law import switching_signal, z_exact, z_explicit, z_literal
from hil.params import RigParameters

PARAMS = RigParameters.paper()


def _brute_force_z(
    design_n: Any, k_diag: Any, reading: str, h: float, s: np.ndarray, x: np.ndarray, healthy: np.ndarray, g: float
) -> tuple[np.ndarray, np.ndarray]:
    """Solve z = -h s - eta(z), eta_n = B^+ (-A_M k De_n + k dDe_n/dt), by a linear solve.

    dDe_n/dt = A De_n + B Du_n from model (7); u_n = g - K x_n + z_n (explicit) or g + z_n.
    Everything is affine in z, so z = F z + c is solved as (I - F) z = c.
    """
    A, B = design_n.model.A, design_n.model.B[:, 0]
    A_M, K = design_n.A_M, design_n.K
    k = np.asarray(k_diag) if np.ndim(k_diag) == 2 else np.diag(k_diag)
    B_pinv = B / (B @ B)
    w = healthy / healthy.sum()
    de = x - w @ x

    def eta_of(z: np.ndarray) -> np.ndarray:
        u = g + z - (x @ K if reading == "explicit" else 0.0)
        du = u - w @ u
        return np.array([B_pinv @ (-A_M @ k @ de[n] + k @ (A @ de[n] + B * du[n])) for n in range(3)])

    c = -h * s - eta_of(np.zeros(3))
    F = np.column_stack([-(eta_of(e) - eta_of(np.zeros(3))) for e in np.eye(3)])
    z = np.linalg.solve(np.eye(3) - F, c)
    return z, de


_DESIGNS: dict[tuple[float, str], object] = {}


def _design(k_s: float, reading: str):  # type: ignore[no-untyped-def]
    key = (k_s, reading)
    if key not in _DESIGNS:
        settings_ = ControllerSettings(k_s=k_s, k_per_state=(), k_deflection=0.0, reading=reading)
        _DESIGNS[key] = build_design(PARAMS, 1e-3, settings_)
    return _DESIGNS[key]


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    k_s=st.sampled_from([0.0, 1.0, 10.0, 47.5]),
    h=st.floats(0.0, 0.5),
    reading=st.sampled_from(["explicit", "literal"]),
)
def test_scalar_k_closed_forms_equal_algebraic_solution(seed: int, k_s: float, h: float, reading: str) -> None:
    d = _design(k_s, reading).for_n(3)
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(3, 6)) * d.model.state_scale
    s = rng.uniform(-1, 1, size=3)
    healthy = np.ones(3, dtype=bool)
    z_ref, de = _brute_force_z(d, np.full(6, k_s), reading, h, s, x, healthy, 0.1)
    w = np.full(3, 1 / 3)
    out = np.zeros(3)
    if reading == "explicit":
        z_explicit(s, w, h, k_s, out)  # the closed form of hil.control.sync_law's docstring
    else:
        z_literal(s, w, h, k_s, de @ d.K, out)
    np.testing.assert_allclose(out, z_ref, rtol=1e-9, atol=1e-12)
    z_exact(s, w, h, d.switch_share, de @ d.eta_row, out)  # the general form used by the law
    np.testing.assert_allclose(out, z_ref, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("reading", ["explicit", "literal"])
def test_diagonal_k_exact_form_with_a_channel_out(reading: str) -> None:
    k_diag = (1.0, 2.0, 500.0, 3.0, 7.0, 4.0)
    settings_ = ControllerSettings(k_per_state=k_diag, k_deflection=0.0, reading=reading)
    design = build_design(PARAMS, 1e-3, settings_)
    d = design.for_n(2)
    rng = np.random.default_rng(7)
    x = rng.normal(size=(3, 6)) * d.model.state_scale
    s = np.array([0.3, -0.8, 0.5])
    healthy = np.array([True, False, True])
    z_ref, de = _brute_force_z(d, np.array(k_diag), reading, 0.2, s, x, healthy, -0.05)
    w = healthy / healthy.sum()
    out = np.zeros(3)
    z_exact(s, w, 0.2, d.switch_share, de @ d.eta_row, out)
    np.testing.assert_allclose(out[healthy], z_ref[healthy], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("reading", ["explicit", "literal"])
def test_deflection_sync_matrix_exact_form(reading: str) -> None:
    settings_ = ControllerSettings(k_s=2.0, k_deflection=300.0, reading=reading)
    k = np.asarray(settings_.sync_matrix(PARAMS.rudder.lever_arm))
    assert k[2, 0] == pytest.approx(-300.0 * PARAMS.rudder.lever_arm) and k[2, 2] == pytest.approx(302.0)
    d = build_design(PARAMS, 1e-3, settings_).for_n(3)
    rng = np.random.default_rng(11)
    x = rng.normal(size=(3, 6)) * d.model.state_scale
    s = np.array([1.0, -1.0, 0.2])
    healthy = np.ones(3, dtype=bool)
    z_ref, de = _brute_force_z(d, k, reading, 0.1, s, x, healthy, 0.02)
    out = np.zeros(3)
    z_exact(s, np.full(3, 1 / 3), 0.1, d.switch_share, de @ d.eta_row, out)
    np.testing.assert_allclose(out, z_ref, rtol=1e-9, atol=1e-12)


def test_switching_signal_sign_and_boundary_layer() -> None:
    sigma = np.array([-0.5, 0.001, 0.02])
    out = np.zeros(3)
    np.testing.assert_array_equal(switching_signal(sigma, 0.0, out), [-1.0, 1.0, 1.0])
    np.testing.assert_allclose(switching_signal(sigma, 0.01, out), [-1.0, 0.1, 1.0])
