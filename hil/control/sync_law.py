"""The paper's synchronisation law (24), solved exactly.

With ``B_m = [0 ... 0 k/tau]^T`` the term ``eta_n`` of (20) becomes
``eta_n = k_s (Delta u_n + K Delta e_n)``: it contains the current being computed
this tick (a finite-differenced ``d(Delta e_n)/dt`` from the previous tick
diverges for ``k_s >= 1`` at 1 kHz). Law (23), ``z_n = -h s_n - eta_n`` with
``s_n = sign(B_m^T P E_n)`` (or its boundary-layer saturation), is therefore an
algebraic equation in ``z`` over the healthy channels, solved in closed form:

* explicit modal feedback, ``u_n = g - K x_n + z_n``::

      z_n = -h (mean(s) + (s_n - mean(s)) / (1 + k_s))

* literal (14), ``u_n = g + z_n``::

      z_n = -h mean(s) - (h (s_n - mean(s)) + k_s K Delta e_n) / (1 + k_s)

With a diagonal ``k`` (the paper's ``k = diag(k_i)``) the same algebra gives, for
both readings, ``z_n = -h mean(s) - h (s_n - mean(s)) / (1 + k_6) + r . Delta e_n``
with a row ``r`` precomputed in the design (:func:`z_exact`); ``k_6`` is the sync
coefficient of the spool (the only state the current enters).

Means are weighted by ``weights`` (``1/N_active`` on healthy channels, 0 elsewhere).
"""

from __future__ import annotations

import numpy as np

from hil.arrays import FloatArray


def switching_signal(sigma: FloatArray, boundary_layer: float, out: FloatArray) -> FloatArray:
    """``s = sign(sigma)``, or ``clip(sigma / phi, -1, 1)`` for a boundary layer ``phi > 0``.

    Parameters
    ----------
    sigma : ndarray (3,)
        Switching variables ``B_m^T P E_n`` (normalised, dimensionless).
    boundary_layer : float
        ``phi`` (dimensionless); 0 selects the pure sign.
    out : ndarray (3,)
        Written in place and returned.
    """
    if boundary_layer > 0.0:
        np.divide(sigma, boundary_layer, out=out)
        np.clip(out, -1.0, 1.0, out=out)
    else:
        np.sign(sigma, out=out)
    return out


def z_explicit(s: FloatArray, weights: FloatArray, h: float, k_s: float, out: FloatArray) -> FloatArray:
    """Adaptive term ``z_n`` [A] for ``u_n = g - K x_n + z_n`` (exact ``eta_n``).

    Parameters
    ----------
    s : ndarray (3,)
        Switching signals (sign or saturated).
    weights : ndarray (3,)
        ``1/N_active`` for healthy channels, 0 otherwise.
    h : float
        Switching gain [A].
    k_s : float
        Synchronisation coefficient.
    out : ndarray (3,)
        Written in place and returned.
    """
    mean_s = float(weights @ s)
    np.subtract(s, mean_s, out=out)
    out *= 1.0 / (1.0 + k_s)
    out += mean_s
    out *= -h
    return out


def z_literal(
    s: FloatArray, weights: FloatArray, h: float, k_s: float, K_delta_e: FloatArray, out: FloatArray
) -> FloatArray:
    """Adaptive term ``z_n`` [A] for the literal reading ``u_n = g + z_n`` (exact ``eta_n``).

    Parameters
    ----------
    s, weights, h, k_s
        As in :func:`z_explicit`.
    K_delta_e : ndarray (3,)
        ``K Delta e_n`` [A] per channel.
    out : ndarray (3,)
        Written in place and returned.
    """
    mean_s = float(weights @ s)
    np.subtract(s, mean_s, out=out)
    out *= h
    out += k_s * K_delta_e
    out *= -1.0 / (1.0 + k_s)
    out -= h * mean_s
    return out


def z_exact(
    s: FloatArray, weights: FloatArray, h: float, switch_share: float, r_delta_e: FloatArray, out: FloatArray
) -> FloatArray:
    """General exact ``z_n`` [A] for a diagonal ``k``: ``-h ms - h share (s_n - ms) + r . Delta e_n``.

    Parameters
    ----------
    s, weights, h
        As in :func:`z_explicit`.
    switch_share : float
        ``1 / (1 + k_6)``.
    r_delta_e : ndarray (3,)
        ``r . Delta e_n`` [A] per channel (``r``: ``ChannelDesign.eta_row``).
    out : ndarray (3,)
        Written in place and returned.
    """
    mean_s = float(weights @ s)
    np.subtract(s, mean_s, out=out)
    out *= -h * switch_share
    out -= h * mean_s
    out += r_delta_e
    return out
