"""Linearised models of the rig: per-channel model (7) and the coupled plant.

Per-channel state (seed eq. (7)), SI units::

    x_n = [theta (rad), theta_dot (rad/s), x (m), x_dot (m/s), p (Pa), spool (m)]

The rudder is shared between the ``n_active`` channels that push it, so the
per-channel model sees ``J_r / n_active`` and ``b_r / n_active`` (with identical
channels moving together the coupled plant reduces exactly to this model).

The coupled plant keeps one rudder and the four hydraulic states of every
active channel: ``[theta, theta_dot, x_1, x_dot_1, p_1, spool_1, x_2, ...]``
(14 states with three channels).

Measured outputs used by the observer, every control tick: the piston
position ``x_n`` and the attachment force ``F_n = K (x_n - r theta)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil.arrays import FloatArray
from hil.params import ChannelParameters, RigParameters, RudderParameters

N_STATES = 6
IDX_THETA, IDX_THETA_DOT, IDX_X, IDX_X_DOT, IDX_P, IDX_SPOOL = range(N_STATES)
STATE_NAMES: tuple[str, ...] = ("theta", "theta_dot", "x", "x_dot", "p", "spool")
STATE_UNITS: tuple[str, ...] = ("rad", "rad/s", "m", "m/s", "Pa", "m")
OUTPUT_NAMES: tuple[str, ...] = ("x", "F")

# Envelope used to scale states (fractions of physical limits); only conditioning
# depends on these, not the designed poles.
THETA_ENVELOPE_RAD = 0.1
THETA_RATE_ENVELOPE_RAD_S = 1.0
PRESSURE_ENVELOPE_FRACTION = 0.1


@dataclass(frozen=True)
class ChannelModel:
    """Continuous linear model (7) of one channel, with its scaling.

    Attributes
    ----------
    A : ndarray, shape (6, 6)
        State matrix [SI].
    B : ndarray, shape (6, 1)
        Input matrix for the valve current [state units / (A s)].
    C : ndarray, shape (2, 6)
        Outputs ``[x (m), F (N)]``.
    state_scale : ndarray, shape (6,)
        Typical magnitude of each state (``x = diag(state_scale) x_scaled``).
    output_scale : ndarray, shape (2,)
        Typical magnitude of each output [m, N].
    input_scale : float
        Typical current [A] (the current limit).
    n_active : int
        Number of channels sharing the rudder in this model.
    """

    A: FloatArray
    B: FloatArray
    C: FloatArray
    state_scale: FloatArray
    output_scale: FloatArray
    input_scale: float
    n_active: int

    def scaled(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return ``(A_s, B_s, C_s)`` of the scaled model (dimensionless states, input, outputs)."""
        s = self.state_scale
        A_s = self.A * s[np.newaxis, :] / s[:, np.newaxis]
        B_s = self.B * self.input_scale / s[:, np.newaxis]
        C_s = self.C * s[np.newaxis, :] / self.output_scale[:, np.newaxis]
        return A_s, B_s, C_s


def state_scale(channel: ChannelParameters, rudder: RudderParameters, current_limit_A: float) -> FloatArray:
    """Typical state magnitudes used for scaling, SI.

    Parameters
    ----------
    channel, rudder : parameters
        The channel and rudder.
    current_limit_A : float
        Servo current limit [A]; the spool scale is ``k_valve * current_limit_A``.
    """
    r = rudder.lever_arm
    return np.array(
        [
            THETA_ENVELOPE_RAD,
            THETA_RATE_ENVELOPE_RAD_S,
            r * THETA_ENVELOPE_RAD,
            r * THETA_RATE_ENVELOPE_RAD_S,
            PRESSURE_ENVELOPE_FRACTION * channel.supply_pressure,
            channel.k_valve * current_limit_A,
        ]
    )


