"""The plant's substep loops and sensor model in plain numpy: the readable specification of
:mod:`plant_emulator.kernels`.

These are the loops :class:`~plant_emulator.model.Plant` and
:class:`~plant_emulator.batch.BatchPlant` ran before they were compiled, unchanged, on the
same ping-pong buffer (see :func:`plant_emulator.model.pingpong_matrices`).  The tests hold
the kernels to them; the benchmark times them side by side.  :class:`ReferencePlant` and
:class:`ReferenceBatchPlant` are the two plants stepped by these loops (same public API).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np

from hil.arrays import FloatArray, IntArray
from hil.params import N_CHANNELS, RigParameters

from .batch import BatchPlant
from .faults import SensorEffect
from .kernels import (
    CTX_FAIL_SAFE,
    CTX_LEVER,
    CTX_MODE,
    CTX_ROW_STATE,
    CTX_SILENT,
    CTX_SIZE,
    CTX_STIFFNESS,
    CTX_SUPPLY_LOW_PA,
    FAULT_OFFSET,
    FB_FORCE,
    FB_FORCE_POSITION_FD,
    FB_POSITION,
    FB_PRESSURE,
    FB_RUDDER,
    FB_SPOOL_STATUS,
    IO_SUPPLY,
    OUT_FEEDBACK,
    OUT_FORCE,
    OUT_READINGS,
    OUT_SIZE,
    OUT_STATE,
    SENSOR_STUCK,
    SENSOR_STUCK_VALUE,
    SPEC_BIAS,
    SPEC_DRIFT,
    SPEC_VARIANCE,
    STUCK_HOLD,
    STUCK_NOW,
    WORK_CTX,
    WORK_OUT,
)
from .model import (
    N_STATES,
    POSITION,
    PP_READ,
    PP_ROWS,
    PP_SLOT_A,
    PP_SLOT_B,
    PP_Z,
    PRESSURE,
    SPOOL,
    THETA,
    THETA_DOT,
    ModelError,
    Plant,
    RigConfig,
    discretise,
    pingpong_matrices,
)
from .model import PlantState as PlantState
from .sensors import N_SENSORS, Measurement, SensorModel, _index

#: Above this many distinct (parameters, configuration) groups the reference uses one stacked product.
MAX_GROUPS = 4

Groups = list[tuple[np.ndarray | None, FloatArray, FloatArray]]


def plant_substeps(
    buf: FloatArray,
    cur: int,
    n: int,
    step_a: FloatArray,
    step_b: FloatArray,
    supply_Pa: Sequence[float],
    sqrt_nominal: Sequence[float],
    restart: bool,
) -> int:
    """Advance one rig ``n`` substeps in its ping-pong buffer (inputs already written); returns the new row.

    The orifice correction ``g_n = xv (sqrt(max(0, Ps - sgn(xv) P)) - sqrt(Ps_nom))`` in Python
    floats, then one ``numpy.dot`` of the 14 x 24 substep matrix per substep.
    """
    read0, read1 = buf[PP_READ[0]], buf[PP_READ[1]]
    slot_a, slot_b = buf[PP_SLOT_A], buf[PP_SLOT_B]
    z0, z1 = buf[PP_Z[0]], buf[PP_Z[1]]
    row0, row1 = buf[PP_ROWS[0]], buf[PP_ROWS[1]]
    ps1, ps2, ps3 = supply_Pa
    sq1, sq2, sq3 = sqrt_nominal
    sqrt = math.sqrt
    dot = np.dot

    def correction(read: FloatArray) -> tuple[float, float, float]:
        """The three channels' orifice corrections ``g`` from the row of (pressures, spool positions)."""
        p1, p2, p3, x1, x2, x3 = read.tolist()
        h1 = ps1 - p1 if x1 >= 0.0 else ps1 + p1
        h2 = ps2 - p2 if x2 >= 0.0 else ps2 + p2
        h3 = ps3 - p3 if x3 >= 0.0 else ps3 + p3
        return (
            x1 * (sqrt(h1) - sq1) if h1 > 0.0 else -x1 * sq1,
            x2 * (sqrt(h2) - sq2) if h2 > 0.0 else -x2 * sq2,
            x3 * (sqrt(h3) - sq3) if h3 > 0.0 else -x3 * sq3,
        )

    if restart:
        # no previous correction yet: start with a zero slope (exponential Euler)
        g = correction(read0 if cur == 0 else read1)
        slot_a[:] = g
        slot_b[:] = g
    for _ in range(n):
        # orifice correction g_n = xv (sqrt(max(0, Ps - sgn(xv) P)) - sqrt(Ps_nom)),
        # Q_n - KQx_n xv_n = K_v,n g_n (K_v is in the matrices)
        g = correction(read0 if cur == 0 else read1)
        if cur == 0:
            slot_a[:] = g
            dot(step_a, row0, out=z1)
            cur = 1
        else:
            slot_b[:] = g
            dot(step_b, row1, out=z0)
            cur = 0
    return cur


