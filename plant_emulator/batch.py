"""Many rigs stepped together: the same integrator as :class:`plant_emulator.model.Plant`, vectorised.

The state of all rigs lives in one ``(42, n_rigs)`` array (rigs along the last,
contiguous axis): the ping-pong buffer of :func:`plant_emulator.model.pingpong_matrices`
for every rig side by side.  One substep is one matrix product per group of
rigs that share parameters and channel configuration (a single BLAS call when
all rigs are alike) plus eight element-wise operations for the orifice
correction, whatever the number of rigs.  Rigs that differ in parameters
(Monte-Carlo spreads) fall back to a stacked ``einsum`` (slower per rig).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hil.params import N_CHANNELS, RigParameters

from .faults import FaultSet
from .model import (
    MAX_SUBSTEP_S,
    N_STATES,
    POSITION,
    PP_INPUT,
    PP_READ,
    PP_ROWS,
    PP_SIZE,
    PP_SLOT_A,
    PP_SLOT_B,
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

#: Above this many distinct (parameters, configuration) groups, use one stacked product.
MAX_GROUPS = 4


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
        self._nominal_supply = np.array([[c.supply_pressure for c in ch] for ch in chans]).T
        self._sqrt_nominal = np.sqrt(self._nominal_supply)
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
        keys: dict[tuple[RigParameters, RigConfig], list[int]] = {}
        for k, (p, c) in enumerate(zip(self.params_list, configs, strict=True)):
            keys.setdefault((p, c), []).append(k)
        mats = {key: pingpong_matrices(discretise(key[0], key[1], self.substep_s)) for key in keys}
        if len(keys) <= MAX_GROUPS:
            groups = []
            for key, idx in keys.items():
                rigs = None if len(idx) == self.n_rigs else np.array(idx)
                groups.append((rigs, mats[key][0], mats[key][1]))
            self._groups: list[tuple[np.ndarray | None, FloatArray, FloatArray]] | None = groups
            self._stacked: tuple[FloatArray, FloatArray] | None = None
        else:
            self._groups = None
            m0 = np.empty((N_STATES, PP_ROWS[0].stop - PP_ROWS[0].start, self.n_rigs))
            m1 = np.empty_like(m0)
            for key, idx in keys.items():
                m0[:, :, idx] = mats[key][0][:, :, None]
                m1[:, :, idx] = mats[key][1][:, :, None]
            self._stacked = (m0, m1)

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
            self._null_bias[:, k] = inputs.null_bias_A
            self._supply[:, k] = inputs.supply_pressure_Pa
            self._torque[k] = inputs.load_torque_Nm
            if inputs.jammed != self._jammed[k]:
                self._jammed[k] = inputs.jammed
                changed = True
        if changed:
            self._rebuild_matrices()

    # -- stepping ------------------------------------------------------------------------
    def _correction(self, row: int, out: FloatArray, work: FloatArray) -> None:
        """Orifice correction ``g = xv (sqrt(max(0, Ps - sgn(xv) P)) - sqrt(Ps_nom))`` from row ``row``.

        ``Q - KQx xv = K_v g``; ``K_v`` (0 for an isolated valve) is in the matrices.
        """
        read = self._buf[PP_READ[row]]
        P, xv = read[:N_CHANNELS], read[N_CHANNELS:]
        np.sign(xv, out=work)
        work *= P
        np.subtract(self._supply, work, out=work)
        np.maximum(work, 0.0, out=work)
        np.sqrt(work, out=work)
        work -= self._sqrt_nominal
        np.multiply(work, xv, out=out)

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
        slots = (buf[PP_SLOT_A], buf[PP_SLOT_B])
        rows = (buf[PP_ROWS[0]], buf[PP_ROWS[1]])
        zs = (buf[PP_Z[0]], buf[PP_Z[1]])
        work = np.empty((N_CHANNELS, self.n_rigs))
        cur = self._cur
        if self._restart.any():
            # no previous correction: start these rigs with a zero slope (exponential Euler)
            self._correction(cur, slots[cur], work)
            slots[1 - cur][:, self._restart] = slots[cur][:, self._restart]
            self._restart[:] = False
        groups, stacked = self._groups, self._stacked
        for _ in range(n):
            nxt = 1 - cur
            self._correction(cur, slots[cur], work)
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
        self._cur = cur
        self._substeps += int(n)
