"""What a scenario does to the rig: faults, load torques and sensor imperfections.

These are the scenario's description (:mod:`hil.scenario` reads them from its files), below
both nodes: the plant emulator and the offline loop play them; the controller only loads
them with the scenario, without importing the plant.

Every fault is a small frozen dataclass on one base, :class:`TimedFault`: a start time
``start_s`` and an optional end time ``end_s`` (``None``: until the end of the run), both
keyword-only; it is active for ``start_s <= t < end_s``.  The base checks the window and
every numeric field (declared with :func:`number`, whose bounds the scenario reader applies
too).  A :class:`FaultSet` holds any number of them and answers the questions the plant,
the sensor model and the CAN node ask at time ``t``:

* :meth:`FaultSet.plant_inputs` -- currents added to the commands (null bias, hard-over,
  oscillatory failure), jammed spools, channels held in damping, supply pressures and the
  external load torque (read by
  :class:`plant_emulator.model.Plant` and :class:`plant_emulator.batch.BatchPlant`
  at the start of every ``step`` call, so the node and the offline simulation
  play faults the same way simply by stepping the plant);
* :meth:`FaultSet.sensor_faults` -- read by :class:`plant_emulator.sensors.SensorModel`;
* :meth:`FaultSet.silent_channels` -- read by the CAN node (the plant keeps running).

Channels are 0-based here (``0`` is channel 1).  Scenario files use 1-based
channel numbers; :mod:`hil.scenario` converts.  Per-channel parameter mismatch
is not a fault object: it lives in :class:`hil.params.RigParameters`.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Union, get_args

import numpy as np

from hil.arrays import FloatArray
from hil.params import N_CHANNELS

#: Sensor quantities a sensor fault may target.  The first four have one
#: sensor per channel; the rudder sensors are single (``channel`` must be ``None``).
CHANNEL_SENSORS: tuple[str, ...] = ("force", "position", "pressure", "spool")
RUDDER_SENSORS: tuple[str, ...] = ("rudder_angle", "rudder_rate")
SENSOR_NAMES: tuple[str, ...] = CHANNEL_SENSORS + RUDDER_SENSORS


class SensorConfigError(ValueError):
    """An invalid sensor setting (names the sensor and the field)."""


@dataclass(frozen=True)
class SensorSpec:
    """Baseline imperfection of one kind of sensor (all channels alike).

    Attributes
    ----------
    bias : float
        Constant offset [sensor unit].
    drift_per_s : float
        Offset growth rate [sensor unit / s] from t = 0.
    noise_std : float
        White Gaussian noise standard deviation [sensor unit], >= 0.
    """

    bias: float = 0.0
    drift_per_s: float = 0.0
    noise_std: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise SensorConfigError(f"SensorSpec.{f.name} must be a finite number, got {value!r}")
        if self.noise_std < 0.0:
            raise SensorConfigError(f"SensorSpec.noise_std must be >= 0, got {self.noise_std}")


@dataclass(frozen=True)
class SensorConfig:
    """Baseline settings of every sensor kind (units: N, m, Pa, m, rad, rad/s).

    Attributes
    ----------
    force, position, pressure, spool : SensorSpec
        Per-channel sensors (same spec on the three channels).
    rudder_angle, rudder_rate : SensorSpec
        Rudder sensors.
    """

    force: SensorSpec = field(default_factory=SensorSpec)
    position: SensorSpec = field(default_factory=SensorSpec)
    pressure: SensorSpec = field(default_factory=SensorSpec)
    spool: SensorSpec = field(default_factory=SensorSpec)
    rudder_angle: SensorSpec = field(default_factory=SensorSpec)
    rudder_rate: SensorSpec = field(default_factory=SensorSpec)

    def spec(self, sensor: str) -> SensorSpec:
        """The spec of ``sensor`` (one of :data:`SENSOR_NAMES`)."""
        if sensor not in SENSOR_NAMES:
            raise SensorConfigError(f"unknown sensor {sensor!r}; known: {', '.join(SENSOR_NAMES)}")
        spec: SensorSpec = getattr(self, sensor)
        return spec

    @classmethod
    def ideal(cls) -> SensorConfig:
        """Perfect sensors."""
        return cls()


class FaultError(ValueError):
    """A fault definition with an invalid field (names the fault type and the field)."""


def number(
    default: float | None = None, *, required: bool = False, minimum: float | None = None, positive: bool = False
) -> Any:
    """A numeric fault field: checked by :class:`TimedFault` and read alike by the scenario reader.

    Parameters
    ----------
    default : float or None
        Value when the field is not given (ignored when ``required``).
    required : bool
        The field has no default (a scenario file must give it).
    minimum : float, optional
        Smallest value allowed (inclusive).
    positive : bool
        The value must be > 0.
    """
    meta = {"number": True, "minimum": minimum, "positive": positive}
    return field(metadata=meta) if required else field(default=default, metadata=meta)


def _check_number(kind: str, name: str, value: object, minimum: float | None, positive: bool) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise FaultError(f"{kind}.{name} must be a finite number, got {value!r}")
    if positive and not value > 0.0:
        raise FaultError(f"{kind}.{name} must be > 0, got {value}")
    if minimum is not None and value < minimum:
        raise FaultError(f"{kind}.{name} must be >= {minimum}, got {value}")


def _ramp_fraction(t_s: float, start_s: float, ramp_s: float) -> float:
    """How far a linear ramp from ``start_s`` lasting ``ramp_s`` [s] has come at ``t_s``: 0 to 1 (0 s: a step)."""
    return 1.0 if ramp_s == 0.0 else min(1.0, max(0.0, (t_s - start_s) / ramp_s))


def _check_channel(kind: str, channel: object) -> None:
    if isinstance(channel, bool) or not isinstance(channel, int) or not 0 <= channel < N_CHANNELS:
        raise FaultError(f"{kind}.channel must be an int in 0..{N_CHANNELS - 1} (0-based), got {channel!r}")


@dataclass(frozen=True)
class TimedFault:
    """What every fault has: an activity window, the checks of its fields, and :meth:`is_active`.

    The window fields are keyword-only (``ValveJam(1, start_s=0.1, end_s=0.2)``), so each fault
    type's own fields come first, positionally, and are declared once.  Numeric fields made with
    :func:`number` are checked here (finite, and their bounds); a type adds its other checks in
    :meth:`_check_fields`.  ``KIND`` is the type's ``kind`` in scenario files.

    Attributes
    ----------
    start_s : float
        Start of the activity window [s], >= 0.
    end_s : float or None
        End of the window [s], > ``start_s``; None: until the end of the run.
    """

    KIND: ClassVar[str] = ""
    start_s: float = field(default=0.0, kw_only=True)
    end_s: float | None = field(default=None, kw_only=True)

    def __post_init__(self) -> None:
        kind = type(self).__name__
        for f in fields(self):
            value = getattr(self, f.name)
            if f.metadata.get("number") and not (value is None and f.default is None):  # None: an optional one
                _check_number(kind, f.name, value, f.metadata["minimum"], f.metadata["positive"])
        self._check_fields(kind)
        start_s, end_s = self.start_s, self.end_s
        if isinstance(start_s, bool) or not (
            isinstance(start_s, (int, float)) and math.isfinite(start_s) and start_s >= 0.0
        ):
            raise FaultError(f"{kind}.start_s must be a finite number >= 0 s, got {start_s!r}")
        if end_s is not None and not (isinstance(end_s, (int, float)) and end_s > start_s):
            raise FaultError(f"{kind}.end_s must be > start_s ({start_s} s), got {end_s!r}")

    def _check_fields(self, kind: str) -> None:
        """Checks beyond :func:`number`'s (``kind`` names the fault type in the error)."""

    def is_active(self, t_s: float) -> bool:
        """True when ``start_s <= t_s < end_s`` (``end_s`` None: open-ended)."""
        return self.start_s <= t_s and (self.end_s is None or t_s < self.end_s)


