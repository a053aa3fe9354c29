"""Nonlinear model of three electro-hydraulic actuators (EHAs) on one rudder.

Seed equations (1)-(6), the rudder shared by the three channels (``n = 1..3``)::

    tau  dxv_n/dt   = -xv_n + k (i_n + i_null_n)                        spool
    Q_n             = K_v xv_n sqrt(max(0, P_s,n - sgn(xv_n) P_n))      orifice, K_v = KQx / sqrt(P_s,nom)
    Q_n             = A dx_n/dt + V/(2E) dP_n/dt + C P_n                 continuity
    m d2x_n/dt2     = A P_n - B dx_n/dt - F_n,   F_n = K (x_n - r theta) piston, attachment
    J d2theta/dt2   = r sum_n F_n - b_r dtheta/dt - M_L(t)               rudder

State vector (14, SI), grouped by quantity so each group is a contiguous slice::

    [theta, theta_dot, x_1, x_2, x_3, xdot_1, xdot_2, xdot_3, P_1, P_2, P_3, xv_1, xv_2, xv_3]

Integrator (see ``docs/model.md``): the model is written as a linear part plus
the orifice correction ``Q_n - KQx_n xv_n = K_v g_n`` with
``g_n = xv_n (sqrt(max(0, P_s,n - sgn(xv_n) P_n)) - sqrt(P_s,nom))`` (zero at
``P_n = 0`` and nominal supply).  The linear part -- including the linear flow ``KQx xv`` and the stiff
structural / hydraulic modes -- is discretised exactly (matrix exponential,
inputs held over a substep); the correction enters as an input extrapolated
linearly from the last two substeps (exponential Adams-Bashforth 2).  One
substep is a single matrix-vector product plus three square roots.  Matrices
depend on the channel configuration (mode, jam) and are computed once per
configuration and cached.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.linalg import expm

from hil.arrays import FloatArray, IntArray

# The state layout lives in hil.params (telemetry derives series from it too); re-exported here.
from hil.params import N_CHANNELS, RigParameters
from hil.params import N_STATES as N_STATES
from hil.params import POSITION as POSITION
from hil.params import PRESSURE as PRESSURE
from hil.params import SPOOL as SPOOL
from hil.params import STATE_NAMES as STATE_NAMES
from hil.params import THETA as THETA
from hil.params import THETA_DOT as THETA_DOT
from hil.params import VELOCITY as VELOCITY

from .faults import FaultSet
from .kernels import (
    IO_NULL_BIAS,
    IO_SQRT_NOMINAL,
    IO_SUPPLY,
    IO_TORQUE,
    MEM_BUF,
    MEM_IO,
    MEM_SIZE,
    emulator_sample,
    emulator_tick,
    ensure_compiled,
    plant_step,
    plant_step_switching,
)

#: Coarsest substep accepted [s]: small-signal errors stay near 1e-3 there (docs/model.md); a saturated
#: orifice is wrong long before (use 100 us for that).
MAX_SUBSTEP_S = 5e-3

#: Typical magnitude of each state, used to scale the matrices before ``expm``.
STATE_SCALES = np.array([0.1, 1.0] + [0.05] * 3 + [0.5] * 3 + [1e7] * 3 + [1e-3] * 3)


class ChannelMode(enum.Enum):
    """Operating mode of one channel.

    ACTIVE
        Servo valve drives the piston (full model).
    DAMPING
        Mode valve isolates the servo valve from the cylinder (orifice flow 0),
        the spool is de-energised (relaxes to centre with ``tau``) and the bypass
        valve joins the two chambers through ``ChannelParameters.bypass_leakage``:
        the piston is a damper with coefficient about ``A^2 / C_bypass``.
    OFF
        Channel unpowered.  Same hydraulics as DAMPING (a de-energised mode valve
        fails to bypass); the distinction is for the controller and the node.
    """

    ACTIVE = "active"
    DAMPING = "damping"
    OFF = "off"


class ModelError(ValueError):
    """Invalid argument to the plant model (bad shape, duration, channel, ...)."""


@dataclass(frozen=True)
class PlantState:
    """A snapshot of the plant (SI).

    Attributes
    ----------
    time_s : float
        Simulation time [s].
    theta_rad, theta_dot_rad_s : float
        Rudder angle [rad] and rate [rad/s].
    position_m, velocity_m_s : ndarray, shape (3,)
        Piston positions [m] and velocities [m/s].
    load_pressure_Pa : ndarray, shape (3,)
        Load pressures ``P_n`` [Pa].
    spool_m : ndarray, shape (3,)
        Spool displacements ``xv_n`` [m].
    force_N : ndarray, shape (3,)
        Attachment forces ``F_n = K (x_n - r theta)`` [N].
    mode : tuple of ChannelMode
        Channel modes.
    external_torque_Nm : float
        Load torque ``M_L`` held over the last step [N m].
    supply_pressure_Pa : ndarray, shape (3,)
        Supply pressure per channel over the last step [Pa].
    jammed : tuple of bool
        Spool jammed, per channel.
    """

    time_s: float
    theta_rad: float
    theta_dot_rad_s: float
    position_m: FloatArray
    velocity_m_s: FloatArray
    load_pressure_Pa: FloatArray
    spool_m: FloatArray
    force_N: FloatArray
    mode: tuple[ChannelMode, ...]
    external_torque_Nm: float
    supply_pressure_Pa: FloatArray
    jammed: tuple[bool, ...]

    @classmethod
    def from_vector(
        cls,
        z: FloatArray,
        *,
        time_s: float,
        stiffness_N_m: FloatArray,
        lever_m: float,
        mode: tuple[ChannelMode, ...],
        external_torque_Nm: float,
        supply_pressure_Pa: FloatArray,
        jammed: tuple[bool, ...],
    ) -> PlantState:
        """The snapshot of state vector ``z`` (order :data:`STATE_NAMES`; the snapshot's arrays are views
        of ``z``, so pass a copy the snapshot may own), forces ``K (x - r theta)`` computed from it."""
        theta, theta_dot = z[: THETA_DOT + 1].tolist()
        position = z[POSITION]
        return cls(
            time_s=time_s,
            theta_rad=theta,
            theta_dot_rad_s=theta_dot,
            position_m=position,
            velocity_m_s=z[VELOCITY],
            load_pressure_Pa=z[PRESSURE],
            spool_m=z[SPOOL],
            force_N=stiffness_N_m * (position - lever_m * theta),
            mode=mode,
            external_torque_Nm=external_torque_Nm,
            supply_pressure_Pa=supply_pressure_Pa,
            jammed=jammed,
        )


# Continuous-time model ---------------------------------------------------------------------

#: Per-channel configuration: (valve connected to the cylinder, spool jammed).
ChannelConfig = tuple[bool, bool]
RigConfig = tuple[ChannelConfig, ...]


def channel_config(modes: Sequence[ChannelMode], jammed: Sequence[bool]) -> RigConfig:
    """The per-channel configuration key of the linear part."""
    return tuple((m is ChannelMode.ACTIVE, bool(j)) for m, j in zip(modes, jammed, strict=True))


def linear_part(params: RigParameters, config: RigConfig) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Continuous-time linear part ``dz/dt = A z + B_f f + B_u u``.

    Parameters
    ----------
    params : RigParameters
        The rig.
    config : tuple of (bool, bool)
        Per channel: (valve connected / ACTIVE, spool jammed).

    Returns
    -------
    A : ndarray, shape (14, 14)
    B_f : ndarray, shape (14, 3)
        Input matrix of the orifice correction
        ``g_n = xv_n (sqrt(max(0, P_s,n - sgn(xv_n) P_n)) - sqrt(P_s,nom))`` [m Pa^0.5];
        ``Q_n - KQx_n xv_n = K_v,n g_n`` with ``K_v = KQx / sqrt(P_s,nom)``, which is
        folded into ``B_f`` (zero for an isolated valve).
    B_u : ndarray, shape (14, 4)
        Input matrix of ``u = [i_1, i_2, i_3 (incl. null bias) [A], M_L [N m]]``.
    """
    rud = params.rudder
    r = rud.lever_arm
    A = np.zeros((N_STATES, N_STATES))
    B_f = np.zeros((N_STATES, N_CHANNELS))
    B_u = np.zeros((N_STATES, N_CHANNELS + 1))
    A[THETA, THETA_DOT] = 1.0
    A[THETA_DOT, THETA_DOT] = -rud.damping / rud.inertia
    B_u[THETA_DOT, N_CHANNELS] = -1.0 / rud.inertia
    for n, (ch, (connected, jammed)) in enumerate(zip(params.channels, config, strict=True)):
        ix, iv, ip, ixv = 2 + n, 5 + n, 8 + n, 11 + n
        # rudder: + r K (x_n - r theta) / J
        A[THETA_DOT, THETA] -= r * r * ch.stiffness / rud.inertia
        A[THETA_DOT, ix] += r * ch.stiffness / rud.inertia
        # piston
        A[ix, iv] = 1.0
        A[iv, ix] = -ch.stiffness / ch.mass
        A[iv, THETA] = ch.stiffness * r / ch.mass
        A[iv, iv] = -ch.damping / ch.mass
        A[iv, ip] = ch.area / ch.mass
        # continuity: dP/dt = 2E/V (Q - A xdot - C P)
        c_p = 2.0 * ch.bulk_modulus / ch.volume
        leak = ch.leakage + (0.0 if connected else ch.bypass_leakage)
        A[ip, iv] = -c_p * ch.area
        A[ip, ip] = -c_p * leak
        if connected:
            A[ip, ixv] = c_p * ch.kqx
            B_f[ip, n] = c_p * ch.kqx / math.sqrt(ch.supply_pressure)
        # spool (jammed: frozen; not connected: current ignored, relaxes to centre)
        if not jammed:
            A[ixv, ixv] = -1.0 / ch.tau_valve
            if connected:
                B_u[ixv, n] = ch.k_valve / ch.tau_valve
    return A, B_f, B_u


