"""Compiled kernels of the controller's tick: pure functions over preallocated arrays.

:func:`law_step` is :meth:`hil.control.laws.ControlLaw.step_reference` (the readable
numpy/float specification, held to this kernel by ``tests/control/test_law_kernel.py``)
written as loops over three channels for numba. It allocates nothing: the law's state (with
a scratch area for the per-channel temporaries), its design (stacked per number of active
channels and per pattern of healthy channels) and its output buffers are arrays owned by
:class:`~hil.control.laws.ControlLaw`, and the kernel writes into them. Nothing here
imports ``can`` or any runtime module.

Layouts
-------
The kernel takes eight arguments, because each array a numba call receives costs a type
check (about 0.2 us here): the law's arrays are views into a few flat buffers.

``samples`` (4, 3)
    This tick's ``[force_N; position_m; pressure_Pa; spool_m]`` (NaN = not received).
``switches`` (15,) bool
    ``[healthy (3); healthy last tick (3); started; linear probe; sync; force_eq;
    integrating; explicit reading; saturated (3)]`` (the ``SW_*`` indices); the kernel
    writes "last tick", "started" and "saturated".
``state`` (58,)
    ``[x_hat(k|k-1) of the three channels (3 x 6); x_M(k) (6); force integrals (3) [N s];
    prefiltered command theta_cmd [rad]]``; the first 24 are the (4, 6) ``state_rows``; then
    (10, 3) of per-tick scratch (not state: the kernel's per-channel temporaries, so that it
    allocates nothing).
``design`` (flat), the blocks of :data:`DESIGN_LAYOUT` in order:
    ``consts`` ``[lever arm r [m/rad], prefilter gain, h [A], boundary layer phi, kp [A/N],
    ki [A/(N s)], current limit [A], period T [s]]`` (the ``CONST_*`` indices); ``stiffness``
    (3) [N/m]; ``area`` (3) [m^2]; per number of active channels ``n`` (index 0 unused):
    ``observer_gain_T[n]`` (2, 6) ``M^T``, ``columns[n]`` (6, 4) ``[K, w, r, c]``,
    ``predict[n]`` (7, 6) ``[A_d^T; B_d^T]``, ``sync_k_T[n]`` (6, 6), ``per_n[n]``
    ``[feed-forward [A/rad], switch share]``; per pattern of healthy channels
    ``p = h0 + 2 h1 + 4 h2`` (index 0 unused): ``weights[p]`` (3) ``1/N_active`` on the
    healthy channels, ``masks[p]`` (3) 0/1, ``errors[p]`` (6, 4), the map
    ``[x_hat; x_M] -> [e; Delta e]``.
``tick_rows`` (13, 6)
    Receives ``[x_hat (3); x_M; e (3); Delta e (3); E (3)]``.
``out_rows`` (6, 3)
    Receives ``[current; unsaturated current; sigma; -h s; z; force-eq term]`` [A].
"""

from __future__ import annotations

import numpy as np

from hil.arrays import BoolArray, FloatArray
from hil.control.model import IDX_P, IDX_SPOOL, IDX_THETA, IDX_THETA_DOT, IDX_X, N_STATES
from hil.jit import kernel, register_warm_up

CONST_LEVER, CONST_PREFILTER, CONST_H, CONST_PHI, CONST_KP, CONST_KI, CONST_LIMIT, CONST_PERIOD = range(8)
N_CONSTS = 8
N_PATTERNS = 8  # 2**3 patterns of healthy channels (0: none healthy, unused)
N_BY_ACTIVE = 4  # designs for 0..3 active channels (0 unused)
N_TICK_ROWS = 13
N_OUT_ROWS = 6
N_SAMPLES = 4  # force, position, pressure, spool

SW_HEALTHY, SW_WAS, SW_STARTED, SW_PROBE = 0, 3, 6, 7
SW_SYNC, SW_FORCE_EQ, SW_INTEGRATING, SW_EXPLICIT, SW_SATURATED = 8, 9, 10, 11, 12
N_SWITCHES = 15