# --------------------------------------------------------------------------- plant faults


@dataclass(frozen=True)
class ChannelFault(TimedFault):
    """A fault on one channel (a base).

    Attributes
    ----------
    channel : int
        0-based channel (the first field of every channel fault).
    """

    channel: int

    def _check_fields(self, kind: str) -> None:
        _check_channel(kind, self.channel)

    def null_bias_A(self, t_s: float) -> float:
        """Current [A] the fault adds to the channel's commanded current at ``t_s`` (assumes active)."""
        return 0.0


@dataclass(frozen=True)
class ValveNullBias(ChannelFault):
    """Servo-valve null bias: a current offset added to the commanded current.

    Attributes
    ----------
    current_A : float
        Offset ``i_null`` [A] in ``tau dxv/dt = -xv + k (i + i_null)``.
    """

    KIND = "valve_null_bias"
    current_A: float = number(required=True)

    def null_bias_A(self, t_s: float) -> float:
        return float(self.current_A)


@dataclass(frozen=True)
class HardOver(ChannelFault):
    """Hard-over runaway: the servo amplifier drives the torque motor towards one rail.

    Modelled as a current added to the command (as a null bias, so the plant kernel is the same), ramping
    from 0 at ``start_s`` to ``current_A`` in ``ramp_s``.  With ``|current_A|`` beyond the controller's
    current limit (0.5 A by default) the channel runs away whatever it is commanded, until it is put in
    damping (a damped channel's valve is disconnected from the cylinder).

    Attributes
    ----------
    current_A : float
        Runaway current [A]; its sign is the direction.
    ramp_s : float
        Time to reach it [s], >= 0 (0: a step).
    """

    KIND = "hard_over"
    current_A: float = number(required=True)
    ramp_s: float = number(0.0, minimum=0.0)

    def null_bias_A(self, t_s: float) -> float:
        fraction = _ramp_fraction(t_s, self.start_s, self.ramp_s)
        return float(self.current_A) * fraction