def batch_groups(
    params_list: Sequence[RigParameters], configs: Sequence[RigConfig], substep_s: float
) -> tuple[Groups | None, tuple[FloatArray, FloatArray] | None]:
    """The reference's matrices: one per group of rigs sharing (parameters, configuration), or a stack.

    Returns ``(groups, None)`` with ``(rig indices or None for all, m0, m1)`` per group when there
    are at most :data:`MAX_GROUPS` groups, else ``(None, (m0, m1))`` with per-rig matrices of
    shape (14, 24, n_rigs).
    """
    n_rigs = len(params_list)
    keys: dict[tuple[RigParameters, RigConfig], list[int]] = {}
    for k, (p, c) in enumerate(zip(params_list, configs, strict=True)):
        keys.setdefault((p, c), []).append(k)
    mats = {key: pingpong_matrices(discretise(key[0], key[1], substep_s)) for key in keys}
    if len(keys) <= MAX_GROUPS:
        groups: Groups = []
        for key, idx in keys.items():
            rigs = None if len(idx) == n_rigs else np.array(idx)
            groups.append((rigs, mats[key][0], mats[key][1]))
        return groups, None
    m0 = np.empty((N_STATES, PP_ROWS[0].stop - PP_ROWS[0].start, n_rigs))
    m1 = np.empty_like(m0)
    for key, idx in keys.items():
        m0[:, :, idx] = mats[key][0][:, :, None]
        m1[:, :, idx] = mats[key][1][:, :, None]
    return None, (m0, m1)


def batch_correction(
    buf: FloatArray, row: int, supply_Pa: FloatArray, sqrt_nominal: FloatArray, out: FloatArray, work: FloatArray
) -> None:
    """Orifice correction ``g = xv (sqrt(max(0, Ps - sgn(xv) P)) - sqrt(Ps_nom))`` of every rig, from row ``row``."""
    read = buf[PP_READ[row]]
    P, xv = read[:N_CHANNELS], read[N_CHANNELS:]
    np.sign(xv, out=work)
    work *= P
    np.subtract(supply_Pa, work, out=work)
    np.maximum(work, 0.0, out=work)
    np.sqrt(work, out=work)
    work -= sqrt_nominal
    np.multiply(work, xv, out=out)


def batch_substeps(
    buf: FloatArray,
    cur: int,
    n: int,
    groups: Groups | None,
    stacked: tuple[FloatArray, FloatArray] | None,
    supply_Pa: FloatArray,
    sqrt_nominal: FloatArray,
    restart: np.ndarray,
) -> int:
    """Advance every rig of a batch ``n`` substeps (inputs already written); returns the new row.

    One ``matmul`` per group per substep (``einsum`` over per-rig matrices for a stack) and eight
    element-wise numpy operations for the orifice correction.  ``restart`` is cleared.
    """
    slots = (buf[PP_SLOT_A], buf[PP_SLOT_B])
    rows = (buf[PP_ROWS[0]], buf[PP_ROWS[1]])
    zs = (buf[PP_Z[0]], buf[PP_Z[1]])
    work = np.empty((N_CHANNELS, buf.shape[1]))
    if restart.any():
        # no previous correction: start these rigs with a zero slope (exponential Euler)
        batch_correction(buf, cur, supply_Pa, sqrt_nominal, slots[cur], work)
        slots[1 - cur][:, restart] = slots[cur][:, restart]
        restart[:] = False
    for _ in range(n):
        nxt = 1 - cur
        batch_correction(buf, cur, supply_Pa, sqrt_nominal, slots[cur], work)
        if groups is not None:
            for rigs, m0, m1 in groups:
                m = m0 if cur == 0 else m1
                if rigs is None:
                    np.matmul(m, rows[cur], out=zs[nxt])
                else:
                    zs[nxt][:, rigs] = m @ rows[cur][:, rigs]
        else:
            assert stacked is not None
            zs[nxt][...] = np.einsum("ijn,jn->in", stacked[cur], rows[cur])
        cur = nxt
    return cur


