"""Many rigs stepped together: the same integrator as :class:`plant_emulator.model.Plant`, vectorised.

The state of all rigs lives in one ``(42, n_rigs)`` array (rigs along the last,
contiguous axis): the ping-pong buffer of :func:`plant_emulator.model.pingpong_matrices`
for every rig side by side.  A step is one call of the compiled kernel
:func:`plant_emulator.kernels.batch_substeps`: rigs that share parameters and channel
configuration are stepped together, one matrix product per substep for a big group; rigs
that differ (Monte-Carlo spreads) one by one, with the bits of the same rig stepped alone
by :class:`~plant_emulator.model.Plant`.  The numpy loop this replaced is
:class:`plant_emulator.reference.ReferenceBatchPlant`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from hil.arrays import FloatArray, IntArray
from hil.params import DEFAULT_COMMAND_LATENCY_S, N_CHANNELS, RigParameters

from .faults import FaultSet
from .kernels import GEMM_MIN_RIGS, batch_substeps, ensure_compiled
from .model import (
    MAX_SUBSTEP_S,
    N_STATES,
    POSITION,
    PP_INPUT,
    PP_ROWS,
    PP_SIZE,
    PP_Z,
    PRESSURE,
    SPOOL,
    THETA,
    THETA_DOT,
    VELOCITY,
    ChannelMode,
    ModelError,
    PlantState,
    RigConfig,
    channel_config,
    discretise,
    pingpong_matrices,
    rest_state,
)


class BatchPlant:
    """``n_rigs`` independent rigs integrated in lockstep.

    Parameters
    ----------
    params_list : sequence of RigParameters
        One entry per rig.
    substep_s : float
        Internal step [s] (default 100 us), as in :class:`~plant_emulator.model.Plant`.
    faults : FaultSet, sequence of FaultSet or None, or None
        The same set for every rig, or one per rig.  Rigs without faults cost nothing extra.
    command_latency_s : float
        Command latency [s] (default :data:`hil.params.DEFAULT_COMMAND_LATENCY_S`), a whole number
        ``L`` of substeps: in a step of ``S`` substeps (``0 <= L < S``), substeps ``0..L-1`` still
        apply the previous step's currents and substeps ``L..S-1`` the new ones. ``0``: the currents
        apply from the step's first substep. The first step after :meth:`reset` holds zero currents
        for its first ``L`` substeps.
    threads : int
        Threads a step runs on (default 1). With more, a batch of at least :data:`PARALLEL_MIN_RIGS`
        rigs is cut into that many parts, each with a share of every group of rigs, stepped at once;
        the results agree to rounding (BLAS sums a part's product in blocks that depend on how many
        rigs it has). Not the default: on the 2-core development host (load 8-10) two threads stepped
        1000 rigs at 505 rig-s/s against 937 for one (2296 against 4405 per CPU second), each part's
        ``dgemm`` starting BLAS threads of its own on the same two cores.

    Raises
    ------
    ModelError
        No rig, a substep out of range, a fault list of the wrong length, a latency that is negative
        or not a whole number of substeps, or ``threads`` < 1.
    """

    def __init__(
        self,
        params_list: Sequence[RigParameters],
        substep_s: float = 1e-4,
        faults: FaultSet | Sequence[FaultSet | None] | None = None,
        command_latency_s: float = DEFAULT_COMMAND_LATENCY_S,
        threads: int = 1,
    ):
        ensure_compiled()  # now, not in the first step
        if len(params_list) < 1:
            raise ModelError("BatchPlant needs at least one rig")
        if not (isinstance(substep_s, (int, float)) and 0.0 < substep_s <= MAX_SUBSTEP_S):
            raise ModelError(f"substep_s must be in (0, {MAX_SUBSTEP_S:g}] s, got {substep_s!r}")
        self.params_list: tuple[RigParameters, ...] = tuple(params_list)
        self.n_rigs = len(self.params_list)
        self.substep_s = float(substep_s)
        latency = round(command_latency_s / self.substep_s) if math.isfinite(command_latency_s) else -1
        if latency < 0 or abs(latency * self.substep_s - command_latency_s) > 1e-9 * max(1.0, command_latency_s):
            raise ModelError(
                f"command_latency_s = {command_latency_s!r} s is not a whole number (>= 0) of substeps "
                f"of {self.substep_s} s"
            )
        self.command_latency_substeps = int(latency)
        """The command latency in substeps, ``L``."""
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ModelError(f"threads must be a whole number >= 1, got {threads!r}")
        self._workers = threads
        if faults is None or isinstance(faults, FaultSet):
            self._faults: list[FaultSet] = [faults or FaultSet()] * self.n_rigs
        else:
            if len(faults) != self.n_rigs:
                raise ModelError(f"faults must have one entry per rig ({self.n_rigs}), got {len(faults)}")
            self._faults = [f or FaultSet() for f in faults]
        # The rigs that have faults (kept by set_faults): a step looks at these only, not at every rig's set.
        self._faulted = {k for k, fs in enumerate(self._faults) if fs.faults}
        chans = [p.channels for p in self.params_list]
        self._nominal_supply = np.ascontiguousarray(np.array([[c.supply_pressure for c in ch] for ch in chans]).T)
        self._sqrt_nominal = np.ascontiguousarray(np.sqrt(self._nominal_supply))
        self._stiffness = np.array([[c.stiffness for c in ch] for ch in chans]).T
        self._lever = np.array([p.rudder.lever_arm for p in self.params_list])
        self.reset()

    # -- state ---------------------------------------------------------------------------
    def reset(self, theta0_rad: float | FloatArray = 0.0) -> None:
        """All rigs to time 0 at rest (static equilibrium with their load at t = 0), modes ACTIVE."""
        n = self.n_rigs
        theta0 = np.broadcast_to(np.asarray(theta0_rad, dtype=float), (n,))
        self._substeps = 0
        self._modes = [[ChannelMode.ACTIVE] * N_CHANNELS for _ in range(n)]
        self._jammed = [(False,) * N_CHANNELS for _ in range(n)]
        self._buf = np.zeros((PP_SIZE, n))
        self._supply = self._nominal_supply.copy()
        self._null_bias = np.zeros((N_CHANNELS, n))
        self._torque = np.zeros(n)
        self._held_A = np.zeros((N_CHANNELS, n))  # the currents of the last step, applied during the latency
        for k in range(n):
            torque = 0.0
            if self._faults[k].faults:
                inputs = self._faults[k].plant_inputs(0.0, self._nominal_supply[:, k])
                torque = inputs.load_torque_Nm
                self._supply[:, k] = inputs.supply_pressure_Pa
                self._jammed[k] = inputs.jammed
            z0 = rest_state(self.params_list[k], float(theta0[k]), torque)
            for zs in PP_Z:
                self._buf[zs, k] = z0
            self._torque[k] = torque
        self._cur = 0
        self._restart = np.ones(n, dtype=bool)
        self._affected: set[int] = set()
        self._configs: list[RigConfig] | None = None
        self._rebuild_matrices()

    @property
    def time_s(self) -> float:
        """Simulation time [s] (common to all rigs)."""
        return self._substeps * self.substep_s

    def _z(self) -> FloatArray:
        z: FloatArray = self._buf[PP_Z[self._cur]]
        return z

    def state_vectors(self) -> FloatArray:
        """States of all rigs, shape (n_rigs, 14), order :data:`plant_emulator.model.STATE_NAMES`."""
        return self._z().T.copy()

    @property
    def theta_rad(self) -> FloatArray:
        """Rudder angles [rad], shape (n_rigs,)."""
        out: FloatArray = self._z()[THETA].copy()
        return out

    @property
    def theta_dot_rad_s(self) -> FloatArray:
        """Rudder rates [rad/s], shape (n_rigs,)."""
        out: FloatArray = self._z()[THETA_DOT].copy()
        return out

    @property
    def position_m(self) -> FloatArray:
        """Piston positions [m], shape (n_rigs, 3)."""
        return self._z()[POSITION].T.copy()

    @property
    def velocity_m_s(self) -> FloatArray:
        """Piston velocities [m/s], shape (n_rigs, 3)."""
        return self._z()[VELOCITY].T.copy()

    @property
    def load_pressure_Pa(self) -> FloatArray:
        """Load pressures [Pa], shape (n_rigs, 3)."""
        return self._z()[PRESSURE].T.copy()

    @property
    def spool_m(self) -> FloatArray:
        """Spool displacements [m], shape (n_rigs, 3)."""
        return self._z()[SPOOL].T.copy()

    @property
    def force_N(self) -> FloatArray:
        """Attachment forces ``K (x - r theta)`` [N], shape (n_rigs, 3)."""
        z = self._z()
        force: FloatArray = (self._stiffness * (z[POSITION] - self._lever * z[THETA])).T
        return force

    @property
    def external_torque_Nm(self) -> FloatArray:
        """Load torques held over the last step [N m], shape (n_rigs,)."""
        return self._torque.copy()

    @property
    def modes(self) -> list[tuple[ChannelMode, ...]]:
        """Channel modes of every rig."""
        return [tuple(m) for m in self._modes]

    def state(self, rig: int) -> PlantState:
        """Snapshot of one rig, as :attr:`plant_emulator.model.Plant.state`."""
        return PlantState.from_vector(
            self._z()[:, rig].copy(),
            time_s=self.time_s,
            stiffness_N_m=self._stiffness[:, rig],
            lever_m=float(self._lever[rig]),
            mode=tuple(self._modes[rig]),
            external_torque_Nm=float(self._torque[rig]),
            supply_pressure_Pa=self._supply[:, rig].copy(),
            jammed=self._jammed[rig],
        )

    def set_mode(self, rig: int, channel: int, mode: ChannelMode) -> None:
        """Set the mode of ``channel`` (0-based) of ``rig``."""
        if not 0 <= rig < self.n_rigs:
            raise ModelError(f"rig must be 0..{self.n_rigs - 1}, got {rig!r}")
        if isinstance(channel, bool) or not isinstance(channel, int) or not 0 <= channel < N_CHANNELS:
            raise ModelError(f"channel must be 0..{N_CHANNELS - 1}, got {channel!r}")
        if not isinstance(mode, ChannelMode):
            raise ModelError(f"mode must be a ChannelMode, got {mode!r}")
        self._modes[rig][channel] = mode
        self._rebuild_matrices()

    @property
    def faults(self) -> tuple[FaultSet, ...]:
        """The fault set of every rig (read-only: replace one with :meth:`set_faults`)."""
        return tuple(self._faults)

    def set_faults(self, rig: int, faults: FaultSet) -> None:
        """Replace the fault set of ``rig`` (takes effect at the next step)."""
        self._faults[rig] = faults
        if faults.faults:
            self._faulted.add(rig)
        else:
            self._faulted.discard(rig)

    # -- matrices ------------------------------------------------------------------------
    def _rebuild_matrices(self) -> None:
        configs: list[RigConfig] = [channel_config(m, j) for m, j in zip(self._modes, self._jammed, strict=True)]
        old = self._configs
        if old == configs:
            return
        # a rig whose configuration changed restarts its correction history (the
        # correction jumps when a valve connects); the others keep theirs
        if old is None:
            self._restart[:] = True
        else:
            self._restart |= np.array([a != b for a, b in zip(old, configs, strict=True)])
        self._configs = configs
        self._build_groups(configs)

    def _build_groups(self, configs: list[RigConfig]) -> None:
        """Group the rigs that share (parameters, configuration): one pair of substep matrices per group."""
        keys: dict[tuple[RigParameters, RigConfig], list[int]] = {}
        for k, (p, c) in enumerate(zip(self.params_list, configs, strict=True)):
            keys.setdefault((p, c), []).append(k)
        n_groups = len(keys)
        shape = (n_groups, N_STATES, PP_ROWS[0].stop - PP_ROWS[0].start)
        m_a, m_b = np.empty(shape), np.empty(shape)
        order: list[int] = []
        start = [0]
        for g, (key, idx) in enumerate(keys.items()):
            m_a[g], m_b[g] = pingpong_matrices(discretise(key[0], key[1], self.substep_s))
            order.extend(idx)
            start.append(len(order))
        transposed = (np.ascontiguousarray(m.transpose(0, 2, 1)) for m in (m_a, m_b))
        self._mats = (m_a, m_b, *transposed)
        self._order = np.array(order, dtype=np.int64)
        self._group_start = np.array(start, dtype=np.int64)
        self._parts = _split_groups(order, start, self._workers)

    def _apply_faults(self) -> None:
        t = self.time_s
        changed = False
        # only rigs that have faults, or had fault effects to clear, cost anything
        todo = sorted(self._faulted | self._affected)
        self._affected = set(self._faulted)
        for k in todo:
            fs = self._faults[k]
            if not fs.faults:
                if any(self._jammed[k]) or self._torque[k] != 0.0 or self._null_bias[:, k].any():
                    self._jammed[k] = (False,) * N_CHANNELS
                    self._torque[k] = 0.0
                    self._null_bias[:, k] = 0.0
                    self._supply[:, k] = self._nominal_supply[:, k]
                    changed = True
                continue
            inputs = fs.plant_inputs(t, self._nominal_supply[:, k])
            if any(inputs.damped):  # modes are the caller's here: a fault holding one is the single-rig Plant's
                raise ModelError(f"rig {k}: SpuriousDamping is modelled by Plant only, not BatchPlant")
            self._null_bias[:, k] = inputs.null_bias_A
            self._supply[:, k] = inputs.supply_pressure_Pa
            self._torque[k] = inputs.load_torque_Nm
            if inputs.jammed != self._jammed[k]:
                self._jammed[k] = inputs.jammed
                changed = True
        if changed:
            self._rebuild_matrices()

    # -- stepping ------------------------------------------------------------------------
    def step(self, current_A: FloatArray, duration_s: float) -> None:
        """Advance every rig ``duration_s`` with its currents held.

        Parameters
        ----------
        current_A : ndarray, shape (n_rigs, 3)
            Servo-valve currents [A].
        duration_s : float
            Whole multiple of ``substep_s`` [s].
        """
        cur_A = np.asarray(current_A, dtype=float)
        if cur_A.shape != (self.n_rigs, N_CHANNELS):
            raise ModelError(f"current_A must have shape ({self.n_rigs}, {N_CHANNELS}), got {cur_A.shape}")
        if not np.all(np.isfinite(cur_A)):
            raise ModelError("current_A must be finite")
        n = round(duration_s / self.substep_s)
        if n < 1 or abs(n * self.substep_s - duration_s) > 1e-9 * max(1.0, abs(duration_s)):
            raise ModelError(
                f"duration_s = {duration_s!r} s is not a positive whole multiple of substep_s = {self.substep_s} s"
            )
        latency = self.command_latency_substeps
        if latency >= n:
            raise ModelError(
                f"a step of {n} substeps cannot hold a command latency of {latency} substeps "
                f"({latency * self.substep_s:g} s): steps must be longer than the latency"
            )
        self._apply_faults()
        if latency:
            self._write_inputs(self._held_A)
            self._advance(latency)
        self._write_inputs(cur_A.T)
        self._advance(int(n) - latency)
        self._held_A[:] = cur_A.T
        self._substeps += int(n)

    def _write_inputs(self, current_A: FloatArray) -> None:
        """Currents (shape (3, n_rigs)) plus null bias, and the load torque, into both input rows."""
        buf = self._buf
        for inp in PP_INPUT:
            buf[inp.start : inp.start + N_CHANNELS] = current_A + self._null_bias
            buf[inp.start + N_CHANNELS] = self._torque

    def _advance(self, n: int) -> None:
        """``n`` substeps of every rig (compiled; :mod:`plant_emulator.reference` is the spec).

        With more than one part, the parts (each a share of every group's rigs) are stepped at once, one
        per thread: the kernel releases the GIL, and each part writes only its own rigs' columns.
        """
        m_a, m_b, mt_a, mt_b = self._mats
        shared = (m_a, m_b, mt_a, mt_b)
        tail = (self._supply, self._sqrt_nominal, self._restart)
        if len(self._parts) == 1:
            self._cur = batch_substeps(self._buf, self._cur, n, *shared, self._order, self._group_start, *tail)
        else:
            pool = _pool(len(self._parts) - 1)
            others = [
                pool.submit(batch_substeps, self._buf, self._cur, n, *shared, order, start, *tail)
                for order, start in self._parts[1:]
            ]
            order, start = self._parts[0]
            cur = batch_substeps(self._buf, self._cur, n, *shared, order, start, *tail)
            for part in others:
                part.result()  # the same row as this thread's: every part steps n substeps
            self._cur = cur
        self._restart[:] = False


PARALLEL_MIN_RIGS = 256
"""Fewest rigs a batch steps on more than one thread: a step of fewer costs less than handing work over."""


def _split_groups(order: list[int], group_start: list[int], workers: int) -> list[tuple[IntArray, IntArray]]:
    """``order`` (rigs sorted by group) cut into ``workers`` parts, each with a contiguous share of every group.

    Returns one ``(order, group_start)`` pair per part, in :func:`~plant_emulator.kernels.batch_substeps`'s
    form. A share keeps at least :data:`~plant_emulator.kernels.GEMM_MIN_RIGS` rigs of a group that has that
    many (its product stays one ``dgemm``); a part left with no rig is dropped.
    """
    if workers <= 1 or len(order) < PARALLEL_MIN_RIGS:
        return [(np.array(order, dtype=np.int64), np.array(group_start, dtype=np.int64))]
    parts: list[tuple[list[int], list[int]]] = [([], [0]) for _ in range(workers)]
    for g in range(len(group_start) - 1):
        rigs = order[group_start[g] : group_start[g + 1]]
        shares = max(1, min(workers, len(rigs) // GEMM_MIN_RIGS))
        bounds = [round(i * len(rigs) / shares) for i in range(shares + 1)]
        for w, (part_order, part_start) in enumerate(parts):  # every part lists every group (the kernel
            if w < shares:  # takes group g's matrices at index g), most parts' shares of small groups empty
                part_order.extend(rigs[bounds[w] : bounds[w + 1]])
            part_start.append(len(part_order))
    return [(np.array(o, dtype=np.int64), np.array(s, dtype=np.int64)) for o, s in parts if o]


_POOL: ThreadPoolExecutor | None = None


def _pool(threads: int) -> ThreadPoolExecutor:
    """The process's one pool of batch threads (at least ``threads``), made on first use."""
    global _POOL
    if _POOL is None or _POOL._max_workers < threads:
        _POOL = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="batch-plant")
    return _POOL