@dataclass(frozen=True)
class OscillatoryFailure(ChannelFault):
    """Oscillatory failure case (OFC, "liquid"): a sinusoid added to the channel's servo current.

    ``amplitude sin(2 pi f (t - start_s) + phase)``, held over each plant step as the command is (so
    ``frequency_hz`` should stay well under half the control rate).

    Attributes
    ----------
    amplitude_A : float
        Amplitude [A], >= 0.
    frequency_hz : float
        Frequency [Hz], > 0.
    phase_rad : float
        Phase at ``start_s`` [rad].
    """

    KIND = "oscillatory"
    amplitude_A: float = number(required=True, minimum=0.0)
    frequency_hz: float = number(required=True, positive=True)
    phase_rad: float = number(0.0)

    def null_bias_A(self, t_s: float) -> float:
        arg = 2.0 * math.pi * self.frequency_hz * (t_s - self.start_s) + self.phase_rad
        return float(self.amplitude_A) * math.sin(arg)


@dataclass(frozen=True)
class ValveJam(ChannelFault):
    """Servo-valve spool jammed: frozen at its position at ``start_s``.

    While active the spool ignores the current (``dxv/dt = 0``); the orifice
    keeps passing the flow the frozen opening gives.  After ``end_s`` the spool
    moves again from where it stuck.
    """

    KIND = "valve_jam"


@dataclass(frozen=True)
class SupplyPressureLoss(ChannelFault):
    """Loss of supply pressure on one channel.

    ``P_s`` ramps linearly from the nominal value (``ChannelParameters.supply_pressure``)
    at ``start_s`` to ``final_pressure_Pa`` at ``start_s + ramp_s`` and stays
    there until ``end_s`` (then it is nominal again).

    Attributes
    ----------
    final_pressure_Pa : float
        Supply pressure reached at the end of the ramp [Pa], >= 0.
    ramp_s : float
        Ramp duration [s], >= 0 (0: a step).
    """

    KIND = "pressure_loss"
    final_pressure_Pa: float = number(0.0, minimum=0.0)
    ramp_s: float = number(0.05, minimum=0.0)

    def pressure_Pa(self, t_s: float, nominal_Pa: float) -> float:
        """Supply pressure [Pa] at ``t_s`` given the nominal one (assumes active)."""
        fraction = _ramp_fraction(t_s, self.start_s, self.ramp_s)
        return nominal_Pa + (self.final_pressure_Pa - nominal_Pa) * fraction


