"""Model (7), its exact ZOH, and the coupled plant."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from hil.control.model import channel_matrices, coupled_model, zoh
from hil.params import RigParameters


def test_zoh_matches_expm_and_quadrature() -> None:
    params = RigParameters.paper()
    A, B, _ = channel_matrices(params.nominal_channel(), params.rudder, 3)
    T = 1e-3
    A_d, B_d = zoh(A, B, T)
    np.testing.assert_allclose(A_d, scipy.linalg.expm(A * T), rtol=1e-9, atol=1e-12)
    # B_d = int_0^T expm(A s) ds B, by composite Simpson on a fine grid.
    s = np.linspace(0.0, T, 201)
    vals = np.array([scipy.linalg.expm(A * si) @ B for si in s])[:, :, 0]
    h = s[1] - s[0]
    simpson = h / 3 * (vals[0] + vals[-1] + 4 * vals[1:-1:2].sum(axis=0) + 2 * vals[2:-1:2].sum(axis=0))
    np.testing.assert_allclose(B_d[:, 0], simpson, rtol=1e-6, atol=1e-12)


def test_zoh_rejects_bad_period() -> None:
    with pytest.raises(ValueError, match="period_s"):
        zoh(np.eye(2), np.ones((2, 1)), 0.0)


def test_open_loop_poles_match_notes() -> None:
    params = RigParameters.paper()
    A, _, _ = channel_matrices(params.nominal_channel(), params.rudder, 3)
    poles = np.sort_complex(np.linalg.eigvals(A))
    # docs/controller.md s. 2 with J_r/3: 0, -100, -312 +/- 1360j, -90 +/- 6564j.
    expected = np.sort_complex(np.array([0, -100, -312 + 1360j, -312 - 1360j, -90 + 6564j, -90 - 6564j]))
    np.testing.assert_allclose(poles, expected, atol=2.0)


def test_coupled_common_mode_reduces_to_per_channel_model() -> None:
    params = RigParameters.identical()
    A1, B1, _ = channel_matrices(params.channels[0], params.rudder, 3)
    cm = coupled_model(params)
    rng = np.random.default_rng(1)
    x = rng.normal(size=6)
    lifted = np.concatenate([x[:2], np.tile(x[2:], 3)])
    d_coupled = cm.A @ lifted
    d_single = A1 @ x
    np.testing.assert_allclose(d_coupled[:2], d_single[:2], rtol=1e-12)
    for k in range(3):
        np.testing.assert_allclose(d_coupled[2 + 4 * k : 6 + 4 * k], d_single[2:], rtol=1e-12)
    np.testing.assert_allclose(cm.B.sum(axis=1)[5], B1[5, 0])


def test_coupled_model_drops_inactive_channels() -> None:
    cm = coupled_model(RigParameters.paper(), (0, 2))
    assert cm.A.shape == (10, 10)
    assert cm.B.shape == (10, 2)