@dataclass(frozen=True)
class Discretisation:
    """Exact discretisation of the linear part over one substep ``h``.

    ``z+ = Phi z + G0 g_k + G1 (g_k - g_{k-1}) + G_u u``, which is the exact
    solution when the orifice correction ``g`` varies linearly in time through
    ``g_{k-1}, g_k`` and ``u`` is held.

    Attributes
    ----------
    phi : ndarray, shape (14, 14)
    g0, g1 : ndarray, shape (14, 3)
    g_u : ndarray, shape (14, 4)
        ``u = [i_1, i_2, i_3 (with null bias) [A], M_L [N m]]``.
    """

    phi: FloatArray
    g0: FloatArray
    g1: FloatArray
    g_u: FloatArray


def discretise(params: RigParameters, config: RigConfig, substep_s: float) -> Discretisation:
    """Discretise the linear part over ``substep_s`` (cached per arguments)."""
    return _discretise_cached(params, config, float(substep_s))


@lru_cache(maxsize=512)
def _discretise_cached(params: RigParameters, config: RigConfig, h: float) -> Discretisation:
    A, B_f, B_u = linear_part(params, config)
    nc = N_CHANNELS
    size = N_STATES + 2 * nc + nc + 1
    # augmented: [z; g(t); slope; u], g(t) = g_k + (t/h) (g_k - g_{k-1})
    M = np.zeros((size, size))
    M[:N_STATES, :N_STATES] = A
    M[:N_STATES, N_STATES : N_STATES + nc] = B_f
    M[N_STATES : N_STATES + nc, N_STATES + nc : N_STATES + 2 * nc] = np.eye(nc) / h
    M[:N_STATES, N_STATES + 2 * nc :] = B_u
    # scale so expm sees O(1) entries (positions ~1e-2 m, pressures ~1e7 Pa)
    scales = np.concatenate([STATE_SCALES, np.full(2 * nc, 1.0), np.full(nc, 0.1), [1e4]])
    M_scaled = M * scales[None, :] / scales[:, None]
    E_scaled = expm(M_scaled * h)
    E = E_scaled * scales[:, None] / scales[None, :]
    phi = E[:N_STATES, :N_STATES]
    g0 = E[:N_STATES, N_STATES : N_STATES + nc]
    g1 = E[:N_STATES, N_STATES + nc : N_STATES + 2 * nc]
    g_u = E[:N_STATES, N_STATES + 2 * nc :]
    for a in (phi, g0, g1, g_u):
        a.setflags(write=False)
    return Discretisation(phi, g0, g1, g_u)