ST_ROWS, ST_INTEGRAL, ST_COMMAND, ST_SCRATCH = 0, 4 * N_STATES, 4 * N_STATES + 3, 4 * N_STATES + 4
N_SCRATCH_ROWS = 10
N_STATE = ST_SCRATCH + 3 * N_SCRATCH_ROWS

DESIGN_LAYOUT: tuple[tuple[str, tuple[int, ...]], ...] = (
    ("consts", (N_CONSTS,)),
    ("stiffness", (3,)),
    ("area", (3,)),
    ("observer_gain_T", (N_BY_ACTIVE, 2, N_STATES)),
    ("columns", (N_BY_ACTIVE, N_STATES, 4)),
    ("predict", (N_BY_ACTIVE, N_STATES + 1, N_STATES)),
    ("sync_k_T", (N_BY_ACTIVE, N_STATES, N_STATES)),
    ("per_n", (N_BY_ACTIVE, 2)),
    ("weights", (N_PATTERNS, 3)),
    ("masks", (N_PATTERNS, 3)),
    ("errors", (N_PATTERNS, 6, 4)),
)


def _offsets() -> dict[str, int]:
    offsets, at = {}, 0
    for name, shape in DESIGN_LAYOUT:
        offsets[name] = at
        at += int(np.prod(shape))
    offsets["end"] = at
    return offsets


_OFFSETS = _offsets()
# Module-level ints: numba freezes them into the kernel as constants.
_O_CONSTS = _OFFSETS["consts"]
_O_STIFFNESS = _OFFSETS["stiffness"]
_O_AREA = _OFFSETS["area"]
_O_OBSERVER = _OFFSETS["observer_gain_T"]
_O_COLUMNS = _OFFSETS["columns"]
_O_PREDICT = _OFFSETS["predict"]
_O_SYNC_K = _OFFSETS["sync_k_T"]
_O_PER_N = _OFFSETS["per_n"]
_O_WEIGHTS = _OFFSETS["weights"]
_O_MASKS = _OFFSETS["masks"]
_O_ERRORS = _OFFSETS["errors"]
DESIGN_SIZE = _OFFSETS["end"]


def design_views(design: FloatArray) -> dict[str, FloatArray]:
    """The named blocks of a flat design buffer (views: writing them fills the buffer)."""
    if design.shape != (DESIGN_SIZE,):
        raise ValueError(f"design buffer must have shape ({DESIGN_SIZE},), got {design.shape}")
    return {
        name: design[_OFFSETS[name] : _OFFSETS[name] + int(np.prod(shape))].reshape(shape)
        for name, shape in DESIGN_LAYOUT
    }


@kernel
def _clamp(v: float, limit: float) -> float:
    # Same comparisons as the reference: NaN passes through.
    return limit if v > limit else (-limit if v < -limit else v)