def channel_matrices(
    channel: ChannelParameters, rudder: RudderParameters, n_active: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Return ``(A, B, C)`` of model (7) for one channel, rudder shared by ``n_active``.

    Parameters
    ----------
    channel : ChannelParameters
        Channel parameters (``kqx``, ``kqp`` are the linearisation point).
    rudder : RudderParameters
        Rudder parameters; ``J_r`` and ``b_r`` are divided by ``n_active``.
    n_active : int
        Number of channels pushing the rudder (1..3).

    Returns
    -------
    A : ndarray (6, 6), B : ndarray (6, 1), C : ndarray (2, 6)
    """
    if n_active < 1:
        raise ValueError(f"n_active must be >= 1, got {n_active}")
    c = channel
    J = rudder.inertia / n_active
    b_r = rudder.damping / n_active
    r = rudder.lever_arm
    K = c.stiffness
    hyd = 2.0 * c.bulk_modulus / c.volume
    A = np.zeros((N_STATES, N_STATES))
    A[0, 1] = 1.0
    A[1, 0] = -(r**2) * K / J
    A[1, 1] = -b_r / J
    A[1, 2] = r * K / J
    A[2, 3] = 1.0
    A[3, 0] = K * r / c.mass
    A[3, 2] = -K / c.mass
    A[3, 3] = -c.damping / c.mass
    A[3, 4] = c.area / c.mass
    A[4, 3] = -hyd * c.area
    A[4, 4] = -hyd * (c.leakage + c.kqp)
    A[4, 5] = hyd * c.kqx
    A[5, 5] = -1.0 / c.tau_valve
    B = np.zeros((N_STATES, 1))
    B[5, 0] = c.k_valve / c.tau_valve
    C = np.zeros((2, N_STATES))
    C[0, IDX_X] = 1.0
    C[1, IDX_THETA] = -K * r
    C[1, IDX_X] = K
    return A, B, C


def channel_model(
    channel: ChannelParameters, rudder: RudderParameters, n_active: int, current_limit_A: float
) -> ChannelModel:
    """Build the scaled per-channel model (7); see :func:`channel_matrices`."""
    A, B, C = channel_matrices(channel, rudder, n_active)
    s = state_scale(channel, rudder, current_limit_A)
    force_scale = s[IDX_P] * channel.area
    return ChannelModel(
        A=A,
        B=B,
        C=C,
        state_scale=s,
        output_scale=np.array([s[IDX_X], force_scale]),
        input_scale=float(current_limit_A),
        n_active=n_active,
    )


def zoh(A: FloatArray, B: FloatArray, period_s: float) -> tuple[FloatArray, FloatArray]:
    """Exact zero-order-hold discretisation.

    ``expm([[A, B], [0, 0]] T) = [[A_d, B_d], [0, I]]``.

    Parameters
    ----------
    A : ndarray (n, n)
    B : ndarray (n, m)
    period_s : float
        Sample period [s], > 0.

    Returns
    -------
    A_d : ndarray (n, n), B_d : ndarray (n, m)
    """
    if not period_s > 0.0:
        raise ValueError(f"period_s must be > 0, got {period_s!r}")
    n, m = A.shape[0], B.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    import scipy.linalg  # here, not at the top: a saved design's law loads this module without scipy

    E = scipy.linalg.expm(M * period_s)
    return E[:n, :n].copy(), E[:n, n:].copy()


@dataclass(frozen=True)
class DelayedZoh:
    """Exact discretisation of ``x' = A x + B u(t - L)`` with ``u`` held per period.

    With ``L = d T + l`` (``d`` whole periods, ``0 <= l < T``) the command computed at
    ``t_k`` acts from ``t_k + L``, so over ``[t_j, t_j+1)`` the plant sees ``u_{j-d-1}``
    until ``t_j + l`` and ``u_{j-d}`` after::

        x_{j+1} = A_d x_j + B_now u_{j-d} + B_prev u_{j-d-1}

    ``B_now = int_0^{T-l} e^{A s} ds B`` and ``B_prev = e^{A (T-l)} int_0^{l} e^{A s} ds B``
    (zero when ``l = 0``).

    Attributes
    ----------
    A_d : ndarray (n, n)
    B_now, B_prev : ndarray (n, m)
    whole_periods : int
        ``d``.
    fraction_s : float
        ``l`` [s].
    """

    A_d: FloatArray
    B_now: FloatArray
    B_prev: FloatArray
    whole_periods: int
    fraction_s: float

    @property
    def delay_states(self) -> int:
        """Past commands the discrete model needs: ``d``, plus one when ``l > 0``."""
        return self.whole_periods + (1 if self.fraction_s > 0.0 else 0)


#: Latencies within this fraction of a period of a whole number of periods are that whole number.
LATENCY_SNAP = 1e-9


def delayed_zoh(A: FloatArray, B: FloatArray, period_s: float, latency_s: float) -> DelayedZoh:
    """Discretise ``x' = A x + B u(t - latency_s)`` exactly (see :class:`DelayedZoh`).

    Parameters
    ----------
    A : ndarray (n, n)
    B : ndarray (n, m)
    period_s : float
        Control period ``T`` [s], > 0.
    latency_s : float
        Command latency ``L`` [s], >= 0.

    Raises
    ------
    ValueError
        If ``period_s <= 0`` or ``latency_s`` is negative or not finite.
    """
    if not period_s > 0.0:
        raise ValueError(f"period_s must be > 0, got {period_s!r}")
    if not (math.isfinite(latency_s) and latency_s >= 0.0):
        raise ValueError(f"latency_s must be a finite number >= 0, got {latency_s!r}")
    periods = latency_s / period_s
    whole = math.floor(periods + LATENCY_SNAP)
    fraction = (periods - whole) * period_s
    if fraction <= LATENCY_SNAP * period_s:
        fraction = 0.0
    A_d, B_d = zoh(A, B, period_s)
    if fraction == 0.0:
        return DelayedZoh(A_d, B_d, np.zeros_like(B_d), whole, 0.0)
    A_late, B_late = zoh(A, B, period_s - fraction)
    _, B_early = zoh(A, B, fraction)
    return DelayedZoh(A_d, B_late, A_late @ B_early, whole, fraction)


@dataclass(frozen=True)
class CoupledModel:
    """Continuous linear model of the active channels on the shared rudder.

    Attributes
    ----------
    A : ndarray (2 + 4 m, 2 + 4 m)
        State matrix, state ``[theta, theta_dot, (x, x_dot, p, spool) per active channel]``.
    B : ndarray (2 + 4 m, m)
        One current input per active channel [A].
    active : tuple of int
        Indices (0-based) of the active channels, in state order.
    """

    A: FloatArray
    B: FloatArray
    active: tuple[int, ...]

    def channel_state_index(self, k: int) -> int:
        """Index of ``x`` of the ``k``-th active channel in the coupled state."""
        return 2 + 4 * k

    def measurement_matrix(self, params: RigParameters) -> FloatArray:
        """Outputs ``[x_n, F_n]`` for each active channel, shape (2 m, n_states)."""
        m = len(self.active)
        r = params.rudder.lever_arm
        Cm = np.zeros((2 * m, self.A.shape[0]))
        for k, n in enumerate(self.active):
            K = params.channels[n].stiffness
            j = self.channel_state_index(k)
            Cm[2 * k, j] = 1.0
            Cm[2 * k + 1, 0] = -K * r
            Cm[2 * k + 1, j] = K
        return Cm


def coupled_model(params: RigParameters, active: tuple[int, ...] = (0, 1, 2)) -> CoupledModel:
    """Linearised coupled plant: one rudder, the active channels (inactive ones detached).

    Parameters
    ----------
    params : RigParameters
        Each channel with its own ``kqx`` (the mismatch is kept).
    active : tuple of int
        Active channel indices; a channel not listed exerts no force (modelled as
        detached, the idealisation of damping mode).
    """
    if not active:
        raise ValueError("coupled_model needs at least one active channel")
    m = len(active)
    n = 2 + 4 * m
    rud = params.rudder
    r = rud.lever_arm
    A = np.zeros((n, n))
    B = np.zeros((n, m))
    A[0, 1] = 1.0
    A[1, 1] = -rud.damping / rud.inertia
    for k, ch in enumerate(active):
        c = params.channels[ch]
        j = 2 + 4 * k
        K = c.stiffness
        hyd = 2.0 * c.bulk_modulus / c.volume
        A[1, 0] += -(r**2) * K / rud.inertia
        A[1, j] = r * K / rud.inertia
        A[j, j + 1] = 1.0
        A[j + 1, 0] = K * r / c.mass
        A[j + 1, j] = -K / c.mass
        A[j + 1, j + 1] = -c.damping / c.mass
        A[j + 1, j + 2] = c.area / c.mass
        A[j + 2, j + 1] = -hyd * c.area
        A[j + 2, j + 2] = -hyd * (c.leakage + c.kqp)
        A[j + 2, j + 3] = hyd * c.kqx
        A[j + 3, j + 3] = -1.0 / c.tau_valve
        B[j + 3, k] = c.k_valve / c.tau_valve
    return CoupledModel(A=A, B=B, active=tuple(active))
