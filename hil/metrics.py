"""Closed-loop metrics from sampled signals (SI), for the comparison report.

All functions take plain arrays: ``t`` (N,) [s], ``theta_ref``/``theta`` (N,)
[rad], ``force`` (N, 3) [N], ``current`` (N, 3) [A]; row ``j`` is the state at
``t_j`` and the current applied over ``[t_j, t_j+1)``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.arrays import FloatArray

SETTLING_BAND = 0.01
"""Settling band, fraction of the reference change."""

FINAL_WINDOW_FRACTION = 0.05
"""Final values are means over the last 5 % of the run."""


def force_spread(force: FloatArray, healthy: NDArray[np.bool_] | None = None) -> FloatArray:
    """``max_n F_n - min_n F_n`` per sample [N] (over healthy channels when given)."""
    f = np.asarray(force, dtype=float)
    if healthy is not None:
        hi = np.where(healthy, f, -np.inf).max(axis=1)
        lo = np.where(healthy, f, np.inf).min(axis=1)
        spread = hi - lo
        spread[~np.isfinite(spread)] = 0.0
        return np.asarray(spread)
    return np.asarray(f.max(axis=1) - f.min(axis=1))


def _final_slice(n: int) -> slice:
    return slice(n - max(1, round(n * FINAL_WINDOW_FRACTION)), n)


def settling_time(t: FloatArray, theta_ref: FloatArray, theta: FloatArray, band: float = SETTLING_BAND) -> float:
    """Time from the first command change until ``theta`` stays within ``band`` of the final reference.

    The move is from the initial rudder angle ``theta[0]`` to ``theta_ref[-1]``; the
    band is ``band * |theta_ref[-1] - theta[0]|`` and time counts from the first
    sample whose reference differs from ``theta[0]``. Returns ``nan`` if there is no
    move or the last sample is outside the band.
    """
    t = np.asarray(t, dtype=float)
    ref = np.asarray(theta_ref, dtype=float)
    th = np.asarray(theta, dtype=float)
    change = ref[-1] - th[0]
    if change == 0.0:
        return math.nan
    moved = np.nonzero(ref != th[0])[0]
    t0 = float(t[moved[0]])
    outside = np.abs(th - ref[-1]) > band * abs(change)
    if outside[-1]:
        return math.nan
    idx = np.nonzero(outside)[0]
    if idx.size == 0:
        return 0.0
    last = int(idx[-1])
    return float(t[last + 1] - t0)


def overshoot_pct(theta_ref: FloatArray, theta: FloatArray) -> float:
    """Overshoot past the final reference, in % of the move ``theta_ref[-1] - theta[0]`` (0 if none)."""
    ref = np.asarray(theta_ref, dtype=float)
    th = np.asarray(theta, dtype=float)
    change = ref[-1] - th[0]
    if change == 0.0:
        return 0.0
    over = (th - ref[-1]) * np.sign(change)
    return float(max(0.0, over.max()) / abs(change) * 100.0)


def chattering(t: FloatArray, current: FloatArray) -> tuple[float, float]:
    """``(mean |di/dt| [A/s], sign changes of di per second per channel)``."""
    t = np.asarray(t, dtype=float)
    i = np.asarray(current, dtype=float)
    if t.size < 3:
        return 0.0, 0.0
    di = np.diff(i, axis=0)
    dt = np.diff(t)
    rate = float(np.mean(np.abs(di) / dt[:, np.newaxis]))
    signs = np.sign(di)
    flips = np.count_nonzero((signs[1:] * signs[:-1]) < 0)
    span = float(t[-1] - t[0])
    return rate, float(flips / span / i.shape[1]) if span > 0 else 0.0


def compute_metrics(
    t: FloatArray,
    theta_ref: FloatArray,
    theta: FloatArray,
    force: FloatArray,
    current: FloatArray,
    healthy: NDArray[np.bool_] | None = None,
) -> dict[str, Any]:
    """All metrics of one run as a JSON-ready dict (``nan`` becomes ``None``).

    Keys: ``peak_force_spread_N``, ``rms_force_spread_N``, ``final_force_spread_N``
    (mean over the last 5 %), ``theta_final_rad`` (idem), ``theta_ref_final_rad``,
    ``theta_overshoot_pct``, ``settling_time_s`` (1 % band), ``tracking_rms_rad``,
    ``tracking_max_rad``, ``peak_current_A``, ``mean_abs_di_dt_A_s``,
    ``di_sign_changes_per_s``, ``duration_s``, ``samples``.
    """
    spread = force_spread(force, healthy)
    th = np.asarray(theta, dtype=float)
    ref = np.asarray(theta_ref, dtype=float)
    fin = _final_slice(th.size)
    err = th - ref
    rate, flips = chattering(t, current)
    result: dict[str, Any] = {
        "peak_force_spread_N": float(spread.max()),
        "rms_force_spread_N": float(np.sqrt(np.mean(spread**2))),
        "final_force_spread_N": float(np.mean(spread[fin])),
        "theta_final_rad": float(np.mean(th[fin])),
        "theta_ref_final_rad": float(ref[-1]),
        "theta_overshoot_pct": overshoot_pct(ref, th),
        "settling_time_s": settling_time(t, ref, th),
        "tracking_rms_rad": float(np.sqrt(np.mean(err**2))),
        "tracking_max_rad": float(np.max(np.abs(err))),
        "peak_current_A": float(np.max(np.abs(current))),
        "mean_abs_di_dt_A_s": rate,
        "di_sign_changes_per_s": flips,
        "duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
        "samples": len(t),
    }
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in result.items()}