class ReferencePlant(Plant):
    """:class:`~plant_emulator.model.Plant` stepped by the numpy loop :func:`plant_substeps`, sampled by the
    numpy :func:`emulator_sample` (an :class:`~plant_emulator.node.EmulatorNode` on it runs the readable
    reference of every compiled part of its tick)."""

    def _advance(self, n: int, restart: bool, c1: float, c2: float, c3: float) -> None:
        b1, b2, b3 = self._null_bias
        currents = (c1 + b1, c2 + b2, c3 + b3)
        for view in self._inputs:
            view[:N_CHANNELS] = currents
        self._cur = plant_substeps(
            self._buf, self._cur, n, self._step_a, self._step_b, self._supply, self._sqrt_nominal, restart
        )

    def _advance_switching(
        self, n: int, restart: bool, currents_A: FloatArray, starts: np.ndarray, n_segments: int
    ) -> bool:
        """Segment by segment: the inputs written, then :func:`plant_substeps` over the segment's substeps
        (False, nothing stepped, for starts out of order or range or a current not finite)."""
        b1, b2, b3 = self._null_bias
        bounds = [int(v) for v in starts[:n_segments]] + [n]
        if (
            bounds[0] != 0
            or bounds[n_segments - 1] >= n
            or any(b < a for a, b in itertools.pairwise(bounds))
            or not np.isfinite(currents_A[:n_segments]).all()
        ):
            return False
        for s in range(n_segments):
            length = bounds[s + 1] - bounds[s]
            if length <= 0:
                continue
            c1, c2, c3 = currents_A[s].tolist()
            currents = (c1 + b1, c2 + b2, c3 + b3)
            for view in self._inputs:
                view[:N_CHANNELS] = currents
            self._cur = plant_substeps(
                self._buf, self._cur, length, self._step_a, self._step_b, self._supply, self._sqrt_nominal, restart
            )
            restart = False
        return True

    def step_bound_and_sample(
        self, n_segments: int, work: FloatArray, sensor: FloatArray, t_s: float, noise_row: int
    ) -> None:
        """The opened step by :meth:`_advance_switching` on the matrices it opened with, then the numpy
        :func:`emulator_sample` on the views of ``work`` (layout ``WORK_*``)."""
        _, step_a, step_b, restart, config = self._opened
        currents_A, starts, n = self._bound
        if not 1 <= n_segments <= len(starts):
            raise ModelError(f"n_segments must be in 1..{len(starts)}, got {n_segments}")
        now = self._step_a, self._step_b
        self._step_a, self._step_b = step_a, step_b
        try:
            stepped = self._advance_switching(n, restart, currents_A, starts, n_segments)
        finally:
            self._step_a, self._step_b = now
        if not stepped:
            self._refuse_segments(n, n_segments)
        self._history_valid = self._config is config
        self._substeps += n
        ctx = work[WORK_CTX : WORK_CTX + CTX_SIZE]
        row = int(ctx[CTX_ROW_STATE])
        out, row_state = work[WORK_OUT : WORK_OUT + OUT_SIZE], work[row : row + N_STATES]
        no_ids, no_values = np.zeros((2, 1), dtype=np.int64), np.zeros(1)
        emulator_sample(
            self._buf, self._cur, self._io, ctx, sensor, no_ids, no_values, 0, t_s, noise_row, out, row_state
        )


class ReferenceBatchPlant(BatchPlant):
    """:class:`~plant_emulator.batch.BatchPlant` stepped by the numpy loop :func:`batch_substeps`."""

    def _advance(self, n: int) -> None:
        assert self._configs is not None
        if self._reference_key != self._configs:
            self._reference_key = list(self._configs)
            self._reference_mats = batch_groups(self.params_list, self._configs, self.substep_s)
        groups, stacked = self._reference_mats
        self._cur = batch_substeps(
            self._buf, self._cur, n, groups, stacked, self._supply, self._sqrt_nominal, self._restart
        )

    _reference_key: list[RigConfig] | None = None
    _reference_mats: tuple[Groups | None, tuple[FloatArray, FloatArray] | None] = (None, None)


