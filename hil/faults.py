"""What a scenario does to the rig: faults, load torques and sensor imperfections.

These are the scenario's description (:mod:`hil.scenario` reads them from its files), below
both nodes: the plant emulator and the offline loop play them; the controller only loads
them with the scenario, without importing the plant.

Every fault is a small frozen dataclass with a start time ``start_s`` and an
optional end time ``end_s`` (``None``: until the end of the run); it is active
for ``start_s <= t < end_s``.  A :class:`FaultSet` holds any number of them and
answers the questions the plant, the sensor model and the CAN node ask at time
``t``:

* :meth:`FaultSet.plant_inputs` -- servo-valve null bias currents, jammed
  spools, supply pressures and the external load torque (read by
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

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, fields
from typing import Union

import numpy as np
import numpy.typing as npt

from hil.params import N_CHANNELS

FloatArray = npt.NDArray[np.float64]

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


def _check_window(kind: str, start_s: float, end_s: float | None) -> None:
    if not (isinstance(start_s, (int, float)) and math.isfinite(start_s) and start_s >= 0.0):
        raise FaultError(f"{kind}.start_s must be a finite number >= 0 s, got {start_s!r}")
    if end_s is not None and not (isinstance(end_s, (int, float)) and end_s > start_s):
        raise FaultError(f"{kind}.end_s must be > start_s ({start_s} s), got {end_s!r}")


def _check_channel(kind: str, channel: int) -> None:
    if isinstance(channel, bool) or not isinstance(channel, int) or not 0 <= channel < N_CHANNELS:
        raise FaultError(f"{kind}.channel must be an int in 0..{N_CHANNELS - 1} (0-based), got {channel!r}")


def _check_finite(kind: str, name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise FaultError(f"{kind}.{name} must be a finite number, got {value!r}")


class _TimedFault:
    """The activity window every fault has, and its checks (a base; not a fault by itself).

    The window fields ``start_s: float = 0.0`` and ``end_s: float | None = None`` are declared last
    in each fault type, not here: a dataclass puts base fields first, and the scenario reader builds
    faults positionally with the window last; so this base is a plain class (a dataclass base would
    own the fields).  The dataclass bases below it (:class:`_ChannelFault`, :class:`_SensorFault`)
    add the leading target fields.  It checks the window after the type's own fields
    (:meth:`_check_fields`, which calls its base's first) and answers :meth:`is_active`.
    """

    start_s: float
    end_s: float | None

    def __post_init__(self) -> None:
        self._check_fields(type(self).__name__)
        _check_window(type(self).__name__, self.start_s, self.end_s)

    def _check_fields(self, kind: str) -> None:
        """Check the subclass's own fields (``kind`` names the fault type in the error)."""

    def is_active(self, t_s: float) -> bool:
        """True when ``start_s <= t_s < end_s`` (``end_s`` None: open-ended)."""
        return self.start_s <= t_s and (self.end_s is None or t_s < self.end_s)


# --------------------------------------------------------------------------- plant faults


@dataclass(frozen=True)
class _ChannelFault(_TimedFault):
    """A fault on one channel (a base): ``channel`` is the first field of each."""

    channel: int

    def _check_fields(self, kind: str) -> None:
        _check_channel(kind, self.channel)


@dataclass(frozen=True)
class ValveNullBias(_ChannelFault):
    """Servo-valve null bias: a current offset added to the commanded current.

    Attributes
    ----------
    channel : int
        0-based channel.
    current_A : float
        Offset ``i_null`` [A] in ``tau dxv/dt = -xv + k (i + i_null)``.
    start_s, end_s : float, float or None
        Activity window [s].
    """

    current_A: float
    start_s: float = 0.0
    end_s: float | None = None

    def _check_fields(self, kind: str) -> None:
        super()._check_fields(kind)
        _check_finite(kind, "current_A", self.current_A)


@dataclass(frozen=True)
class ValveJam(_ChannelFault):
    """Servo-valve spool jammed: frozen at its position at ``start_s``.

    While active the spool ignores the current (``dxv/dt = 0``); the orifice
    keeps passing the flow the frozen opening gives.  After ``end_s`` the spool
    moves again from where it stuck.

    Attributes
    ----------
    channel : int
        0-based channel.
    start_s, end_s : float, float or None
        Activity window [s].
    """

    start_s: float = 0.0
    end_s: float | None = None


@dataclass(frozen=True)
class SupplyPressureLoss(_ChannelFault):
    """Loss of supply pressure on one channel.

    ``P_s`` ramps linearly from the nominal value (``ChannelParameters.supply_pressure``)
    at ``start_s`` to ``final_pressure_Pa`` at ``start_s + ramp_s`` and stays
    there until ``end_s`` (then it is nominal again).

    Attributes
    ----------
    channel : int
        0-based channel.
    final_pressure_Pa : float
        Supply pressure reached at the end of the ramp [Pa], >= 0.
    ramp_s : float
        Ramp duration [s], >= 0 (0: a step).
    start_s, end_s : float, float or None
        Activity window [s].
    """

    final_pressure_Pa: float = 0.0
    ramp_s: float = 0.05
    start_s: float = 0.0
    end_s: float | None = None

    def _check_fields(self, kind: str) -> None:
        super()._check_fields(kind)
        _check_finite(kind, "final_pressure_Pa", self.final_pressure_Pa)
        _check_finite(kind, "ramp_s", self.ramp_s)
        if self.final_pressure_Pa < 0.0:
            raise FaultError(f"{kind}.final_pressure_Pa must be >= 0 Pa, got {self.final_pressure_Pa}")
        if self.ramp_s < 0.0:
            raise FaultError(f"{kind}.ramp_s must be >= 0 s, got {self.ramp_s}")

    def pressure_Pa(self, t_s: float, nominal_Pa: float) -> float:
        """Supply pressure [Pa] at ``t_s`` given the nominal one (assumes active)."""
        fraction = 1.0 if self.ramp_s == 0.0 else min(1.0, max(0.0, (t_s - self.start_s) / self.ramp_s))
        return nominal_Pa + (self.final_pressure_Pa - nominal_Pa) * fraction


@dataclass(frozen=True)
class SilentChannel(_ChannelFault):
    """The channel's node stops sending on the bus (the plant itself keeps running).

    Attributes
    ----------
    channel : int
        0-based channel.
    start_s, end_s : float, float or None
        Activity window [s].
    """

    start_s: float = 0.0
    end_s: float | None = None


# --------------------------------------------------------------------------- load torques


@dataclass(frozen=True)
class ConstantLoad(_TimedFault):
    """External load torque ``M_L`` constant over its window (a step when ``start_s > 0``).

    Attributes
    ----------
    torque_Nm : float
        Torque [N m], opposing positive rudder motion when positive (eq. (6)).
    start_s, end_s : float, float or None
        Activity window [s].
    """

    torque_Nm: float
    start_s: float = 0.0
    end_s: float | None = None

    def _check_fields(self, kind: str) -> None:
        _check_finite(kind, "torque_Nm", self.torque_Nm)

    def torque_at(self, t_s: float) -> float:
        """Torque [N m] at ``t_s`` (assumes active)."""
        return float(self.torque_Nm)


@dataclass(frozen=True)
class SineLoad(_TimedFault):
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
    start_s, end_s : float, float or None
        Activity window [s].
    """

    amplitude_Nm: float
    frequency_hz: float
    offset_Nm: float = 0.0
    phase_rad: float = 0.0
    start_s: float = 0.0
    end_s: float | None = None

    def _check_fields(self, kind: str) -> None:
        for name in ("amplitude_Nm", "frequency_hz", "offset_Nm", "phase_rad"):
            _check_finite(kind, name, getattr(self, name))
        if self.frequency_hz <= 0.0:
            raise FaultError(f"{kind}.frequency_hz must be > 0 Hz, got {self.frequency_hz}")

    def torque_at(self, t_s: float) -> float:
        """Torque [N m] at ``t_s`` (assumes active)."""
        arg = 2.0 * math.pi * self.frequency_hz * (t_s - self.start_s) + self.phase_rad
        return self.offset_Nm + self.amplitude_Nm * math.sin(arg)


@dataclass(frozen=True)
class TableLoad(_TimedFault):
    """Load torque interpolated linearly in a time table (held flat outside it).

    Attributes
    ----------
    times_s : tuple of float
        Strictly increasing absolute times [s] (at least 2).
    torques_Nm : tuple of float
        Torque at each time [N m].
    start_s, end_s : float, float or None
        Activity window [s].
    """

    times_s: tuple[float, ...]
    torques_Nm: tuple[float, ...]
    start_s: float = 0.0
    end_s: float | None = None

    def _check_fields(self, kind: str) -> None:
        if len(self.times_s) < 2 or len(self.times_s) != len(self.torques_Nm):
            raise FaultError(
                f"{kind}.times_s and torques_Nm must have the same length >= 2, got "
                f"{len(self.times_s)} and {len(self.torques_Nm)}"
            )
        for i, (t, m) in enumerate(zip(self.times_s, self.torques_Nm, strict=True)):
            _check_finite(kind, f"times_s[{i}]", t)
            _check_finite(kind, f"torques_Nm[{i}]", m)
        if any(b <= a for a, b in zip(self.times_s, self.times_s[1:], strict=False)):
            raise FaultError(f"{kind}.times_s must be strictly increasing, got {self.times_s}")

    def torque_at(self, t_s: float) -> float:
        """Torque [N m] at ``t_s`` (assumes active)."""
        return float(np.interp(t_s, self.times_s, self.torques_Nm))


LoadTorque = Union[ConstantLoad, SineLoad, TableLoad]  # noqa: UP007 -- used at run time by isinstance


# --------------------------------------------------------------------------- sensor faults


@dataclass(frozen=True)
class _SensorFault(_TimedFault):
    """A fault on one sensor (a base): ``sensor`` and ``channel`` are the first fields of each."""

    sensor: str
    channel: int | None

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
class SensorBias(_SensorFault):
    """A constant offset added to one sensor (units of that sensor, SI).

    Attributes
    ----------
    sensor : str
        One of :data:`SENSOR_NAMES`.
    channel : int or None
        0-based channel for per-channel sensors, None for the rudder sensors.
    bias : float
        Offset [sensor unit: N, m, Pa, m, rad, rad/s].
    start_s, end_s : float, float or None
        Activity window [s].
    """

    bias: float
    start_s: float = 0.0
    end_s: float | None = None

    def _check_fields(self, kind: str) -> None:
        super()._check_fields(kind)
        _check_finite(kind, "bias", self.bias)


@dataclass(frozen=True)
class SensorDrift(_SensorFault):
    """An offset growing linearly from ``start_s``: ``rate (t - start_s)``.

    Attributes
    ----------
    sensor : str
        One of :data:`SENSOR_NAMES`.
    channel : int or None
        0-based channel, None for the rudder sensors.
    rate_per_s : float
        Drift rate [sensor unit / s].
    start_s, end_s : float, float or None
        Activity window [s].
    """

    rate_per_s: float
    start_s: float = 0.0
    end_s: float | None = None

    def _check_fields(self, kind: str) -> None:
        super()._check_fields(kind)
        _check_finite(kind, "rate_per_s", self.rate_per_s)


@dataclass(frozen=True)
class SensorNoise(_SensorFault):
    """Extra white Gaussian noise on one sensor (adds in quadrature to the baseline).

    Attributes
    ----------
    sensor : str
        One of :data:`SENSOR_NAMES`.
    channel : int or None
        0-based channel, None for the rudder sensors.
    std : float
        Standard deviation [sensor unit], >= 0.
    start_s, end_s : float, float or None
        Activity window [s].
    """

    std: float
    start_s: float = 0.0
    end_s: float | None = None

    def _check_fields(self, kind: str) -> None:
        super()._check_fields(kind)
        _check_finite(kind, "std", self.std)
        if self.std < 0.0:
            raise FaultError(f"{kind}.std must be >= 0, got {self.std}")


@dataclass(frozen=True)
class SensorStuck(_SensorFault):
    """The sensor output freezes at the first value it gives at or after ``start_s``.

    Attributes
    ----------
    sensor : str
        One of :data:`SENSOR_NAMES`.
    channel : int or None
        0-based channel, None for the rudder sensors.
    start_s, end_s : float, float or None
        Activity window [s].
    """

    start_s: float = 0.0
    end_s: float | None = None


SensorFault = Union[SensorBias, SensorDrift, SensorNoise, SensorStuck]  # noqa: UP007
Fault = Union[  # noqa: UP007
    ValveNullBias,
    ValveJam,
    SupplyPressureLoss,
    SilentChannel,
    ConstantLoad,
    SineLoad,
    TableLoad,
    SensorBias,
    SensorDrift,
    SensorNoise,
    SensorStuck,
]
_FAULT_TYPES = (
    ValveNullBias,
    ValveJam,
    SupplyPressureLoss,
    SilentChannel,
    ConstantLoad,
    SineLoad,
    TableLoad,
    SensorBias,
    SensorDrift,
    SensorNoise,
    SensorStuck,
)
_LOAD_TYPES = (ConstantLoad, SineLoad, TableLoad)
_SENSOR_FAULT_TYPES = (SensorBias, SensorDrift, SensorNoise, SensorStuck)


# --------------------------------------------------------------------------- the set


@dataclass(frozen=True)
class PlantFaultInputs:
    """What the faults impose on the plant over the next step.

    Attributes
    ----------
    null_bias_A : ndarray, shape (3,)
        Servo-valve null bias current per channel [A].
    jammed : tuple of bool
        Spool frozen, per channel.
    supply_pressure_Pa : ndarray, shape (3,)
        Supply pressure per channel [Pa].
    load_torque_Nm : float
        External load torque ``M_L`` [N m] (sum of the active load profiles).
    """

    null_bias_A: FloatArray
    jammed: tuple[bool, ...]
    supply_pressure_Pa: FloatArray
    load_torque_Nm: float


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
            if not isinstance(f, _FAULT_TYPES):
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
        return tuple(f for f in self.faults if isinstance(f, _LOAD_TYPES))

    @property
    def has_plant_faults(self) -> bool:
        """True when any fault acts on the plant (not only sensors / bus)."""
        return any(not isinstance(f, (*_SENSOR_FAULT_TYPES, SilentChannel)) for f in self.faults)

    def load_torque_Nm(self, t_s: float) -> float:
        """External load torque ``M_L`` [N m] at ``t_s`` (0 without loads)."""
        total = 0.0
        for f in self.faults:
            if isinstance(f, _LOAD_TYPES) and f.is_active(t_s):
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
        supply = np.array(nominal_supply_Pa, dtype=float)
        torque = 0.0
        for f in self.faults:
            if not f.is_active(t_s):
                continue
            if isinstance(f, ValveNullBias):
                bias[f.channel] += f.current_A
            elif isinstance(f, ValveJam):
                jammed[f.channel] = True
            elif isinstance(f, SupplyPressureLoss):
                p = f.pressure_Pa(t_s, float(nominal_supply_Pa[f.channel]))
                supply[f.channel] = min(supply[f.channel], p)
            elif isinstance(f, _LOAD_TYPES):
                torque += f.torque_at(t_s)
        return PlantFaultInputs(bias, tuple(jammed), supply, torque)

    def silent_channels(self, t_s: float) -> frozenset[int]:
        """0-based channels whose bus node is silent at ``t_s``."""
        return frozenset(f.channel for f in self.faults if isinstance(f, SilentChannel) and f.is_active(t_s))

    def sensor_faults(self, t_s: float) -> tuple[SensorFault, ...]:
        """Sensor faults active at ``t_s``."""
        return tuple(f for f in self.faults if isinstance(f, _SENSOR_FAULT_TYPES) and f.is_active(t_s))

    @property
    def all_sensor_faults(self) -> tuple[SensorFault, ...]:
        """Every sensor fault in the set, active or not."""
        return tuple(f for f in self.faults if isinstance(f, _SENSOR_FAULT_TYPES))