@dataclass(frozen=True)
class SpuriousDamping(ChannelFault):
    """The channel's mode valve drops to damping and will not go active when commanded.

    While active the plant runs the channel in :attr:`~plant_emulator.model.ChannelMode.DAMPING` whatever
    mode it is commanded (and reports that mode); after ``end_s`` the commanded mode applies again.
    """

    KIND = "spurious_damping"


@dataclass(frozen=True)
class SilentChannel(ChannelFault):
    """The channel's node stops sending on the bus (the plant itself keeps running)."""

    KIND = "silent_channel"


# --------------------------------------------------------------------------- load torques


@dataclass(frozen=True)
class LoadProfile(TimedFault):
    """An external load torque ``M_L`` on the rudder over the window (a base)."""

    def torque_at(self, t_s: float) -> float:
        """Torque [N m] at ``t_s`` (assumes active), opposing positive rudder motion when positive (eq. (6))."""
        raise NotImplementedError


@dataclass(frozen=True)
class ConstantLoad(LoadProfile):
    """External load torque constant over its window (a step when ``start_s > 0``).

    Attributes
    ----------
    torque_Nm : float
        Torque [N m].
    """

    KIND = "constant"
    torque_Nm: float = number(required=True)

    def torque_at(self, t_s: float) -> float:
        return float(self.torque_Nm)


@dataclass(frozen=True)
class SineLoad(LoadProfile):
    """Sinusoidal load torque ``offset + amplitude sin(2 pi f (t - start) + phase)``.

    Attributes
    ----------
    amplitude_Nm : float
        Amplitude [N m].
    frequency_hz : float
        Frequency [Hz], > 0.
    offset_Nm : float
        Constant part [N m].
    phase_rad : float
        Phase at ``start_s`` [rad].
    """

    KIND = "sine"
    amplitude_Nm: float = number(required=True)
    frequency_hz: float = number(required=True, positive=True)
    offset_Nm: float = number(0.0)
    phase_rad: float = number(0.0)

    def torque_at(self, t_s: float) -> float:
        arg = 2.0 * math.pi * self.frequency_hz * (t_s - self.start_s) + self.phase_rad
        return self.offset_Nm + self.amplitude_Nm * math.sin(arg)


@dataclass(frozen=True)
class TableLoad(LoadProfile):
    """Load torque interpolated linearly in a time table (held flat outside it).

    Attributes
    ----------
    times_s : tuple of float
        Strictly increasing absolute times [s] (at least 2).
    torques_Nm : tuple of float
        Torque at each time [N m].
    """

    KIND = "table"
    times_s: tuple[float, ...] = field(metadata={"numbers": True})
    torques_Nm: tuple[float, ...] = field(metadata={"numbers": True})

    def _check_fields(self, kind: str) -> None:
        if len(self.times_s) < 2 or len(self.times_s) != len(self.torques_Nm):
            raise FaultError(
                f"{kind}.times_s and torques_Nm must have the same length >= 2, got "
                f"{len(self.times_s)} and {len(self.torques_Nm)}"
            )
        for i, (t, m) in enumerate(zip(self.times_s, self.torques_Nm, strict=True)):
            _check_number(kind, f"times_s[{i}]", t, None, False)
            _check_number(kind, f"torques_Nm[{i}]", m, None, False)
        if any(b <= a for a, b in zip(self.times_s, self.times_s[1:], strict=False)):
            raise FaultError(f"{kind}.times_s must be strictly increasing, got {self.times_s}")

    def torque_at(self, t_s: float) -> float:
        return float(np.interp(t_s, self.times_s, self.torques_Nm))