def measure(model: SensorModel, state: PlantState, t_s: float) -> Measurement:
    """:meth:`SensorModel.measure <plant_emulator.sensors.SensorModel.measure>` in numpy: the specification
    of :func:`plant_emulator.kernels.sensor_readings` (same draws from ``model``'s generator, same stuck
    bookkeeping in ``model``)."""
    true = np.empty(N_SENSORS)
    true[0:3] = state.force_N
    true[3:6] = state.position_m
    true[6:9] = state.load_pressure_Pa
    true[9:12] = state.spool_m
    true[12] = state.theta_rad
    true[13] = state.theta_dot_rad_s
    noise = model.next_noise()
    offset = model._bias + model._drift * t_s
    variance = model._std**2
    stuck_now: set[int] = set()
    for f in model.faults.sensor_faults(t_s):
        i = _index(f.sensor, f.channel)
        effect = f.effect(t_s, float(true[i]))  # each fault type says what it does to a reading
        if effect is None:
            continue
        what, value = effect
        if what is SensorEffect.OFFSET:
            offset[i] += value
        elif what is SensorEffect.VARIANCE:
            variance[i] += value
        else:
            stuck_now.add(i)
    reading = true + offset + np.sqrt(variance) * noise
    for i in list(model._stuck):
        if i not in stuck_now:
            del model._stuck[i]
    for i in stuck_now:
        if i not in model._stuck:
            model._stuck[i] = float(reading[i])
        reading[i] = model._stuck[i]
    return Measurement(
        float(t_s),
        reading[0:3].copy(),
        reading[3:6].copy(),
        reading[6:9].copy(),
        reading[9:12].copy(),
        float(reading[12]),
        float(reading[13]),
    )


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
    """:func:`plant_emulator.kernels.emulator_sample` in numpy, its specification (same arguments).

    The state of row ``cur``; the forces ``K (x - r theta)`` as :class:`~plant_emulator.model.PlantState`
    computes them; with a ``noise_row`` (>= 0) the readings ``(true + offset) + sqrt(variance) noise`` of
    :func:`measure` (stuck sensors from the ``sensor`` array's rows), then each feedback frame's values
    in ``hil.rig.frames.FEEDBACK_ORDER``, a silent channel's samples NaN.
    """
    z = buf[PP_Z[cur]]
    out[OUT_STATE : OUT_STATE + N_STATES] = z
    row_state[:] = z
    force = ctx[CTX_STIFFNESS : CTX_STIFFNESS + N_CHANNELS] * (z[POSITION] - ctx[CTX_LEVER] * z[THETA])
    out[OUT_FORCE : OUT_FORCE + N_CHANNELS] = force
    if noise_row < 0:
        return
    true = np.concatenate([force, z[POSITION], z[PRESSURE], z[SPOOL], z[[THETA, THETA_DOT]]])
    offset = sensor[SPEC_BIAS] + sensor[SPEC_DRIFT] * t_s
    variance = sensor[SPEC_VARIANCE].copy()
    for f in range(n_faults):
        kind, i = fault_ids[:, f].tolist()
        if kind == FAULT_OFFSET:
            offset[i] += fault_value[f]
        else:
            variance[i] += fault_value[f]
    reading = true + offset + np.sqrt(variance) * sensor[noise_row]
    newly_stuck = sensor[SENSOR_STUCK] == STUCK_NOW
    sensor[SENSOR_STUCK_VALUE, newly_stuck] = reading[newly_stuck]
    sensor[SENSOR_STUCK, newly_stuck] = STUCK_HOLD
    held = sensor[SENSOR_STUCK] == STUCK_HOLD
    reading[held] = sensor[SENSOR_STUCK_VALUE, held]
    out[OUT_READINGS : OUT_READINGS + N_SENSORS] = reading
    silent = ctx[CTX_SILENT : CTX_SILENT + N_CHANNELS] != 0.0
    fail_safe = ctx[CTX_FAIL_SAFE : CTX_FAIL_SAFE + N_CHANNELS]

    def sampled(first: int) -> FloatArray:
        """The three channels' readings from sensor ``first`` on, a silent channel's NaN (SNA)."""
        return np.where(silent, math.nan, reading[first : first + N_CHANNELS])

    supply_low = (io[IO_SUPPLY : IO_SUPPLY + N_CHANNELS] < ctx[CTX_SUPPLY_LOW_PA]).astype(float)
    fb = out[OUT_FEEDBACK:]
    frames = {
        FB_FORCE: [sampled(0), fail_safe],
        FB_POSITION: [sampled(3)],
        FB_RUDDER: [reading[12:14]],
        FB_PRESSURE: [sampled(6)],
        FB_SPOOL_STATUS: [sampled(9), ctx[CTX_MODE : CTX_MODE + N_CHANNELS], fail_safe, supply_low],
        FB_FORCE_POSITION_FD: [sampled(0), fail_safe, sampled(3)],
    }
    for start, parts in frames.items():
        values = np.concatenate(parts)
        fb[start : start + len(values)] = values
