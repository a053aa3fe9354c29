"""Compiled tick of the ``lqr`` law: :meth:`hil.control.lqr.LqrLaw.step_reference` as loops for numba.

Only the running tick is compiled (the healthy pattern unchanged since the last tick, at least
one channel healthy): the re-initialisation after a pattern change and the all-out tick stay in
Python, in :meth:`~hil.control.lqr.LqrLaw.step`. The kernel writes the law's arrays in place
(it allocates four scratch vectors of at most 23 floats). ``tests/control/test_lqr.py`` holds it
to the reference tick by tick.

``consts`` = ``[lever arm r [m/rad], prefilter gain, k_valve [m/A], current limit [A], d, n_d,
stiffness (3) [N/m]]`` (:data:`N_CONSTS`); ``d`` and ``n_d`` as in
:func:`hil.control.lqr.delay_layout`.
"""

from __future__ import annotations

import numpy as np

from hil.arrays import BoolArray, FloatArray
from hil.jit import kernel, register_warm_up

C_LEVER, C_PREFILTER, C_K_VALVE, C_LIMIT, C_WHOLE, C_N_DELAY, C_STIFFNESS = 0, 1, 2, 3, 4, 5, 6
N_CONSTS = 9
_N_COUPLED = 14
_N_ESTIMATE = 17


@kernel
def lqr_tick(
    theta_ref: float,
    position: FloatArray,
    force: FloatArray,
    mask: FloatArray,
    consts: FloatArray,
    K: FloatArray,
    M: FloatArray,
    A: FloatArray,
    B_now: FloatArray,
    B_prev: FloatArray,
    est: FloatArray,
    corrected: FloatArray,
    delay_line: FloatArray,
    command: FloatArray,
    tick_rows: FloatArray,
    out_rows: FloatArray,
    saturated: BoolArray,
) -> None:  # pragma: no cover - compiled; the reference is LqrLaw.step_reference
    """One running tick: correct the estimate, steer to the commanded equilibrium, predict (in place)."""
    lever = consts[C_LEVER]
    limit = consts[C_LIMIT]
    whole = int(consts[C_WHOLE])
    n_delay = int(consts[C_N_DELAY])
    y = np.empty(6)
    for n in range(3):
        j = 2 + 4 * n
        ix = position[n] - est[j]
        i_f = force[n] - consts[C_STIFFNESS + n] * (est[j] - lever * est[0])
        on = mask[n] != 0.0
        y[2 * n] = ix if (on and ix == ix) else 0.0
        y[2 * n + 1] = i_f if (on and i_f == i_f) else 0.0
    for i in range(_N_ESTIMATE):
        acc = est[i]
        for c in range(6):
            acc += M[i, c] * y[c]
        corrected[i] = acc
    cmd = command[0] + consts[C_PREFILTER] * (theta_ref - command[0])
    command[0] = cmd
    u_ss = np.empty(3)
    for n in range(3):
        u_ss[n] = corrected[_N_COUPLED + n] * (-1.0 / consts[C_K_VALVE])
    n_fb = _N_COUPLED + 3 * n_delay
    fb = np.empty(n_fb)
    for i in range(_N_COUPLED):
        fb[i] = corrected[i]
    fb[0] -= cmd
    for n in range(3):
        j = 2 + 4 * n
        fb[j] -= lever * cmd
        fb[j + 3] += corrected[_N_COUPLED + n]  # target spool = -offset
    for row in range(n_delay):
        for n in range(3):
            fb[_N_COUPLED + 3 * row + n] = delay_line[row, n] - u_ss[n]
    applied = np.empty(3)
    for n in range(3):
        acc = 0.0
        for c in range(n_fb):
            acc += K[n, c] * fb[c]
        u = (u_ss[n] - acc) * mask[n]
        a = limit if u > limit else (-limit if u < -limit else u)
        applied[n] = a
        out_rows[0, n] = a
        out_rows[1, n] = u
        saturated[n] = a != u
        for r in range(2, 6):
            out_rows[r, n] = 0.0
    # Channel views of the estimate, the target, their difference; the sync rows are 0.
    for n in range(3):
        j = 2 + 4 * n
        tick_rows[n, 0] = corrected[0]
        tick_rows[n, 1] = corrected[1]
        for s in range(4):
            tick_rows[n, 2 + s] = corrected[j + s]
    for s in range(6):
        tick_rows[3, s] = 0.0
    tick_rows[3, 0] = cmd
    tick_rows[3, 2] = lever * cmd
    for n in range(3):
        for s in range(6):
            tick_rows[4 + n, s] = tick_rows[n, s] - tick_rows[3, s]
    for r in range(7, 13):
        for s in range(6):
            tick_rows[r, s] = 0.0
    # Predict with the latency: u_{k-d} (and u_{k-d-1} when the latency has a fraction of a period).
    for i in range(_N_ESTIMATE):
        acc = 0.0
        for c in range(_N_ESTIMATE):
            acc += A[i, c] * corrected[c]
        for n in range(3):
            now = applied[n] if whole == 0 else delay_line[whole - 1, n]
            acc += B_now[i, n] * now
            if n_delay > whole:
                acc += B_prev[i, n] * delay_line[whole, n]
        est[i] = acc
    for row in range(n_delay - 1, 0, -1):
        for n in range(3):
            delay_line[row, n] = delay_line[row - 1, n]
    if n_delay > 0:
        for n in range(3):
            delay_line[0, n] = applied[n]


@register_warm_up(__name__)
def _warm_up() -> None:
    consts = np.zeros(N_CONSTS)
    consts[C_LEVER], consts[C_K_VALVE], consts[C_LIMIT], consts[C_N_DELAY] = 0.3, 3e-3, 0.5, 1.0
    lqr_tick(
        0.0,
        np.zeros(3),
        np.zeros(3),
        np.ones(3),
        consts,
        np.zeros((3, _N_COUPLED + 3)),
        np.zeros((_N_ESTIMATE, 6)),
        np.zeros((_N_ESTIMATE, _N_ESTIMATE)),
        np.zeros((_N_ESTIMATE, 3)),
        np.zeros((_N_ESTIMATE, 3)),
        np.zeros(_N_ESTIMATE),
        np.zeros(_N_ESTIMATE),
        np.zeros((1, 3)),
        np.zeros(1),
        np.zeros((13, 6)),
        np.zeros((6, 3)),
        np.zeros(3, dtype=bool),
    )
