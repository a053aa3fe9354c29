"""Lyapunov matrix ``P`` of (13): ``A_M^T P + P A_M = -Q``, on scaled states."""

from __future__ import annotations

import numpy as np
import scipy.linalg

from hil.arrays import FloatArray


class LyapunovError(ValueError):
    """``P`` is not symmetric positive definite (``A_M`` not Hurwitz or ``Q`` not > 0)."""


def solve_lyapunov(A_M: FloatArray, Q: FloatArray) -> FloatArray:
    """Solve ``A_M^T P + P A_M = -Q`` and check ``P = P^T > 0``.

    Parameters
    ----------
    A_M : ndarray (n, n)
        Reference-model matrix (scaled), Hurwitz.
    Q : ndarray (n, n)
        Symmetric positive definite weight.

    Returns
    -------
    P : ndarray (n, n)

    Raises
    ------
    LyapunovError
        If ``Q`` is not positive definite or ``P`` comes out not positive definite.
    """
    Q = np.asarray(Q, dtype=float)
    if not np.allclose(Q, Q.T) or np.min(np.linalg.eigvalsh(Q)) <= 0.0:
        raise LyapunovError("Q must be symmetric positive definite")
    P = scipy.linalg.solve_continuous_lyapunov(A_M.T, -Q)
    P = 0.5 * (P + P.T)
    eig_min = float(np.min(np.linalg.eigvalsh(P)))
    if not eig_min > 0.0:
        raise LyapunovError(
            f"P of (13) is not positive definite (smallest eigenvalue {eig_min:.3e}): A_M is not Hurwitz"
        )
    return np.asarray(P, dtype=float)