def pingpong_matrices(disc: Discretisation) -> tuple[FloatArray, FloatArray]:
    """The substep matrices for the two overlapping rows of the ping-pong buffer.

    Row 0 is ``[z (14), u (4), g_a (3), g_b (3)]`` with the newest correction in
    ``g_a``; row 1 is ``[g_a, g_b, u, z]`` with the newest in ``g_b``.  Both rows
    live in one 42-element buffer (row 1 starts at offset 18), so they share the
    correction slots.
    """
    g_new = disc.g0 + disc.g1
    m0 = np.ascontiguousarray(np.hstack([disc.phi, disc.g_u, g_new, -disc.g1]))
    m1 = np.ascontiguousarray(np.hstack([-disc.g1, g_new, disc.g_u, disc.phi]))
    return m0, m1


#: Offsets in the 42-element ping-pong buffer (see :func:`pingpong_matrices`).
PP_SIZE = 42
PP_ROWS = (slice(0, 24), slice(18, 42))
PP_Z = (slice(0, 14), slice(28, 42))
PP_READ = (slice(8, 14), slice(36, 42))
PP_SLOT_A = slice(18, 21)
PP_SLOT_B = slice(21, 24)
PP_INPUT = (slice(14, 18), slice(24, 28))


def orifice_flow(
    spool_m: FloatArray,
    load_pressure_Pa: FloatArray,
    kqx: FloatArray,
    supply_Pa: FloatArray,
    nominal_supply_Pa: FloatArray,
) -> FloatArray:
    """Orifice flow of eq. (2), ``Q = KQx xv sqrt(max(0, Ps - sgn(xv) P) / Ps_nom)`` [m^3/s].

    ``mu b sqrt(1/rho) = KQx / sqrt(Ps_nom)`` is a property of the orifice, so a
    supply pressure below nominal reduces the flow.  Broadcasts over leading axes.
    """
    head = np.maximum(0.0, supply_Pa - np.sign(spool_m) * load_pressure_Pa)
    result: FloatArray = kqx * spool_m * np.sqrt(head / nominal_supply_Pa)
    return result


