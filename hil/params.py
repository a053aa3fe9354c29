"""Physical parameters of the triple-redundant rudder rig.

One dataclass for what the three electro-hydraulic actuators (EHAs) and the
rudder *are*.  Both the plant emulator (nonlinear truth) and the controller
design (linearised model (7) of the seed paper) read from it, so a parameter
exists in exactly one place.  Every value is SI.

Defaults are the seed paper's Section IV values; ``KQx`` per channel is the
paper's mismatch scenario (2.7 / 2.8 / 2.9).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any

N_CHANNELS = 3

#: Time from a feedback sample at the plant to the command computed from it being applied at the
#: plant [s], the rig's *command latency*.  Realtime, the actuator electronics apply a command at
#: the integration substep after the frame arrives; lockstep runs and ``hil sim`` model the same
#: latency as this fixed delay, so the three modes stay comparable; the controller's design check
#: models it exactly (a fractional-period input delay).  A whole number of plant substeps.
DEFAULT_COMMAND_LATENCY_S = 400e-6

# Plant state layout -----------------------------------------------------------------------
# The order of the plant's state vector (SI), grouped by quantity so each group is a contiguous
# slice.  It lives here, below both nodes, so the plant model (plant_emulator.model) and the
# telemetry that derives series from a logged state (hil.telemetry.schema) read the same layout.
#: Length of the plant's state vector ``[theta, theta_dot, x_1..3, xdot_1..3, P_1..3, xv_1..3]``.
N_STATES = 2 + 4 * N_CHANNELS
#: Rudder angle theta [rad].
THETA = 0
#: Rudder rate dtheta/dt [rad/s].
THETA_DOT = 1
#: Piston positions x_n [m].
POSITION = slice(2, 2 + N_CHANNELS)
#: Piston velocities dx_n/dt [m/s].
VELOCITY = slice(2 + N_CHANNELS, 2 + 2 * N_CHANNELS)
#: Load pressures P_n [Pa].
PRESSURE = slice(2 + 2 * N_CHANNELS, 2 + 3 * N_CHANNELS)
#: Spool positions xv_n [m].
SPOOL = slice(2 + 3 * N_CHANNELS, 2 + 4 * N_CHANNELS)
STATE_NAMES: tuple[str, ...] = (
    "theta",
    "theta_dot",
    *(f"{stem}_{n}" for stem in ("x", "xdot", "P", "xv") for n in range(1, N_CHANNELS + 1)),
)
"""Name of each entry of the plant's state vector, in order."""


@dataclass(frozen=True)
class ChannelParameters:
    """One EHA channel (seed equations (1)-(5)).

    Attributes
    ----------
    k_valve : float
        Servo-valve gain ``k`` [m/A]: spool displacement per torque-motor current.
    tau_valve : float
        Servo-valve time constant ``tau`` [s].
    kqx : float
        Flow gain ``K_Qx`` [m^2/s]: no-load flow per unit spool displacement.
        Eq. (2) is written with ``mu b sqrt(1/rho) = K_Qx / sqrt(P_s)``.
    kqp : float
        Flow-pressure coefficient ``K_QP`` [m^3/(s Pa)] of the linearised orifice
        (used by the controller model only; the emulator uses the square-root law).
    area : float
        Piston area ``A`` [m^2].
    volume : float
        Total trapped oil volume ``V`` [m^3] (``V/(2E)`` is the load compliance).
    bulk_modulus : float
        Oil bulk modulus ``E`` [Pa].
    leakage : float
        Cross-port leakage coefficient ``C`` [m^3/(s Pa)].
    mass : float
        Piston and rod mass ``m`` [kg].
    damping : float
        Piston viscous friction ``B`` [N s/m].
    stiffness : float
        Attachment stiffness ``K`` [N/m] between piston and rudder horn.
    supply_pressure : float
        Supply pressure ``P_s`` [Pa].
    bypass_leakage : float
        Cross-port leakage added when the channel's bypass valve is open
        (DAMPING / OFF modes) [m^3/(s Pa)].  The piston then damps with about
        ``A^2 / bypass_leakage`` = 2.1e4 N s/m (default): a failed channel costs
        an active one about 12 % of its stall force ``A P_s`` at 0.5 rad/s rudder rate.
        Plant emulator only.
    """

    k_valve: float = 3.04e-3
    tau_valve: float = 0.01
    kqx: float = 2.8
    kqp: float = 1.75e-11
    area: float = 2.3e-3
    volume: float = 1.1e-4
    bulk_modulus: float = 8e8
    leakage: float = 1e-11
    mass: float = 25.0
    damping: float = 1e4
    stiffness: float = 4e8
    supply_pressure: float = 21e6
    bypass_leakage: float = 2.5e-10

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise TypeError(f"ChannelParameters.{f.name} must be a number, got {value!r}")
            if f.name != "kqp" and f.name != "leakage" and not value > 0.0:
                raise ValueError(f"ChannelParameters.{f.name} must be > 0, got {value!r}")
            if value < 0.0:
                raise ValueError(f"ChannelParameters.{f.name} must be >= 0, got {value!r}")


@dataclass(frozen=True)
class RudderParameters:
    """The shared control surface (seed equation (6)).

    Attributes
    ----------
    inertia : float
        Equivalent moment of inertia ``J_r`` [kg m^2].
    damping : float
        Rudder viscous damping ``b_r`` [N m s/rad].
    lever_arm : float
        Horn radius ``r_r`` [m]: rudder displacement at the attachment is ``r_r theta``.
    """

    inertia: float = 13.5
    damping: float = 51.75
    lever_arm: float = 0.54

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not value > 0.0:
                raise ValueError(f"RudderParameters.{f.name} must be a number > 0, got {value!r}")


def _paper_channels() -> tuple[ChannelParameters, ...]:
    return tuple(ChannelParameters(kqx=kqx) for kqx in (2.7, 2.8, 2.9))


@dataclass(frozen=True)
class RigParameters:
    """Three channels on one rudder.

    Attributes
    ----------
    channels : tuple of ChannelParameters
        One entry per channel, index 0 is channel 1.
    rudder : RudderParameters
        The common control surface.
    """

    channels: tuple[ChannelParameters, ...] = field(default_factory=_paper_channels)
    rudder: RudderParameters = field(default_factory=RudderParameters)

    def __post_init__(self) -> None:
        if len(self.channels) != N_CHANNELS:
            raise ValueError(f"RigParameters needs {N_CHANNELS} channels, got {len(self.channels)}")

    @classmethod
    def paper(cls) -> RigParameters:
        """The seed paper's Section IV rig with ``K_Qx`` = 2.7 / 2.8 / 2.9."""
        return cls()

    @classmethod
    def identical(cls, channel: ChannelParameters | None = None) -> RigParameters:
        """Three identical channels (no mismatch, so no force fight)."""
        ch = channel or ChannelParameters()
        return cls(channels=(ch, ch, ch))

    def with_channel(self, index: int, **changes: Any) -> RigParameters:
        """Return a copy with channel ``index`` (0-based) changed."""
        chans = list(self.channels)
        chans[index] = replace(chans[index], **changes)
        return replace(self, channels=tuple(chans))

    def nominal_channel(self) -> ChannelParameters:
        """Channel parameters averaged over the channels (the controller's design model)."""
        values = {
            f.name: sum(getattr(c, f.name) for c in self.channels) / len(self.channels)
            for f in fields(ChannelParameters)
        }
        return ChannelParameters(**values)