LoadTorque = Union[ConstantLoad, SineLoad, TableLoad]  # noqa: UP007 -- used at run time by isinstance


# --------------------------------------------------------------------------- sensor faults


class SensorEffect(enum.Enum):
    """How a sensor fault changes one reading (the sensor model adds them in the faults' order)."""

    OFFSET = "offset"
    """Added to the reading [sensor unit]."""
    VARIANCE = "variance"
    """Added to the noise variance [sensor unit^2]."""
    STUCK = "stuck"
    """The reading repeats the value it had when the fault became active."""


@dataclass(frozen=True)
class SensorFault(TimedFault):
    """A fault on one sensor (a base).

    Attributes
    ----------
    sensor : str
        One of :data:`SENSOR_NAMES` (the first field of every sensor fault).
    channel : int or None
        0-based channel for the per-channel sensors, None for the rudder sensors (the second field).
    """

    sensor: str
    channel: int | None

    def effect(self, t_s: float, true_value: float) -> tuple[SensorEffect, float] | None:
        """What the fault does to a reading of ``true_value`` at ``t_s`` (assumes active; None: nothing now)."""
        raise NotImplementedError

    def _check_fields(self, kind: str) -> None:
        sensor, channel = self.sensor, self.channel
        if sensor not in SENSOR_NAMES:
            raise FaultError(f"{kind}.sensor must be one of {', '.join(SENSOR_NAMES)}; got {sensor!r}")
        if sensor in RUDDER_SENSORS:
            if channel is not None:
                raise FaultError(f"{kind}.channel must be None for the single {sensor} sensor, got {channel!r}")
        else:
            if channel is None:
                raise FaultError(f"{kind}.channel is required for the per-channel {sensor} sensor")
            _check_channel(kind, channel)


@dataclass(frozen=True)
class SensorBias(SensorFault):
    """A constant offset added to one sensor (units of that sensor, SI).

    Attributes
    ----------
    bias : float
        Offset [sensor unit: N, m, Pa, m, rad, rad/s].
    """

    KIND = "sensor_bias"
    bias: float = number(required=True)

    def effect(self, t_s: float, true_value: float) -> tuple[SensorEffect, float] | None:
        return SensorEffect.OFFSET, self.bias


@dataclass(frozen=True)
class SensorDrift(SensorFault):
    """An offset growing linearly from ``start_s``: ``rate (t - start_s)``.

    Attributes
    ----------
    rate_per_s : float
        Drift rate [sensor unit / s].
    """

    KIND = "sensor_drift"
    rate_per_s: float = number(required=True)

    def effect(self, t_s: float, true_value: float) -> tuple[SensorEffect, float] | None:
        return SensorEffect.OFFSET, self.rate_per_s * (t_s - self.start_s)


@dataclass(frozen=True)
class SensorNoise(SensorFault):
    """Extra white Gaussian noise on one sensor (adds in quadrature to the baseline).

    Attributes
    ----------
    std : float
        Standard deviation [sensor unit], >= 0.
    """

    KIND = "sensor_noise"
    std: float = number(required=True, minimum=0.0)

    def effect(self, t_s: float, true_value: float) -> tuple[SensorEffect, float] | None:
        return SensorEffect.VARIANCE, self.std**2


@dataclass(frozen=True)
class SensorStuck(SensorFault):
    """The sensor output freezes at the first value it gives at or after ``start_s``."""

    KIND = "sensor_stuck"

    def effect(self, t_s: float, true_value: float) -> tuple[SensorEffect, float] | None:
        return SensorEffect.STUCK, 0.0


@dataclass(frozen=True)
class SensorGain(SensorFault):
    """A scale-factor error: the sensor reads ``gain`` times the true value (plus its baseline errors).

    Attributes
    ----------
    gain : float
        Scale factor (1: healthy; 0: the sensor reads only its offsets and noise).
    """

    KIND = "sensor_gain"
    gain: float = number(required=True)

    def effect(self, t_s: float, true_value: float) -> tuple[SensorEffect, float] | None:
        return SensorEffect.OFFSET, (self.gain - 1.0) * true_value