def derivatives(
    state: FloatArray,
    current_A: FloatArray,
    load_torque_Nm: float,
    params: RigParameters,
    modes: Sequence[ChannelMode] = (ChannelMode.ACTIVE,) * N_CHANNELS,
    supply_Pa: FloatArray | None = None,
    jammed: Sequence[bool] = (False,) * N_CHANNELS,
) -> FloatArray:
    """Right-hand side ``dz/dt`` of the nonlinear model, written from the equations.

    This is the reference for tests and the benchmark (``scipy.integrate.solve_ivp``);
    the stepping code uses :func:`discretise` instead.  ``current_A`` includes any
    null bias.
    """
    rud = params.rudder
    r = rud.lever_arm
    theta, theta_dot = state[THETA], state[THETA_DOT]
    x, xdot, P, xv = state[POSITION], state[VELOCITY], state[PRESSURE], state[SPOOL]
    chans = params.channels
    K = np.array([c.stiffness for c in chans])
    area = np.array([c.area for c in chans])
    mass = np.array([c.mass for c in chans])
    B = np.array([c.damping for c in chans])
    kqx = np.array([c.kqx for c in chans])
    ps_nom = np.array([c.supply_pressure for c in chans])
    ps = ps_nom if supply_Pa is None else np.asarray(supply_Pa, dtype=float)
    connected = np.array([m is ChannelMode.ACTIVE for m in modes])
    leak = np.array([c.leakage + (0.0 if on else c.bypass_leakage) for c, on in zip(chans, connected, strict=True)])
    c_p = np.array([2.0 * c.bulk_modulus / c.volume for c in chans])
    k_valve = np.array([c.k_valve for c in chans])
    tau = np.array([c.tau_valve for c in chans])

    force = K * (x - r * theta)
    Q = np.where(connected, orifice_flow(xv, P, kqx, ps, ps_nom), 0.0)
    i_eff = np.where(connected, current_A, 0.0)
    dxv = np.where(np.asarray(jammed), 0.0, (-xv + k_valve * i_eff) / tau)
    d = np.empty(N_STATES)
    d[THETA] = theta_dot
    d[THETA_DOT] = (r * force.sum() - rud.damping * theta_dot - load_torque_Nm) / rud.inertia
    d[POSITION] = xdot
    d[VELOCITY] = (area * P - B * xdot - force) / mass
    d[PRESSURE] = c_p * (Q - area * xdot - leak * P)
    d[SPOOL] = dxv
    return d


def rest_state(params: RigParameters, theta0_rad: float = 0.0, load_torque_Nm: float = 0.0) -> FloatArray:
    """Static equilibrium at rest: rudder at ``theta0``, load shared equally.

    With a load torque ``M_L`` each channel carries ``F = M_L / (3 r)`` (its piston
    offset by ``F / K`` and its load pressure ``F / A``), so forces balance and
    nothing accelerates.  The spools are centred: with zero current the leakage
    ``C P`` then lets the loaded pistons creep at ``C P / A`` (about 3.5 mm/s at
    3 kN m) until the controller opens the valves to make up the flow.
    """
    r = params.rudder.lever_arm
    z = np.zeros(N_STATES)
    z[THETA] = theta0_rad
    share = load_torque_Nm / (N_CHANNELS * r)
    for n, ch in enumerate(params.channels):
        z[2 + n] = r * theta0_rad + share / ch.stiffness
        z[8 + n] = share / ch.area
    return z


# The plant -------------------------------------------------------------------------------


def _segment_arrays(currents_A: object, switch_substeps: object) -> bool:
    """Whether the segments of :meth:`Plant.step_switching` are the arrays its kernel takes: currents
    float64 (m, 3), switch substeps int64 (the lengths are the caller's to check)."""
    return (
        type(currents_A) is np.ndarray
        and type(switch_substeps) is np.ndarray
        and currents_A.dtype == np.float64
        and switch_substeps.dtype == np.int64
        and currents_A.ndim == 2
        and currents_A.shape[1] == N_CHANNELS
    )


