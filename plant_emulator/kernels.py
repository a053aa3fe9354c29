"""Compiled substep loops of the plant: one rig (:class:`~plant_emulator.model.Plant`) and many
(:class:`~plant_emulator.batch.BatchPlant`).

These kernels are the fast copy of :mod:`plant_emulator.reference` (the numpy loops they
replaced, kept as the specification): the same ping-pong buffer, the same matrices, the same
orifice correction.  One substep is::

    g_n  = xv_n (sqrt(Ps_n - sgn(xv_n) P_n) - sqrt(Ps_nom,n))   or  -xv_n sqrt(Ps_nom,n) if the head <= 0
    z+   = M [z, u, g_newest, g_previous]                       (14 x 24 matrix-vector product)

that is 3 square roots and 336 multiply-adds (672 FLOPs, the count the benchmark uses).

Arithmetic order: the one-rig kernel computes every output ``z+_i`` as
``((0 + M_i0 r_0) + M_i1 r_1) + ... + M_i23 r_23``, a product then a sum (numba fuses no
multiply-add without ``fastmath``), so it gives the bits of its own Python source.  A batch
steps a group of at least :data:`GEMM_MIN_RIGS` rigs that share a matrix with one BLAS
``dgemm`` per substep (a different summation order: rounding-level differences), a smaller
group rig by rig with the one-rig kernel (the bits of :class:`~plant_emulator.model.Plant`).
The numpy reference sums in BLAS's order; ``tests/plant/test_kernels.py`` holds the kernels
to it (tolerance in ``docs/model.md``).

Why the one-rig loop runs over the 14 outputs in the inner loop (matrices passed transposed,
``(24, 14)``): no reduction in the inner loop, 14 independent sums.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from hil.arrays import FloatArray, IntArray
from hil.jit import kernel, register_warm_up

#: Smallest group of rigs sharing one matrix that the batch kernel steps with one matrix product
#: per substep; smaller groups go rig by rig. Measured per rig-substep (CPU time): rig by rig 83 ns,
#: the dgemm alone 49 ns for 4 rigs, 23 for 8, 12 for 64.
GEMM_MIN_RIGS = 4

# Ping-pong buffer offsets (see plant_emulator.model.pingpong_matrices): the row a substep
# reads, the z it writes, where it reads P and xv, and the correction slot it writes.
_ROW = (0, 18)
_OUT = (28, 0)
_READ = (8, 36)
_SLOT = (18, 21)
_INPUT = (14, 24)
_NZ = 14
#: Offsets in the ``io`` array of :func:`plant_step`.
IO_NULL_BIAS = 0
IO_TORQUE = 3
IO_SUPPLY = 4
IO_SQRT_NOMINAL = 7
IO_SIZE = 10
_NROW = 24


@kernel
def orifice_correction(p_Pa: float, xv_m: float, supply_Pa: float, sqrt_nominal: float) -> float:
    """``g = xv (sqrt(max(0, Ps - sgn(xv) P)) - sqrt(Ps_nom))`` [m Pa^0.5] (``Q - KQx xv = K_v g``)."""
    head = supply_Pa - p_Pa if xv_m >= 0.0 else supply_Pa + p_Pa
    if head > 0.0:
        return xv_m * (math.sqrt(head) - sqrt_nominal)
    return -xv_m * sqrt_nominal


@kernel
def rig_substeps(
    buf: FloatArray,
    cur: int,
    n: int,
    mt_a: FloatArray,
    mt_b: FloatArray,
    supply_Pa: FloatArray,
    sqrt_nominal: FloatArray,
    restart: bool,
) -> int:
    """Advance one rig ``n`` substeps in its ping-pong buffer (inputs already in it); returns the new row.

    Parameters
    ----------
    buf : ndarray, shape (42,)
        The ping-pong buffer of :class:`~plant_emulator.model.Plant` (modified in place).
    cur : int
        Row holding the current state (0 or 1).
    n : int
        Substeps.
    mt_a, mt_b : ndarray, shape (24, 14)
        Transposes of the two ping-pong substep matrices.
    supply_Pa, sqrt_nominal : ndarray, shape (3,)
        Supply pressure [Pa] and ``sqrt`` of the nominal supply [Pa^0.5] per channel.
    restart : bool
        No previous correction (start, or a channel reconnected): start with a zero slope.
    """
    if restart:
        rd = _READ[cur]
        for c in range(3):
            g = orifice_correction(buf[rd + c], buf[rd + 3 + c], supply_Pa[c], sqrt_nominal[c])
            buf[_SLOT[0] + c] = g
            buf[_SLOT[1] + c] = g
    acc = np.empty(_NZ)
    for _ in range(n):
        rd, slot, ro, wo = _READ[cur], _SLOT[cur], _ROW[cur], _OUT[cur]
        mt = mt_a if cur == 0 else mt_b
        for c in range(3):
            buf[slot + c] = orifice_correction(buf[rd + c], buf[rd + 3 + c], supply_Pa[c], sqrt_nominal[c])
        for i in range(_NZ):
            acc[i] = 0.0
        for j in range(_NROW):
            r = buf[ro + j]
            for i in range(_NZ):
                acc[i] += mt[j, i] * r
        for i in range(_NZ):
            buf[wo + i] = acc[i]
        cur = 1 - cur
    return cur


@kernel
def plant_step(
    buf: FloatArray,
    cur: int,
    n: int,
    mats_t: FloatArray,
    io: FloatArray,
    restart: bool,
    c1: float,
    c2: float,
    c3: float,
) -> int:
    """One step of :class:`~plant_emulator.model.Plant`: write the inputs, then :func:`rig_substeps`.

    Parameters
    ----------
    buf, cur, n
        As for :func:`rig_substeps`: the ping-pong buffer (modified in place), the row of the
        current state, the number of substeps.
    mats_t : ndarray, shape (2, 24, 14)
        Transposes of the two ping-pong substep matrices.
    io : ndarray, shape (IO_SIZE,)
        Null bias [A] (3), load torque [N m], supply pressure [Pa] (3), ``sqrt`` of the nominal
        supply [Pa^0.5] (3), at offsets ``IO_*``.
    restart : bool
        No previous correction: start with a zero slope.
    c1, c2, c3 : float
        Servo-valve currents [A], held over the step.

    Returns
    -------
    int
        The row holding the new state.
    """
    currents = (c1 + io[IO_NULL_BIAS], c2 + io[IO_NULL_BIAS + 1], c3 + io[IO_NULL_BIAS + 2])
    for row in range(2):
        for k in range(3):
            buf[_INPUT[row] + k] = currents[k]
        buf[_INPUT[row] + 3] = io[IO_TORQUE]
    return rig_substeps(
        buf,
        cur,
        n,
        mats_t[0],
        mats_t[1],
        io[IO_SUPPLY : IO_SUPPLY + 3],
        io[IO_SQRT_NOMINAL : IO_SQRT_NOMINAL + 3],
        restart,
    )


@kernel
def plant_step_switching(
    buf: FloatArray,
    cur: int,
    n: int,
    mats_t: FloatArray,
    io: FloatArray,
    restart: bool,
    currents_A: FloatArray,
    starts: IntArray,
    n_segments: int,
) -> int:
    """One step of :class:`~plant_emulator.model.Plant` whose currents switch at given substeps.

    Segment ``s`` holds ``currents_A[s]`` over substeps ``starts[s]`` up to ``starts[s + 1]`` (the
    last one up to ``n``): a command applied at the substep after its arrival (actuator
    electronics), or a fixed command latency. Each segment is :func:`plant_step`'s input write
    followed by :func:`rig_substeps`, so one segment gives :func:`plant_step`'s bits and ``m``
    segments the bits of ``m`` calls of it on the same plant.

    Parameters
    ----------
    buf, cur, n, mats_t, io, restart
        As :func:`plant_step`.
    currents_A : ndarray, shape (>= n_segments, 3)
        Servo-valve currents [A] of each segment (null bias added here).
    starts : ndarray of int64, shape (>= n_segments,)
        First substep of each segment: ``starts[0] == 0``, non-decreasing, below ``n`` (checked by
        :meth:`~plant_emulator.model.Plant.step_switching`); an empty segment is skipped.
    n_segments : int
        Segments used (the arrays may be longer: preallocated by the caller).

    Returns
    -------
    int
        The row holding the new state; ``-1`` (nothing stepped) if the starts are out of order or
        range, or a current is not finite: checked here, where it costs nanoseconds, not in Python.
    """
    if n_segments < 1 or starts[0] != 0 or starts[n_segments - 1] >= n:
        return -1
    for s in range(n_segments):
        if s > 0 and starts[s] < starts[s - 1]:
            return -1
        for k in range(3):
            if not math.isfinite(currents_A[s, k]):
                return -1
    sup = io[IO_SUPPLY : IO_SUPPLY + 3]
    sqn = io[IO_SQRT_NOMINAL : IO_SQRT_NOMINAL + 3]
    first = restart
    for s in range(n_segments):
        end = starts[s + 1] if s + 1 < n_segments else n
        length = end - starts[s]
        if length <= 0:
            continue
        for row in range(2):
            for k in range(3):
                buf[_INPUT[row] + k] = currents_A[s, k] + io[IO_NULL_BIAS + k]
            buf[_INPUT[row] + 3] = io[IO_TORQUE]
        cur = rig_substeps(buf, cur, length, mats_t[0], mats_t[1], sup, sqn, first)
        first = False
    return cur


@kernel
def batch_substeps(
    buf: FloatArray,
    cur: int,
    n: int,
    m_a: FloatArray,
    m_b: FloatArray,
    mt_a: FloatArray,
    mt_b: FloatArray,
    order: IntArray,
    group_start: IntArray,
    supply_Pa: FloatArray,
    sqrt_nominal: FloatArray,
    restart: npt.NDArray[np.bool_],
) -> int:
    """Advance every rig of a batch ``n`` substeps (inputs already written); returns the new row.

    A group of at least :data:`GEMM_MIN_RIGS` rigs sharing one matrix is gathered into one
    contiguous ping-pong buffer and stepped with one matrix product per substep (BLAS
    ``dgemm``, 14 x 24 times 24 x rigs); a smaller group rig by rig with :func:`rig_substeps`
    (the bits of :class:`~plant_emulator.model.Plant`).

    Parameters
    ----------
    buf : ndarray, shape (42, n_rigs)
        Ping-pong buffers of all rigs, rigs along the last axis.
    cur : int
        Row holding the current state (0 or 1), common to all rigs.
    n : int
        Substeps.
    m_a, m_b : ndarray, shape (n_groups, 14, 24)
        The two ping-pong substep matrices of each group of rigs sharing parameters and configuration.
    mt_a, mt_b : ndarray, shape (n_groups, 24, 14)
        Their transposes.
    order : ndarray of int64, shape (n_rigs,)
        Rig indices sorted by group.
    group_start : ndarray of int64, shape (n_groups + 1,)
        Group ``g`` is ``order[group_start[g]:group_start[g + 1]]``.
    supply_Pa, sqrt_nominal : ndarray, shape (3, n_rigs)
        Supply pressure [Pa] and ``sqrt`` of the nominal supply [Pa^0.5].
    restart : ndarray of bool, shape (n_rigs,)
        Rigs without a previous correction (start with a zero slope).
    """
    n_rigs = buf.shape[1]
    col = np.empty(42)
    sup = np.empty(3)
    sqn = np.empty(3)
    for g in range(group_start.shape[0] - 1):
        lo, hi = group_start[g], group_start[g + 1]
        ng = hi - lo
        if ng < GEMM_MIN_RIGS:
            for q in range(lo, hi):
                k = order[q]
                for r in range(42):
                    col[r] = buf[r, k]
                for c in range(3):
                    sup[c] = supply_Pa[c, k]
                    sqn[c] = sqrt_nominal[c, k]
                rig_substeps(col, cur, n, mt_a[g], mt_b[g], sup, sqn, restart[k])
                for r in range(42):
                    buf[r, k] = col[r]
            continue
        in_place = ng == n_rigs  # one group of every rig, in order: step the buffer itself, no gather
        if in_place:
            sub, gsup, gsqn = buf, supply_Pa, sqrt_nominal
        else:
            sub = np.empty((42, ng))
            gsup = np.empty((3, ng))
            gsqn = np.empty((3, ng))
        for lane in range(ng):
            k = order[lo + lane]
            if not in_place:
                for r in range(42):
                    sub[r, lane] = buf[r, k]
                for c in range(3):
                    gsup[c, lane] = supply_Pa[c, k]
                    gsqn[c, lane] = sqrt_nominal[c, k]
            if restart[k]:
                rd = _READ[cur]
                for c in range(3):
                    gk = orifice_correction(sub[rd + c, lane], sub[rd + 3 + c, lane], gsup[c, lane], gsqn[c, lane])
                    sub[_SLOT[0] + c, lane] = gk
                    sub[_SLOT[1] + c, lane] = gk
        row = cur
        for _ in range(n):
            rd, slot = _READ[row], _SLOT[row]
            for c in range(3):
                for lane in range(ng):
                    sub[slot + c, lane] = orifice_correction(
                        sub[rd + c, lane], sub[rd + 3 + c, lane], gsup[c, lane], gsqn[c, lane]
                    )
            if row == 0:
                np.dot(m_a[g], sub[0:24], sub[28:42])
            else:
                np.dot(m_b[g], sub[18:42], sub[0:14])
            row = 1 - row
        if not in_place:
            for lane in range(ng):
                k = order[lo + lane]
                for r in range(42):
                    buf[r, k] = sub[r, lane]
    return cur if n % 2 == 0 else 1 - cur


#: Kinds of sensor fault passed to :func:`sensor_readings`.
FAULT_OFFSET = 0
FAULT_VARIANCE = 1
#: Rows of the ``spec`` array of :func:`sensor_readings`.
SPEC_BIAS, SPEC_DRIFT, SPEC_VARIANCE, SPEC_SIGMA = 0, 1, 2, 3


@kernel
def sensor_readings(
    force_N: FloatArray,
    position_m: FloatArray,
    pressure_Pa: FloatArray,
    spool_m: FloatArray,
    theta_rad: float,
    theta_dot_rad_s: float,
    t_s: float,
    spec: FloatArray,
    noise: FloatArray,
    fault_ids: IntArray,
    fault_value: FloatArray,
    n_faults: int,
    out: FloatArray,
) -> None:
    """The 14 sensor readings ``true + offset + sigma noise`` into ``out`` (order of ``plant_emulator.sensors``).

    ``offset = bias + drift t`` plus, in order, each ``FAULT_OFFSET`` fault's value; with any
    ``FAULT_VARIANCE`` fault every ``sigma`` is ``sqrt(variance + the faults' variances)``
    (the same operations, in the same order, as :func:`plant_emulator.reference.measure`).

    ``spec`` rows (``SPEC_*``): bias, drift per second, variance, ``sqrt(variance)`` of each sensor;
    ``fault_ids`` rows: kind (``FAULT_*``), sensor index of each of the first ``n_faults`` faults.
    """
    n = out.shape[0]
    offset = np.empty(n)
    for i in range(n):
        offset[i] = spec[SPEC_BIAS, i] + spec[SPEC_DRIFT, i] * t_s
    noisy = False
    var = spec[SPEC_VARIANCE].copy()
    for f in range(n_faults):
        i = fault_ids[1, f]
        if fault_ids[0, f] == FAULT_OFFSET:
            offset[i] += fault_value[f]
        else:
            var[i] += fault_value[f]
            noisy = True
    for c in range(3):
        out[c] = force_N[c]
        out[3 + c] = position_m[c]
        out[6 + c] = pressure_Pa[c]
        out[9 + c] = spool_m[c]
    out[12] = theta_rad
    out[13] = theta_dot_rad_s
    for i in range(n):
        s = math.sqrt(var[i]) if noisy else spec[SPEC_SIGMA, i]
        out[i] = out[i] + offset[i] + s * noise[i]


# The emulator's sample of a tick (:func:`emulator_sample`) ------------------------------------------

#: Offsets in the ``out`` array of :func:`emulator_sample`: the state sampled (14, order of
#: ``hil.params.STATE_NAMES``), the attachment forces ``K (x - r theta)`` [N] (3), the 14 sensor
#: readings (order of ``plant_emulator.sensors``), then the feedback frames' values (``FB_*``).
OUT_STATE = 0
OUT_FORCE = 14
OUT_READINGS = 17
OUT_FEEDBACK = 31
#: Offsets of each feedback frame's values in the feedback block, in ``hil.rig.frames.FEEDBACK_ORDER``.
FB_FORCE = 0  # Force1..3, FailSafe1..3
FB_POSITION = 6  # Position1..3
FB_RUDDER = 9  # RudderAngle, RudderRate
FB_PRESSURE = 11  # LoadPressure1..3
FB_SPOOL_STATUS = 14  # SpoolPosition1..3, ChannelMode1..3, CmdTimeout1..3, SupplyLow1..3
FB_FORCE_POSITION_FD = 26  # Force1..3, FailSafe1..3, Position1..3
FB_SIZE = 35
OUT_SIZE = OUT_FEEDBACK + FB_SIZE
#: Offsets in the ``ctx`` array of :func:`emulator_sample` (what the node decides, changed seldom).
CTX_FAIL_SAFE = 0  # 1.0 for a channel in fail-safe damping (3)
CTX_MODE = 3  # DBC raw mode each channel runs (3)
CTX_SILENT = 6  # 1.0 for a channel whose bus node a fault silences (3): its samples go as SNA
CTX_SUPPLY_LOW_PA = 9  # SupplyLowN is set below this supply pressure [Pa]
CTX_STIFFNESS = 10  # attachment stiffness K of each channel [N/m] (3)
CTX_LEVER = 13  # lever arm r [m]
CTX_ROW_STATE = 14  # where in the node's work array (WORK_*) the sample also writes the state (telemetry)
CTX_SIZE = 15
#: The plant's memory passed to :func:`emulator_tick`: its ping-pong buffer, then its ``io`` array.
MEM_BUF = 0
MEM_IO = 42
MEM_SIZE = MEM_IO + IO_SIZE
#: A node's work array for :func:`emulator_tick`: the context, the sample (``OUT_*``), a scratch state
#: (where the state goes without telemetry), then the node's telemetry row, if any.
WORK_CTX = 0
WORK_OUT = CTX_SIZE
WORK_SCRATCH = WORK_OUT + OUT_SIZE
WORK_ROW = WORK_SCRATCH + _NZ
#: Rows of the ``sensor`` array of :func:`emulator_sample`: ``SPEC_*`` rows, the stuck sensors (state
#: ``STUCK_*`` and the value they repeat), then a block of ``NOISE_BLOCK`` readings' noise draws (drawn
#: ahead in one call: the generator gives the same numbers in one call as in many).
SENSOR_STUCK = 4
SENSOR_STUCK_VALUE = 5
SENSOR_NOISE = 6
NOISE_BLOCK = 64
SENSOR_ROWS = SENSOR_NOISE + NOISE_BLOCK
#: States of a sensor in the ``SENSOR_STUCK`` row.
STUCK_NO, STUCK_HOLD, STUCK_NOW = 0.0, 1.0, 2.0


@kernel
def feedback_values(readings: FloatArray, supply_Pa: FloatArray, ctx: FloatArray, fb: FloatArray) -> None:
    """The feedback frames' values (``FB_*`` blocks of ``fb``) from the 14 sensor ``readings``.

    A silent channel's samples are NaN (SNA on the wire); fail-safe, command-timeout and supply-low
    flags are 1.0 or 0.0, modes the DBC's raw values (``ctx``, layout ``CTX_*``); ``supply_Pa``: the
    supply pressure of each channel [Pa].
    """
    for c in range(3):
        silent = ctx[CTX_SILENT + c] != 0.0
        force = math.nan if silent else readings[c]
        position = math.nan if silent else readings[3 + c]
        fail_safe = ctx[CTX_FAIL_SAFE + c]
        fb[FB_FORCE + c] = force
        fb[FB_FORCE + 3 + c] = fail_safe
        fb[FB_POSITION + c] = position
        fb[FB_PRESSURE + c] = math.nan if silent else readings[6 + c]
        fb[FB_SPOOL_STATUS + c] = math.nan if silent else readings[9 + c]
        fb[FB_SPOOL_STATUS + 3 + c] = ctx[CTX_MODE + c]
        fb[FB_SPOOL_STATUS + 6 + c] = fail_safe
        fb[FB_SPOOL_STATUS + 9 + c] = 1.0 if supply_Pa[c] < ctx[CTX_SUPPLY_LOW_PA] else 0.0
        fb[FB_FORCE_POSITION_FD + c] = force
        fb[FB_FORCE_POSITION_FD + 3 + c] = fail_safe
        fb[FB_FORCE_POSITION_FD + 6 + c] = position
    fb[FB_RUDDER] = readings[12]
    fb[FB_RUDDER + 1] = readings[13]


@kernel
def emulator_sample(
    buf: FloatArray,
    cur: int,
    io: FloatArray,
    ctx: FloatArray,
    sensor: FloatArray,
    fault_ids: IntArray,
    fault_value: FloatArray,
    n_faults: int,
    t_s: float,
    noise_row: int,
    out: FloatArray,
    row_state: FloatArray,
) -> None:
    """The plant emulator's sample of tick k in one call: the state at ``t_k``, its forces and, with
    ``measure``, the sensor readings and the feedback frames' values (:class:`~plant_emulator.node.EmulatorNode`).

    The same IEEE operations in the same order as :func:`plant_emulator.reference.emulator_sample`
    (the specification): the forces of :class:`~plant_emulator.model.PlantState`, the readings of
    :func:`sensor_readings`, the values of :func:`feedback_values`.

    Parameters
    ----------
    buf : ndarray, shape (42,)
        The plant's ping-pong buffer; ``cur`` the row holding the state (0 or 1).
    io : ndarray, shape (IO_SIZE,)
        The plant's inputs (``IO_*``: the supply pressure is read).
    ctx : ndarray, shape (CTX_SIZE,)
        Fail-safe flags, raw modes, silent channels, supply-low threshold, stiffness and lever (``CTX_*``).
    sensor : ndarray, shape (SENSOR_ROWS, 14)
        Bias, drift per second, variance, ``sqrt(variance)``, stuck state (``STUCK_*``) and stuck value of
        each sensor, then the noise block (``SENSOR_*`` rows). A sensor ``STUCK_NOW`` reads once, keeps that
        value in its stuck value row and becomes ``STUCK_HOLD``; one ``STUCK_HOLD`` repeats it.
    fault_ids, fault_value, n_faults
        The active offset and variance faults, as :func:`sensor_readings` takes them.
    t_s : float
        Time of the sample [s].
    noise_row : int
        Row of ``sensor`` holding this reading's standard normal draws; negative: no reading, the state
        and forces only (no noise used, readings and feedback values left as they were).
    out : ndarray, shape (OUT_SIZE,)
        Written at ``OUT_*``.
    row_state : ndarray, shape (14,)
        Also receives the state (the telemetry row's raw state).
    """
    z0 = 0 if cur == 0 else 28
    for i in range(_NZ):
        v = buf[z0 + i]
        out[OUT_STATE + i] = v
        row_state[i] = v
    theta = buf[z0]
    lever = ctx[CTX_LEVER]
    for c in range(3):
        out[OUT_FORCE + c] = ctx[CTX_STIFFNESS + c] * (buf[z0 + 2 + c] - lever * theta)
    if noise_row < 0:
        return
    rd = out[OUT_READINGS : OUT_READINGS + 14]
    sensor_readings(
        out[OUT_FORCE : OUT_FORCE + 3],
        buf[z0 + 2 : z0 + 5],
        buf[z0 + 8 : z0 + 11],
        buf[z0 + 11 : z0 + 14],
        theta,
        buf[z0 + 1],
        t_s,
        sensor,
        sensor[noise_row],
        fault_ids,
        fault_value,
        n_faults,
        rd,
    )
    for i in range(14):
        state = sensor[SENSOR_STUCK, i]
        if state == STUCK_NOW:
            sensor[SENSOR_STUCK_VALUE, i] = rd[i]
            sensor[SENSOR_STUCK, i] = STUCK_HOLD
        elif state == STUCK_HOLD:
            rd[i] = sensor[SENSOR_STUCK_VALUE, i]
    feedback_values(rd, io[IO_SUPPLY : IO_SUPPLY + 3], ctx, out[OUT_FEEDBACK:])


@kernel
def emulator_tick(
    mem: FloatArray,
    cur: int,
    n: int,
    mats_t: FloatArray,
    restart: bool,
    currents_A: FloatArray,
    starts: IntArray,
    n_segments: int,
    work: FloatArray,
    sensor: FloatArray,
    t_s: float,
    noise_row: int,
) -> int:
    """A plant emulator's tick in one call: the period :func:`plant_step_switching`, then
    :func:`emulator_sample` at its end, no sensor fault acting (the bits of the two calls one after the other).

    The arrays come packed (each array argument costs the call about 0.1 us to check and unpack): ``mem``
    is the plant's buffer and ``io`` (``MEM_*``), ``work`` the node's context, sample and telemetry row
    (``WORK_*``; the state also goes to ``work[ctx[CTX_ROW_STATE]:][:14]``). The other parameters are those
    of the two kernels. Returns the row holding the new state, or ``-1`` with nothing stepped and nothing
    sampled if the segments are invalid (see :func:`plant_step_switching`).
    """
    buf, io = mem[MEM_BUF:MEM_IO], mem[MEM_IO:MEM_SIZE]
    cur = plant_step_switching(buf, cur, n, mats_t, io, restart, currents_A, starts, n_segments)
    if cur < 0:
        return -1
    ctx = work[WORK_CTX : WORK_CTX + CTX_SIZE]
    row = int(ctx[CTX_ROW_STATE])
    no_ids, no_values = np.zeros((2, 1), dtype=np.int64), np.zeros(1)
    emulator_sample(
        buf,
        cur,
        io,
        ctx,
        sensor,
        no_ids,
        no_values,
        0,
        t_s,
        noise_row,
        work[WORK_OUT : WORK_OUT + OUT_SIZE],
        work[row : row + _NZ],
    )
    return cur


_compiled = False


def ensure_compiled() -> None:
    """Compile (or load) the kernels once per process, if :func:`hil.jit.warm_up` has not yet.

    ``Plant``, ``BatchPlant`` and ``SensorModel`` call it when they are made, so that a loop that
    builds its plant before starting its clock never compiles (or loads a cache, 0.3-0.5 s) in its
    first tick, even where nobody called ``hil.jit.warm_up()``.
    """
    if not _compiled:
        warm_up()


@register_warm_up(__name__)
def warm_up() -> None:
    """Compile (or load from the cache) the kernels on the argument types the plants pass."""
    global _compiled
    io = np.zeros(IO_SIZE)
    io[IO_SUPPLY : IO_SUPPLY + 3] = 1e7
    for restart in (True, False):
        plant_step(np.zeros(42), 0, 2, np.zeros((2, 24, 14)), io, restart, 0.0, 0.0, 0.0)
        plant_step_switching(
            np.zeros(42),
            0,
            2,
            np.zeros((2, 24, 14)),
            io,
            restart,
            np.zeros((2, 3)),
            np.array([0, 1], dtype=np.int64),
            2,
        )
    n_rigs = GEMM_MIN_RIGS + 1
    bbuf = np.zeros((42, n_rigs))
    m = np.zeros((2, 14, 24))
    mts = np.zeros((2, 24, 14))
    sup = np.full((3, n_rigs), 1e7)
    batch_substeps(
        bbuf,
        0,
        2,
        m,
        m,
        mts,
        mts,
        np.arange(n_rigs, dtype=np.int64),
        np.array([0, 1, n_rigs], dtype=np.int64),
        sup,
        np.sqrt(sup),
        np.ones(n_rigs, dtype=np.bool_),
    )
    three, fourteen = np.zeros(3), np.zeros(14)
    kinds = np.array([FAULT_OFFSET, FAULT_VARIANCE], dtype=np.int64)
    sensor_readings(
        three,
        three,
        three,
        three,
        0.0,
        0.0,
        0.0,
        np.zeros((4, 14)),
        fourteen,
        np.stack([kinds, np.zeros(2, dtype=np.int64)]),
        np.zeros(2),
        2,
        np.empty(14),
    )
    work = np.zeros(WORK_ROW)
    work[WORK_CTX + CTX_ROW_STATE] = WORK_SCRATCH
    emulator_tick(
        np.zeros(MEM_SIZE),
        0,
        2,
        np.zeros((2, 24, 14)),
        False,
        np.zeros((2, 3)),
        np.array([0, 1], dtype=np.int64),
        2,
        work,
        np.zeros((SENSOR_ROWS, 14)),
        0.0,
        SENSOR_NOISE,
    )
    for noise_row in (SENSOR_NOISE, -1):
        emulator_sample(
            np.zeros(42),
            1,
            io,
            np.zeros(CTX_SIZE),
            np.zeros((SENSOR_ROWS, 14)),
            np.stack([kinds, np.zeros(2, dtype=np.int64)]),
            np.zeros(2),
            0,
            0.0,
            noise_row,
            np.zeros(OUT_SIZE),
            np.zeros(14),
        )
    _compiled = True