@kernel
def law_step(
    theta_ref_rad: float,
    rudder_rate_rad_s: float,
    samples: FloatArray,
    switches: BoolArray,
    state: FloatArray,
    design: FloatArray,
    tick_rows: FloatArray,
    out_rows: FloatArray,
) -> int:
    """One tick of the control law (see the module's layouts); returns the number of healthy channels.

    Updates ``state`` and the "last tick" / "started" switches in place, writes ``tick_rows``,
    ``out_rows`` and the "saturated" switches.
    """
    force_N = samples[0]
    position_m = samples[1]
    pressure_Pa = samples[2]
    spool_m = samples[3]
    healthy = switches[SW_HEALTHY : SW_HEALTHY + 3]
    was = switches[SW_WAS : SW_WAS + 3]
    saturated = switches[SW_SATURATED : SW_SATURATED + 3]
    linear_probe = switches[SW_PROBE]
    state_rows = state[ST_ROWS : ST_ROWS + 4 * N_STATES].reshape((4, N_STATES))
    force_integral = state[ST_INTEGRAL : ST_INTEGRAL + 3]
    scratch = state[ST_SCRATCH : ST_SCRATCH + 3 * N_SCRATCH_ROWS].reshape((N_SCRATCH_ROWS, 3))
    consts = design[_O_CONSTS : _O_CONSTS + N_CONSTS]
    stiffness = design[_O_STIFFNESS : _O_STIFFNESS + 3]
    area = design[_O_AREA : _O_AREA + 3]
    lever = consts[CONST_LEVER]
    started = switches[SW_STARTED]
    # (Re-)initialise every channel that was not running: estimate = measurement, integral = 0.
    for n in range(3):
        if healthy[n] and was[n] and started:
            continue
        x = position_m[n]
        F = force_N[n]
        x = x if np.isfinite(x) else 0.0
        F = F if np.isfinite(F) else 0.0
        for j in range(N_STATES):
            state_rows[n, j] = 0.0
        state_rows[n, IDX_THETA] = (x - F / stiffness[n]) / lever
        state_rows[n, IDX_X] = x
        state_rows[n, IDX_THETA_DOT] = rudder_rate_rad_s if np.isfinite(rudder_rate_rad_s) else 0.0
        p = pressure_Pa[n]
        state_rows[n, IDX_P] = p if np.isfinite(p) else F / area[n]
        s = spool_m[n]
        state_rows[n, IDX_SPOOL] = s if np.isfinite(s) else 0.0
        force_integral[n] = 0.0

    n_active = 0
    pattern = 0
    for n in range(3):
        if healthy[n]:
            n_active += 1
            pattern += 1 << n
    if n_active == 0:
        for n in range(3):
            out_rows[0, n] = 0.0
            out_rows[1, n] = 0.0
            was[n] = False
        return 0

    w = design[_O_WEIGHTS + 3 * pattern : _O_WEIGHTS + 3 * pattern + 3]
    mask = design[_O_MASKS + 3 * pattern : _O_MASKS + 3 * pattern + 3]
    if not started:
        # Reference model starts where the rudder is (mean of the healthy estimates).
        for j in range(N_STATES):
            state_rows[3, j] = w[0] * state_rows[0, j] + w[1] * state_rows[1, j] + w[2] * state_rows[2, j]
        state[ST_COMMAND] = state_rows[3, IDX_THETA]
        started = True

    # Observer correction with this tick's x_n and F_n (a missing sample's innovation is 0).
    size = 2 * N_STATES
    M_T = design[_O_OBSERVER + size * n_active : _O_OBSERVER + size * (n_active + 1)].reshape((2, N_STATES))
    for n in range(3):
        i0 = position_m[n] - state_rows[n, IDX_X]
        i1 = force_N[n] - (state_rows[n, IDX_THETA] * -lever + state_rows[n, IDX_X]) * stiffness[n]
        i0 = 0.0 if i0 != i0 else i0
        i1 = 0.0 if i1 != i1 else i1
        for j in range(N_STATES):
            tick_rows[n, j] = (i0 * M_T[0, j] + i1 * M_T[1, j]) + state_rows[n, j]
    for j in range(N_STATES):
        tick_rows[3, j] = state_rows[3, j]

    # Errors of (9): [e; Delta e] = errors[p] [x_hat; x_M]; E = e + Delta e k_s^T.
    E = design[_O_ERRORS + 24 * pattern : _O_ERRORS + 24 * (pattern + 1)].reshape((6, 4))
    for i in range(6):
        for j in range(N_STATES):
            acc = 0.0
            for m in range(4):
                acc += E[i, m] * tick_rows[m, j]
            tick_rows[4 + i, j] = acc
    size = N_STATES * N_STATES
    K_T = design[_O_SYNC_K + size * n_active : _O_SYNC_K + size * (n_active + 1)].reshape((N_STATES, N_STATES))
    for n in range(3):
        for j in range(N_STATES):
            acc = 0.0
            for m in range(N_STATES):
                acc += tick_rows[7 + n, m] * K_T[m, j]
            tick_rows[10 + n, j] = acc + tick_rows[4 + n, j]

    # The dot products the law uses: K x_hat_n, c . x_hat_n, K x_M, r . Delta e_n, w . E_n.
    size = 4 * N_STATES
    cols = design[_O_COLUMNS + size * n_active : _O_COLUMNS + size * (n_active + 1)].reshape((N_STATES, 4))
    kx = scratch[0]
    deflection = scratch[1]
    r_dot = scratch[2]
    sigma = scratch[3]
    kref = 0.0
    for n in range(3):
        a = 0.0
        b = 0.0
        c = 0.0
        d = 0.0
        for j in range(N_STATES):
            a += tick_rows[n, j] * cols[j, 0]
            b += tick_rows[n, j] * cols[j, 3]
            c += tick_rows[7 + n, j] * cols[j, 2]
            d += tick_rows[10 + n, j] * cols[j, 1]
        kx[n] = a
        deflection[n] = b
        r_dot[n] = c
        sigma[n] = d
    for j in range(N_STATES):
        kref += tick_rows[3, j] * cols[j, 0]

    # Prefiltered command (exact first-order ZOH); gain 1 = no filter.
    state[ST_COMMAND] += consts[CONST_PREFILTER] * (theta_ref_rad - state[ST_COMMAND])
    feedforward = design[_O_PER_N + 2 * n_active]
    switch_share = design[_O_PER_N + 2 * n_active + 1]
    g = feedforward * state[ST_COMMAND]
    u = scratch[4]
    if switches[SW_SYNC]:
        h = consts[CONST_H]
        phi = consts[CONST_PHI]
        s3 = scratch[5]
        for n in range(3):
            if linear_probe and phi <= 0.0:
                s3[n] = 0.0  # the pure sign has no linear part
            elif phi > 0.0:
                s3[n] = _clamp(sigma[n] / phi, 1.0)
            else:
                sg = sigma[n]
                s3[n] = 1.0 if sg > 0.0 else (-1.0 if sg < 0.0 else (0.0 if sg == 0.0 else sg))  # np.sign: NaN stays
        # Exact z of (24): -h mean(s) - h share (s_n - mean(s)) + r . Delta e_n.
        mean_s = w[0] * s3[0] + w[1] * s3[1] + w[2] * s3[2]
        share = -h * switch_share
        for n in range(3):
            z = (s3[n] - mean_s) * share - h * mean_s + r_dot[n]
            u[n] = ((g - kx[n]) + z) if switches[SW_EXPLICIT] else g + z
            out_rows[2, n] = sigma[n]
            out_rows[3, n] = s3[n] * -h
            out_rows[4, n] = z
    else:
        for n in range(3):
            u[n] = g - kx[n]
            out_rows[2, n] = 0.0
            out_rows[3, n] = 0.0
            out_rows[4, n] = 0.0

    spread = scratch[6]
    spread[:] = 0.0
    if switches[SW_FORCE_EQ]:
        # A force sample that did not arrive is replaced by the estimate K (x - r theta).
        F3 = scratch[7]
        for n in range(3):
            f = force_N[n]
            F3[n] = f if f == f else stiffness[n] * deflection[n]
        mean_F = w[0] * F3[0] + w[1] * F3[1] + w[2] * F3[2]
        kp = consts[CONST_KP]
        ki = consts[CONST_KI]
        for n in range(3):
            spread[n] = F3[n] - mean_F
            fe = spread[n] * -kp - force_integral[n] * ki
            u[n] += fe
            out_rows[5, n] = fe
    else:
        for n in range(3):
            out_rows[5, n] = 0.0

    limit = consts[CONST_LIMIT]
    applied = scratch[8]
    for n in range(3):
        u[n] *= mask[n]
        applied[n] = _clamp(u[n], limit)
        out_rows[0, n] = applied[n]
        out_rows[1, n] = u[n]
        saturated[n] = u[n] != applied[n]

    if switches[SW_INTEGRATING]:
        # Conditional integration (anti-windup): freeze a channel's integral when the
        # integral term would push it further into the current limit.
        T = consts[CONST_PERIOD]
        ki = consts[CONST_KI]
        q = scratch[9]
        for n in range(3):
            q[n] = force_integral[n]
            if healthy[n] and not (u[n] != applied[n] and (-ki * spread[n]) * u[n] > 0.0):
                q[n] += spread[n] * T
        # Zero-mean over the healthy channels: the sum is not observable in the spread.
        mean_q = w[0] * q[0] + w[1] * q[1] + w[2] * q[2]
        for n in range(3):
            force_integral[n] = (q[n] - mean_q) * mask[n]

    # Predict x_hat(k+1|k) = A_d x_hat(k|k) + B_d u(k) with the applied current, and the
    # reference model (8) as sampled, aware of the current limit.
    v = g - kref
    v = -limit if -limit > v else v
    u_ref = limit if limit < v else v
    size = (N_STATES + 1) * N_STATES
    P = design[_O_PREDICT + size * n_active : _O_PREDICT + size * (n_active + 1)].reshape((N_STATES + 1, N_STATES))
    for i in range(4):
        drive = applied[i] if i < 3 else u_ref
        for j in range(N_STATES):
            acc = 0.0
            for m in range(N_STATES):
                acc += tick_rows[i, m] * P[m, j]
            state_rows[i, j] = acc + drive * P[N_STATES, j]
    for n in range(3):
        was[n] = healthy[n]
    switches[SW_STARTED] = started
    return n_active