class Plant:
    """One rig: three nonlinear EHAs on one rudder, with faults.

    Parameters
    ----------
    params : RigParameters
        Physical parameters (per-channel mismatch included).
    substep_s : float
        Internal integration step [s] (default 100 us).  ``step`` durations must
        be whole multiples of it.
    faults : FaultSet or None
        Faults and load torques played from time 0; replace ``plant.faults`` at
        run time to inject or clear faults.  They are evaluated at the start of
        every ``step`` call and held over it.

    Notes
    -----
    Accuracy against a tight ``solve_ivp`` reference and speed are in
    ``docs/model.md`` and ``python -m plant_emulator.bench``.
    """

    sample_kernel = staticmethod(emulator_sample)
    """What samples this plant for a node (:func:`plant_emulator.kernels.emulator_sample`; the reference
    plant's is its numpy specification)."""

    def __init__(self, params: RigParameters, *, substep_s: float = 1e-4, faults: FaultSet | None = None):
        if not (isinstance(substep_s, (int, float)) and 0.0 < substep_s <= MAX_SUBSTEP_S):
            raise ModelError(f"substep_s must be in (0, {MAX_SUBSTEP_S:g}] s, got {substep_s!r}")
        ensure_compiled()  # now, not in the first step of a loop whose clock has started
        self.params = params
        self.substep_s = float(substep_s)
        self.faults = faults if faults is not None else FaultSet()
        chans = params.channels
        self._sqrt_nominal = tuple(math.sqrt(c.supply_pressure) for c in chans)
        # What the kernel reads besides the currents (layout IO_* of plant_emulator.kernels), one array
        # so that a step passes few arguments (each costs dispatch time).
        # The ping-pong buffer and the io array in one block (one array argument for emulator_tick).
        self._mem = np.zeros(MEM_SIZE)
        self._io = self._mem[MEM_IO:MEM_SIZE]
        self._io[IO_SQRT_NOMINAL : IO_SQRT_NOMINAL + N_CHANNELS] = self._sqrt_nominal
        self._last_duration, self._last_n = -1.0, 0
        self._nominal_supply = np.array([c.supply_pressure for c in chans])
        self._nominal_list = [float(c.supply_pressure) for c in chans]
        self._stiffness = np.array([c.stiffness for c in chans])
        self._lever = params.rudder.lever_arm
        self._modes: list[ChannelMode] = [ChannelMode.ACTIVE] * N_CHANNELS
        self.mode_version = 0
        """Changes whenever the modes the channels run (:attr:`running_modes`) may have changed."""
        self.reset()

    # -- state ---------------------------------------------------------------------------
    def reset(self, theta0_rad: float = 0.0) -> None:
        """Return to time 0 at rest (static equilibrium with the load at t = 0), modes ACTIVE."""
        self._modes = [ChannelMode.ACTIVE] * N_CHANNELS
        self._substeps = 0
        inputs = self.faults.plant_inputs(0.0, self._nominal_supply)
        # Two augmented vectors used in turn (ping-pong), overlapping in one buffer so
        # that both share the two correction slots g_a, g_b:
        #   row 0 = buf[0:24]  = [z (14), u (4), g_a (3), g_b (3)]   newest correction in g_a
        #   row 1 = buf[18:42] = [g_a (3), g_b (3), u (4), z (14)]   newest correction in g_b
        # A substep reads one row's z and writes the other's (no copies) and writes the
        # new correction once: it is "newest" for this row, "previous" for the next.
        # One buffer for the plant's life (in _mem, which a node binds once), zeroed on a reset.
        buf = self._mem[MEM_BUF : MEM_BUF + PP_SIZE]
        buf.fill(0.0)
        self._buf = buf
        self._rows = (buf[PP_ROWS[0]], buf[PP_ROWS[1]])
        self._z_views = (buf[PP_Z[0]], buf[PP_Z[1]])
        self._reads = (buf[PP_READ[0]], buf[PP_READ[1]])
        self._slot_a = buf[PP_SLOT_A]
        self._slot_b = buf[PP_SLOT_B]
        self._inputs = (buf[PP_INPUT[0]], buf[PP_INPUT[1]])
        z0 = rest_state(self.params, theta0_rad, inputs.load_torque_Nm)
        for view in self._z_views:
            view[:] = z0
        self._set_torque(inputs.load_torque_Nm)
        self._cur = 0
        self._set_null_bias((0.0, 0.0, 0.0))
        self._fault_effects = bool(self.faults.faults)
        self._set_supply([float(p) for p in inputs.supply_pressure_Pa])
        self._jammed = tuple(inputs.jammed)
        self._damped = tuple(inputs.damped)
        self._history_valid = False
        self._config: RigConfig = ()
        self._update_config()

    @property
    def _z(self) -> FloatArray:
        z: FloatArray = self._z_views[self._cur]
        return z

    def _set_torque(self, torque_Nm: float) -> None:
        for view in self._inputs:
            view[N_CHANNELS] = torque_Nm
        self._io[IO_TORQUE] = torque_Nm
        self._torque = float(self._inputs[0][N_CHANNELS])  # what the matrices see, for ``state``

    def _set_supply(self, supply_Pa: list[float]) -> None:
        self._supply = supply_Pa
        self._io[IO_SUPPLY : IO_SUPPLY + N_CHANNELS] = supply_Pa

    def _set_null_bias(self, null_bias_A: tuple[float, ...]) -> None:
        self._null_bias = null_bias_A
        self._io[IO_NULL_BIAS : IO_NULL_BIAS + N_CHANNELS] = null_bias_A

    @property
    def time_s(self) -> float:
        """Simulation time [s] (whole substeps)."""
        return self._substeps * self.substep_s

    def state_vector(self) -> FloatArray:
        """Copy of the state, order :data:`STATE_NAMES`."""
        return self._z.copy()

    def copy_state_into(self, out: FloatArray) -> None:
        """Copy the state (order :data:`STATE_NAMES`) into ``out``, shape (14,): no allocation (telemetry)."""
        np.copyto(out, self._z)

    def set_state_vector(self, z: FloatArray) -> None:
        """Overwrite the state (order :data:`STATE_NAMES`); time is unchanged."""
        z = np.asarray(z, dtype=float)
        if z.shape != (N_STATES,):
            raise ModelError(f"state vector must have shape ({N_STATES},), got {z.shape}")
        for view in self._z_views:
            view[:] = z
        self._history_valid = False

    @property
    def state(self) -> PlantState:
        """A snapshot of the plant."""
        return PlantState.from_vector(
            self._z.copy(),  # one copy, owned by the snapshot
            time_s=self.time_s,
            stiffness_N_m=self._stiffness,
            lever_m=self._lever,
            mode=self._effective_modes(),
            external_torque_Nm=self._torque,
            supply_pressure_Pa=np.array(self._supply),
            jammed=self._jammed,
        )

    @property
    def force_N(self) -> FloatArray:
        """Attachment forces ``K (x_n - r theta)`` [N], shape (3,) (cheaper than ``state``)."""
        z = self._z
        force: FloatArray = self._stiffness * (z[POSITION] - self._lever * z[THETA])
        return force

    @property
    def modes(self) -> tuple[ChannelMode, ...]:
        """Channel modes as commanded (``state.mode``: as the channels run them, see ``SpuriousDamping``)."""
        return tuple(self._modes)

    @property
    def running_modes(self) -> tuple[ChannelMode, ...]:
        """The modes the channels run (``state.mode``): the commanded ones, DAMPING where a fault holds a
        channel there. :attr:`mode_version` says when to read them again."""
        return self._effective_modes()

    def _effective_modes(self) -> tuple[ChannelMode, ...]:
        """The modes the channels run: the commanded ones, but DAMPING where a fault holds a channel there."""
        if not any(self._damped):
            return tuple(self._modes)
        return tuple(ChannelMode.DAMPING if d else m for m, d in zip(self._modes, self._damped, strict=True))

    def set_mode(self, channel: int, mode: ChannelMode) -> None:
        """Set the mode of ``channel`` (0-based)."""
        if isinstance(channel, bool) or not isinstance(channel, int) or not 0 <= channel < N_CHANNELS:
            raise ModelError(f"channel must be 0..{N_CHANNELS - 1}, got {channel!r}")
        if not isinstance(mode, ChannelMode):
            raise ModelError(f"mode must be a ChannelMode, got {mode!r}")
        self._modes[channel] = mode
        self._update_config()

    def silent_channels(self) -> frozenset[int]:
        """0-based channels whose bus node the faults silence now (read by the CAN node)."""
        return self.faults.silent_channels(self.time_s)

    # -- stepping ------------------------------------------------------------------------
    def _update_config(self) -> None:
        self.mode_version += 1
        config = channel_config(self._effective_modes(), self._jammed)
        if config != self._config:
            self._config = config
            disc = discretise(self.params, config, self.substep_s)
            self._step_a, self._step_b = pingpong_matrices(disc)
            self._mats_t = np.ascontiguousarray(np.stack([self._step_a.T, self._step_b.T]))
            self._history_valid = False  # the correction jumps when a channel connects

    def _apply_faults(self) -> None:
        if not self.faults.faults:
            if self._fault_effects:  # a fault set was just removed: back to healthy
                self._fault_effects = False
                self._set_null_bias((0.0, 0.0, 0.0))
                self._set_supply(list(self._nominal_list))
                self._set_torque(0.0)
                if any(self._jammed) or any(self._damped):
                    self._jammed = self._damped = (False,) * N_CHANNELS
                    self._update_config()
            return
        self._fault_effects = True
        inputs = self.faults.plant_inputs(self.time_s, self._nominal_supply)
        null_bias = tuple(inputs.null_bias_A.tolist())
        if null_bias != self._null_bias:
            self._set_null_bias(null_bias)
        supply = inputs.supply_pressure_Pa.tolist()
        if supply != self._supply:
            self._set_supply(supply)
        self._set_torque(inputs.load_torque_Nm)
        if inputs.jammed != self._jammed or inputs.damped != self._damped:
            self._jammed, self._damped = inputs.jammed, inputs.damped
            self._update_config()

    def n_substeps(self, duration_s: float) -> int:
        """Number of substeps in ``duration_s``; raises ModelError unless it is a whole multiple."""
        if duration_s == self._last_duration:
            return self._last_n
        n = round(duration_s / self.substep_s)
        if n < 1 or abs(n * self.substep_s - duration_s) > 1e-9 * max(1.0, abs(duration_s)):
            raise ModelError(
                f"duration_s = {duration_s!r} s is not a positive whole multiple of substep_s = {self.substep_s} s"
            )
        self._last_duration, self._last_n = duration_s, int(n)
        return int(n)

    def step(self, current_A: FloatArray | Sequence[float], duration_s: float) -> None:
        """Advance ``duration_s`` with the currents held (zero-order hold).

        Parameters
        ----------
        current_A : array_like, shape (3,)
            Servo-valve currents [A] (channel 1..3); ignored by non-ACTIVE channels.
        duration_s : float
            Whole multiple of ``substep_s`` [s], e.g. one 1 ms control period.
        """
        if isinstance(current_A, np.ndarray):
            shape: tuple[int, ...] = current_A.shape
            values = current_A.tolist()
        else:
            shape, values = np.shape(current_A), list(current_A)
        if shape != (N_CHANNELS,):
            raise ModelError(f"current_A must have shape ({N_CHANNELS},), got {shape}")
        c1, c2, c3 = map(float, values)
        if not math.isfinite(c1 + c2 + c3):
            raise ModelError(f"current_A must be finite, got {current_A}")
        n = self.n_substeps(duration_s)
        self._apply_faults()
        restart = not self._history_valid
        self._history_valid = True
        self._advance(n, restart, c1, c2, c3)
        self._substeps += n

    def step_switching(
        self, currents_A: FloatArray, switch_substeps: IntArray, duration_s: float, n_segments: int | None = None
    ) -> None:
        """Advance ``duration_s`` with currents that switch at given substeps of the step.

        Segment ``s`` holds ``currents_A[s]`` from substep ``switch_substeps[s]`` of the step to the next
        segment's (the last one to the end): a command the actuator electronics apply at the substep after
        its arrival, or a fixed command latency (``[previous, new]`` at ``[0, L]``). Faults are evaluated
        once, at the start of the step, as in :meth:`step`. One segment gives :meth:`step`'s bits; ``m``
        segments give the bits of ``m`` calls of :meth:`step` on a plant without faults.

        Parameters
        ----------
        currents_A : ndarray, shape (m, 3)
            Servo-valve currents [A] of each segment, float64.
        switch_substeps : ndarray of int64, shape (m,)
            First substep of each segment: ``0`` first, non-decreasing, each below the step's substeps
            (equal ones make empty segments, skipped).
        duration_s : float
            Whole multiple of ``substep_s`` [s].
        n_segments : int, optional
            Use only the first ``n_segments`` rows (preallocated arrays); default all.

        Raises
        ------
        ModelError
            On a bad shape, a non-finite current or switch substeps out of order or range.
        """
        m = len(switch_substeps) if n_segments is None else n_segments
        if not (_segment_arrays(currents_A, switch_substeps) and 1 <= m <= min(len(currents_A), len(switch_substeps))):
            raise ModelError(
                "step_switching needs currents_A float64 (m, 3) and switch_substeps int64 (m,) with m >= 1, got "
                f"{getattr(currents_A, 'shape', None)}, {getattr(switch_substeps, 'dtype', None)} "
                f"{getattr(switch_substeps, 'shape', None)}, n_segments {n_segments}"
            )
        n = self.n_substeps(duration_s)
        self._apply_faults()
        if not self._advance_switching(n, not self._history_valid, currents_A, switch_substeps, m):
            bounds = switch_substeps[:m].tolist()
            raise ModelError(
                f"switch substeps must start at 0, not decrease and stay below {n}, and the currents be finite; "
                f"got {bounds}, {currents_A[:m].tolist()}"
            )
        self._history_valid = True
        self._substeps += n

    def bind_segments(self, currents_A: FloatArray, switch_substeps: IntArray, duration_s: float) -> None:
        """Check once the preallocated arrays :meth:`step_bound` steps with (a node's, every period).

        Parameters are those of :meth:`step_switching`, the arrays as long as the most segments wanted.

        Raises
        ------
        ModelError
            On arrays of the wrong type or shape, or a duration not a whole number of substeps.
        """
        if not (
            _segment_arrays(currents_A, switch_substeps)
            and switch_substeps.ndim == 1
            and 1 <= len(switch_substeps) <= len(currents_A)
        ):
            raise ModelError(
                "bind_segments needs currents_A float64 (m, 3) and switch_substeps int64 (<= m,), got "
                f"{getattr(currents_A, 'shape', None)}, {getattr(switch_substeps, 'dtype', None)} "
                f"{getattr(switch_substeps, 'shape', None)}"
            )
        self._bound = (currents_A, switch_substeps, self.n_substeps(duration_s))

    def step_bound(self, n_segments: int) -> None:
        """:meth:`step_switching` over the arrays of :meth:`bind_segments` and their first ``n_segments``
        rows (the same bits), without checking the arrays again.

        Raises
        ------
        ModelError
            If nothing is bound, ``n_segments`` is out of range, or the segments are invalid (starts out of
            order or range, a current not finite).
        """
        currents_A, starts, n = self._bound
        if not 1 <= n_segments <= len(starts):
            raise ModelError(f"n_segments must be in 1..{len(starts)}, got {n_segments}")
        self._apply_faults()
        if not self._advance_switching(n, not self._history_valid, currents_A, starts, n_segments):
            self._refuse_segments(n, n_segments)
        self._history_valid = True
        self._substeps += n

    _bound: tuple[FloatArray, IntArray, int] = (np.zeros((1, N_CHANNELS)), np.zeros(0, dtype=np.int64), 0)

    def open_bound_step(self) -> float:
        """Start a :meth:`step_bound` that :meth:`step_bound_and_sample` completes, for a caller that changes
        modes in between (a node's supervision of the next period): the faults are evaluated now, at the
        step's start, and the step runs on the configuration of now, whatever ``set_mode`` does before it.

        Returns
        -------
        float
            The time at the end of the step [s] (the time of the sample).
        """
        if self._fault_effects or self.faults.faults:
            self._apply_faults()
        self._opened = (self._mats_t, self._step_a, self._step_b, not self._history_valid, self._config)
        return (self._substeps + self._bound[2]) * self.substep_s

    def step_bound_and_sample(
        self, n_segments: int, work: FloatArray, sensor: FloatArray, t_s: float, noise_row: int
    ) -> None:
        """The step :meth:`open_bound_step` opened (:meth:`step_bound`'s bits), then a node's sample at its
        end with no sensor fault acting, in one compiled call (:func:`plant_emulator.kernels.emulator_tick`,
        whose ``work``, ``sensor``, ``t_s`` and ``noise_row`` these are).

        Raises
        ------
        ModelError
            If ``n_segments`` is out of range or the segments are invalid (nothing stepped nor sampled).
        """
        mats_t, _, _, restart, config = self._opened
        currents_A, starts, n = self._bound
        if not 1 <= n_segments <= len(starts):
            raise ModelError(f"n_segments must be in 1..{len(starts)}, got {n_segments}")
        cur = emulator_tick(
            self._mem, self._cur, n, mats_t, restart, currents_A, starts, n_segments, work, sensor, t_s, noise_row
        )
        if cur < 0:
            self._refuse_segments(n, n_segments)
        self._cur = cur
        # A mode change since open_bound_step restarts the correction's history at the next step, as
        # it would have after a step_bound; otherwise the history is now valid.
        self._history_valid = self._config is config
        self._substeps += n

    def _refuse_segments(self, n: int, n_segments: int) -> None:
        currents_A, starts, _ = self._bound
        raise ModelError(
            f"switch substeps must start at 0, not decrease and stay below {n}, and the currents be finite; "
            f"got {starts[:n_segments].tolist()}, {currents_A[:n_segments].tolist()}"
        )

    _opened: tuple[FloatArray, FloatArray, FloatArray, bool, RigConfig] = (
        np.zeros((2, 24, N_STATES)),
        np.zeros((N_STATES, 24)),
        np.zeros((N_STATES, 24)),
        True,
        (),
    )

    def _advance_switching(
        self, n: int, restart: bool, currents_A: FloatArray, starts: IntArray, n_segments: int
    ) -> bool:
        """``n`` substeps in segments (compiled: :func:`plant_emulator.kernels.plant_step_switching`;
        :class:`plant_emulator.reference.ReferencePlant` is the specification). False, nothing stepped,
        if the segments are invalid (starts out of order or range, a current not finite)."""
        cur = plant_step_switching(
            self._buf, self._cur, n, self._mats_t, self._io, restart, currents_A, starts, n_segments
        )
        if cur < 0:
            return False
        self._cur = cur
        return True

    def _advance(self, n: int, restart: bool, c1: float, c2: float, c3: float) -> None:
        """``n`` substeps with currents ``c1..c3`` [A] held (compiled: :func:`plant_emulator.kernels.plant_step`;
        :class:`plant_emulator.reference.ReferencePlant` is the specification)."""
        self._cur = plant_step(self._buf, self._cur, n, self._mats_t, self._io, restart, c1, c2, c3)
