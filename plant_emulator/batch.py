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

from collections.abc import Sequence

import numpy as np

from hil.params import N_CHANNELS, RigParameters

from .faults import FaultSet
from .kernels import batch_substeps, ensure_compiled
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
    FloatArray,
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
    """

    def __init__(
        self,
        params_list: Sequence[RigParameters],
        substep_s: float = 1e-4,
        faults: FaultSet | Sequence[FaultSet | None] | None = None,
    ):
        ensure_compiled()  # now, not in the first step
        if len(params_list) < 1:
            raise ModelError("BatchPlant needs at least one rig")
        if not (isinstance(substep_s, (int, float)) and 0.0 < substep_s <= MAX_SUBSTEP_S):
            raise ModelError(f"substep_s must be in (0, {MAX_SUBSTEP_S:g}] s, got {substep_s!r}")
        self.params_list: tuple[RigParameters, ...] = tuple(params_list)
        self.n_rigs = len(self.params_list)
        self.substep_s = float(substep_s)
        if faults is None or isinstance(faults, FaultSet):
            self.faults: list[FaultSet] = [faults or FaultSet()] * self.n_rigs
        else:
            if len(faults) != self.n_rigs:
                raise ModelError(f"faults must have one entry per rig ({self.n_rigs}), got {len(faults)}")
            self.faults = [f or FaultSet() for f in faults]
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
        for k in range(n):
            torque = 0.0
            if self.faults[k].faults:
                inputs = self.faults[k].plant_inputs(0.0, self._nominal_supply[:, k])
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

    def set_faults(self, rig: int, faults: FaultSet) -> None:
        """Replace the fault set of ``rig`` (takes effect at the next step)."""
        self.faults[rig] = faults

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

    def _apply_faults(self) -> None:
        t = self.time_s
        changed = False
        # only rigs that have faults, or had fault effects to clear, cost anything
        todo = sorted({k for k, fs in enumerate(self.faults) if fs.faults} | self._affected)
        self._affected = {k for k in todo if self.faults[k].faults}
        for k in todo:
            fs = self.faults[k]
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
        self._apply_faults()
        buf = self._buf
        for inp in PP_INPUT:
            buf[inp.start : inp.start + N_CHANNELS] = cur_A.T + self._null_bias
            buf[inp.start + N_CHANNELS] = self._torque
        self._advance(int(n))
        self._substeps += int(n)

    def _advance(self, n: int) -> None:
        """``n`` substeps of every rig (compiled; :mod:`plant_emulator.reference` is the spec)."""
        m_a, m_b, mt_a, mt_b = self._mats
        self._cur = batch_substeps(
            self._buf,
            self._cur,
            n,
            m_a,
            m_b,
            mt_a,
            mt_b,
            self._order,
            self._group_start,
            self._supply,
            self._sqrt_nominal,
            self._restart,
        )
        self._restart[:] = False