@kernel
def law_step_from(
    theta_ref_rad: float,
    rudder_rate_rad_s: float,
    force_N: FloatArray,
    position_m: FloatArray,
    pressure_Pa: FloatArray,
    spool_m: FloatArray,
    healthy: BoolArray,
    samples: FloatArray,
    switches: BoolArray,
    state: FloatArray,
    design: FloatArray,
    tick_rows: FloatArray,
    out_rows: FloatArray,
) -> int:
    """:func:`law_step` on measurements held outside ``samples`` / ``switches``: copies them in first.

    For callers that keep their own input arrays; one compiled call instead of five numpy copies.
    """
    for n in range(3):
        samples[0, n] = force_N[n]
        samples[1, n] = position_m[n]
        samples[2, n] = pressure_Pa[n]
        samples[3, n] = spool_m[n]
        switches[SW_HEALTHY + n] = healthy[n]
    return law_step(theta_ref_rad, rudder_rate_rad_s, samples, switches, state, design, tick_rows, out_rows)


WarmUpArguments = tuple[float, float, FloatArray, BoolArray, FloatArray, FloatArray, FloatArray, FloatArray]


def warm_up_arguments() -> WarmUpArguments:
    """Arguments of :func:`law_step` with the types a :class:`~hil.control.laws.ControlLaw` passes.

    Only the types matter for compilation (float64 / bool, C-contiguous, same ranks); the
    values are a harmless all-healthy tick with every feature on.
    """
    switches = np.zeros(N_SWITCHES, dtype=bool)
    switches[SW_HEALTHY : SW_HEALTHY + 3] = True
    switches[SW_SYNC : SW_EXPLICIT + 1] = True
    design = np.zeros(DESIGN_SIZE)
    views = design_views(design)
    views["consts"][:] = (0.1, 1.0, 0.1, 0.05, 0.0, 0.0, 1.0, 1e-3)
    views["stiffness"][:] = 1.0
    views["area"][:] = 1.0
    views["weights"][:] = 1.0 / 3.0
    views["masks"][:] = 1.0
    return (
        0.0,
        0.0,
        np.zeros((N_SAMPLES, 3)),
        switches,
        np.zeros(N_STATE),
        design,
        np.zeros((N_TICK_ROWS, N_STATES)),
        np.zeros((N_OUT_ROWS, 3)),
    )


@register_warm_up(__name__)
def _warm_up() -> None:
    theta, rate, samples, switches, state, design, tick_rows, out_rows = warm_up_arguments()
    law_step(theta, rate, samples, switches, state, design, tick_rows, out_rows)
    law_step_from(
        theta,
        rate,
        samples[0].copy(),
        samples[1].copy(),
        samples[2].copy(),
        samples[3].copy(),
        switches[SW_HEALTHY : SW_HEALTHY + 3].copy(),
        samples,
        switches,
        state,
        design,
        tick_rows,
        out_rows,
    )