#: Time [s] within which a reading counts as on a spike's edge (readings fall on whole ticks of the run).
_EDGE_S = 1e-9


@dataclass(frozen=True)
class SensorSpike(SensorFault):
    """Spikes: ``amplitude`` added for ``width_s``, once at ``start_s`` or every ``period_s`` from it.

    Repeated spikes with ``period_s`` equal to a monitor's confirmation window (its count of
    consecutive bad checks times the check's period), and ``width_s`` one tick shorter, probe whether
    the monitor's counter resets between spikes.

    Attributes
    ----------
    amplitude : float
        Spike height [sensor unit].
    width_s : float
        Spike length [s], > 0 (a reading at ``t`` is in the spike when ``t - spike start < width_s``).
    period_s : float or None
        Spike repetition period [s], > ``width_s``; None: a single spike.
    """

    KIND = "sensor_spike"
    amplitude: float = number(required=True)
    width_s: float = number(1e-3, positive=True)
    period_s: float | None = number(None, positive=True)

    def _check_fields(self, kind: str) -> None:
        super()._check_fields(kind)
        if self.period_s is not None and not self.period_s > self.width_s:
            raise FaultError(f"{kind}.period_s must be > width_s ({self.width_s} s), got {self.period_s}")

    def in_spike(self, t_s: float) -> bool:
        """True when a reading at ``t_s`` (active) falls inside a spike."""
        since = t_s - self.start_s
        if self.period_s is not None:
            since -= self.period_s * math.floor((since + _EDGE_S) / self.period_s)
        return since < self.width_s - _EDGE_S

    def effect(self, t_s: float, true_value: float) -> tuple[SensorEffect, float] | None:
        return (SensorEffect.OFFSET, self.amplitude) if self.in_spike(t_s) else None


PlantFault = Union[  # noqa: UP007 -- its members are read at run time (FAULT_TYPES)
    ValveNullBias,
    HardOver,
    OscillatoryFailure,
    ValveJam,
    SupplyPressureLoss,
    SpuriousDamping,
    SilentChannel,
]
"""A fault of the plant or of a channel's node."""
SensorFaultType = Union[  # noqa: UP007 -- its members are read at run time (FAULT_TYPES)
    SensorBias,
    SensorDrift,
    SensorNoise,
    SensorStuck,
    SensorGain,
    SensorSpike,
]
"""A fault of one sensor."""
Fault = Union[PlantFault, LoadTorque, SensorFaultType]  # noqa: UP007
"""Anything a :class:`FaultSet` holds."""
FAULT_TYPES: tuple[type[TimedFault], ...] = get_args(PlantFault) + get_args(SensorFaultType)
"""The fault types of a scenario's ``[[fault]]`` tables, by their ``KIND``."""
LOAD_TYPES: tuple[type[LoadProfile], ...] = get_args(LoadTorque)
"""The load types of a scenario's ``[[load]]`` tables."""


_ALL_TYPES = FAULT_TYPES + LOAD_TYPES


# --------------------------------------------------------------------------- the set


@dataclass(frozen=True)
class PlantFaultInputs:
    """What the faults impose on the plant over the next step.

    Attributes
    ----------
    null_bias_A : ndarray, shape (3,)
        Current added to the commanded one per channel [A] (null bias, hard-over, oscillation).
    jammed : tuple of bool
        Spool frozen, per channel.
    damped : tuple of bool
        Channel held in damping whatever its commanded mode (spurious damping), per channel.
    supply_pressure_Pa : ndarray, shape (3,)
        Supply pressure per channel [Pa].
    load_torque_Nm : float
        External load torque ``M_L`` [N m] (sum of the active load profiles).
    """

    null_bias_A: FloatArray
    jammed: tuple[bool, ...]
    supply_pressure_Pa: FloatArray
    load_torque_Nm: float
    damped: tuple[bool, ...] = (False,) * N_CHANNELS


