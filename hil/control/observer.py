"""State observer of model (7) (the paper's ``G``), discrete current-estimator form.

Outputs every tick: piston position ``x_n`` and attachment force ``F_n``; the two
together determine ``x_n`` and ``theta`` (``theta = (x_n - F_n / K) / r``).

The observer poles are given in the s-plane (the poles of ``A - G C`` in the
paper's notation) and mapped to ``z = exp(s T)``; the gain ``L`` places
``eig(A_d - L C)`` there. The implementation is the current estimator::

    x_hat(k|k)   = x_hat(k|k-1) + M (y(k) - C x_hat(k|k-1)),   M = A_d^-1 L
    x_hat(k+1|k) = A_d x_hat(k|k) + B_d u(k)

so the estimate used for ``u(k)`` already contains ``y(k)``, and the prediction
error obeys ``e(k+1) = (A_d - L C) e(k)``.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.signal
from numpy.typing import NDArray

from hil.arrays import FloatArray
from hil.control.modal import PBH_RCOND_MIN, PolePlacementError, pbh_rcond
from hil.control.model import ChannelModel

ComplexArray = NDArray[np.complex128]


def observer_gain(model: ChannelModel, A_d: FloatArray, poles_s: ComplexArray, period_s: float) -> FloatArray:
    """Discrete observer gain ``L`` (6, 2) in SI for ``eig(A_d - L C) = exp(poles_s T)``.

    Parameters
    ----------
    model : ChannelModel
        Scaling and ``C``.
    A_d : ndarray (6, 6)
        ZOH state matrix at ``period_s`` (SI).
    poles_s : ndarray of complex, shape (6,)
        Observer poles in the s-plane [rad/s].
    period_s : float
        Control period [s].

    Raises
    ------
    PolePlacementError
        If ``(A_d, C)`` is not observable or placement fails.
    """
    s = model.state_scale
    ys = model.output_scale
    A_ds = A_d * s[np.newaxis, :] / s[:, np.newaxis]
    C_s = model.C * s[np.newaxis, :] / ys[:, np.newaxis]
    z = np.exp(np.asarray(poles_s, dtype=complex) * period_s)
    rcond = pbh_rcond(A_ds.T, C_s.T)
    if rcond < PBH_RCOND_MIN:
        raise PolePlacementError(f"model (7) is not observable from [x, F] (PBH rcond {rcond:.2e})")
    try:
        with warnings.catch_warnings():
            # The robustness iteration may stop early; the poles are still placed (checked below).
            warnings.simplefilter("ignore", UserWarning)
            result = scipy.signal.place_poles(A_ds.T, C_s.T, z, maxiter=3)
    except ValueError as exc:
        raise PolePlacementError(f"observer pole placement failed for {poles_s}: {exc}") from exc
    L_s = np.asarray(result.gain_matrix, dtype=float).T
    got = np.sort_complex(np.linalg.eigvals(A_ds - L_s @ C_s))
    want = np.sort_complex(z)
    if not np.allclose(got, want, atol=1e-6):
        raise PolePlacementError(f"observer poles not placed: wanted z = {want}, got {got}")
    return L_s * s[:, np.newaxis] / ys[np.newaxis, :]
