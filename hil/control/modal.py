"""Modal controller: pole placement of model (7) on scaled states.

Unscaled, the controllability matrix of (7) has a condition number near 1e27
(positions ~1e-3 m beside pressures ~1e7 Pa), so poles are placed on the
scaled model ``x = S x_s``, ``u = s_u u_s`` and the gain mapped back:
``K = s_u K_s S^-1`` (``u = g - K x``).
"""

from __future__ import annotations

import numpy as np
import scipy.signal
from numpy.typing import NDArray

from hil.arrays import FloatArray
from hil.control.model import ChannelModel

ComplexArray = NDArray[np.complex128]


class PolePlacementError(ValueError):
    """The requested poles cannot be placed (uncontrollable pair, bad pole set)."""


PBH_RCOND_MIN = 1e-10


def pbh_rcond(A: FloatArray, B: FloatArray) -> float:
    """Smallest PBH margin ``min_lambda sigma_min([lambda I - A, B]) / ||[A, B]||``.

    Zero (to rounding) means some mode of ``A`` is uncontrollable from ``B``; pass
    ``(A.T, C.T)`` for observability. Uses the eigenvalues (a Krylov matrix of
    model (7) is hopelessly conditioned even scaled: time scales span 1e4).
    """
    n = A.shape[0]
    norm = float(np.linalg.norm(np.hstack([A, B]), 2))
    worst = np.inf
    for lam in np.linalg.eigvals(A):
        sv = np.linalg.svd(np.hstack([lam * np.eye(n) - A, B]), compute_uv=False)
        worst = min(worst, float(sv[-1]))
    return worst / norm if norm > 0 else 0.0


def _check_pole_set(poles: ComplexArray, n: int) -> None:
    if poles.shape != (n,):
        raise PolePlacementError(f"need {n} poles, got {poles.shape[0]}")
    for p in poles:
        if abs(p.imag) > 0 and not np.any(np.isclose(poles, np.conj(p))):
            raise PolePlacementError(f"complex pole {p} has no conjugate partner")


def place_scaled(model: ChannelModel, poles: ComplexArray) -> FloatArray:
    """State-feedback gain ``K`` (1, 6) in SI placing ``eig(A - B K)`` at ``poles``.

    Parameters
    ----------
    model : ChannelModel
        Per-channel model with its scaling.
    poles : ndarray of complex, shape (6,)
        Desired continuous closed-loop poles [rad/s] (conjugate pairs).

    Raises
    ------
    PolePlacementError
        If the scaled pair is not controllable or the pole set is invalid.
    """
    A_s, B_s, _ = model.scaled()
    poles = np.asarray(poles, dtype=complex)
    _check_pole_set(poles, A_s.shape[0])
    rcond = pbh_rcond(A_s, B_s)
    if rcond < PBH_RCOND_MIN:
        raise PolePlacementError(f"model (7) is not controllable from the valve current (scaled rcond {rcond:.2e})")
    try:
        result = scipy.signal.place_poles(A_s, B_s, poles)
    except ValueError as exc:
        raise PolePlacementError(f"pole placement failed for poles {poles}: {exc}") from exc
    K_s = np.asarray(result.gain_matrix, dtype=float)
    return K_s * model.input_scale / model.state_scale[np.newaxis, :]


def default_modal_poles(A: FloatArray, integrator_pole: float, spool_pole: float) -> ComplexArray:
    """Open-loop poles of (7) with only the integrator and spool poles moved.

    The piston integrates flow (pole at 0) and the spool lag (``-1/tau``) are the
    two real open-loop poles; the hydraulic and structural pairs are kept where they
    are (moving them made the coupled three-channel loop unstable, docs/controller.md s. 2).

    Parameters
    ----------
    A : ndarray (6, 6)
        Per-channel state matrix.
    integrator_pole, spool_pole : float
        New locations [rad/s], both < 0.
    """
    ol = np.linalg.eigvals(A)
    real = [p for p in ol if abs(p.imag) < 1e-9 * max(1.0, abs(p))]
    others = [p for p in ol if abs(p.imag) >= 1e-9 * max(1.0, abs(p))]
    if len(real) != 2:
        raise PolePlacementError(f"expected two real open-loop poles in model (7), got {real}")
    return np.array([integrator_pole, spool_pole, *others], dtype=complex)