@dataclass(frozen=True)
class FaultSet:
    """An immutable collection of faults and load profiles.

    Build a new set to change faults at run time (``plant.faults = plant.faults.with_fault(f)``).

    Attributes
    ----------
    faults : tuple of Fault
        The faults, in any order; effects of the same kind add up
        (several null biases add, several loads add; for pressure losses the
        lowest pressure wins).
    """

    faults: tuple[Fault, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        faults = tuple(self.faults)
        for f in faults:
            if not isinstance(f, _ALL_TYPES):
                raise FaultError(f"FaultSet accepts fault objects only, got {type(f).__name__}: {f!r}")
        object.__setattr__(self, "faults", faults)

    @classmethod
    def of(cls, *faults: Fault) -> FaultSet:
        """A set of the given faults."""
        return cls(tuple(faults))

    def __iter__(self) -> Iterator[Fault]:
        return iter(self.faults)

    def __len__(self) -> int:
        return len(self.faults)

    def with_fault(self, *faults: Fault) -> FaultSet:
        """A copy with ``faults`` added."""
        return FaultSet(self.faults + tuple(faults))

    def without(self, predicate_types: Iterable[type]) -> FaultSet:
        """A copy without the faults of the given types."""
        types = tuple(predicate_types)
        return FaultSet(tuple(f for f in self.faults if not isinstance(f, types)))

    @property
    def loads(self) -> tuple[LoadTorque, ...]:
        """The load torque profiles in the set."""
        return tuple(f for f in self.faults if isinstance(f, LoadProfile))

    @property
    def has_plant_faults(self) -> bool:
        """True when any fault acts on the plant (not only sensors / bus)."""
        return any(not isinstance(f, (SensorFault, SilentChannel)) for f in self.faults)

    def load_torque_Nm(self, t_s: float) -> float:
        """External load torque ``M_L`` [N m] at ``t_s`` (0 without loads)."""
        total = 0.0
        for f in self.faults:
            if isinstance(f, LoadProfile) and f.is_active(t_s):
                total += f.torque_at(t_s)
        return total

    def plant_inputs(self, t_s: float, nominal_supply_Pa: FloatArray) -> PlantFaultInputs:
        """The plant-side effect of the faults at ``t_s``.

        Parameters
        ----------
        t_s : float
            Time [s].
        nominal_supply_Pa : ndarray, shape (3,)
            Nominal supply pressure per channel [Pa].

        Returns
        -------
        PlantFaultInputs
        """
        bias = np.zeros(N_CHANNELS)
        jammed = [False] * N_CHANNELS
        damped = [False] * N_CHANNELS
        supply = np.array(nominal_supply_Pa, dtype=float)
        torque = 0.0
        for f in self.faults:
            if not f.is_active(t_s):
                continue
            if isinstance(f, ValveJam):
                jammed[f.channel] = True
            elif isinstance(f, SpuriousDamping):
                damped[f.channel] = True
            elif isinstance(f, SupplyPressureLoss):
                p = f.pressure_Pa(t_s, float(nominal_supply_Pa[f.channel]))
                supply[f.channel] = min(supply[f.channel], p)
            elif isinstance(f, LoadProfile):
                torque += f.torque_at(t_s)
            if isinstance(f, ChannelFault):
                bias[f.channel] += f.null_bias_A(t_s)
        return PlantFaultInputs(bias, tuple(jammed), supply, torque, tuple(damped))

    def silent_channels(self, t_s: float) -> frozenset[int]:
        """0-based channels whose bus node is silent at ``t_s``."""
        return frozenset(f.channel for f in self.faults if isinstance(f, SilentChannel) and f.is_active(t_s))

    def sensor_faults(self, t_s: float) -> tuple[SensorFault, ...]:
        """Sensor faults active at ``t_s``."""
        return tuple(f for f in self.faults if isinstance(f, SensorFault) and f.is_active(t_s))

    @property
    def all_sensor_faults(self) -> tuple[SensorFault, ...]:
        """Every sensor fault in the set, active or not."""
        return tuple(f for f in self.faults if isinstance(f, SensorFault))
