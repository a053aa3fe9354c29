"""Sensor model: what the rig's transducers report about a :class:`~plant_emulator.model.PlantState`.

Per channel: attachment force, piston position, load pressure, spool position;
on the rudder: angle and rate.  Each sensor adds ``bias + drift t + noise``
(baseline from :class:`hil.faults.SensorConfig`) plus whatever sensor faults of a
:class:`~hil.faults.FaultSet` are active; a stuck sensor repeats the
value it gave when it stuck.  Noise comes from a seeded ``numpy`` generator
(one draw of 14 normals per call, whatever the settings, so a run is
reproducible from its seed).  No quantisation here: the CAN codec quantises.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from hil.faults import SensorConfig as SensorConfig  # the scenario's sensor settings, re-exported
from hil.faults import SensorConfigError as SensorConfigError
from hil.faults import SensorSpec as SensorSpec
from hil.params import N_CHANNELS, RigParameters

from .faults import (
    CHANNEL_SENSORS,
    RUDDER_SENSORS,
    SENSOR_NAMES,
    FaultSet,
    SensorBias,
    SensorDrift,
    SensorNoise,
    SensorStuck,
)
from .model import PlantState

FloatArray = npt.NDArray[np.float64]

# Index of each sensor in the flat 14-vector [force(3), position(3), pressure(3), spool(3), angle, rate].
_OFFSET = {"force": 0, "position": 3, "pressure": 6, "spool": 9, "rudder_angle": 12, "rudder_rate": 13}
N_SENSORS = 4 * N_CHANNELS + 2


@dataclass(frozen=True)
class Measurement:
    """One reading of every sensor (SI).

    Attributes
    ----------
    t_s : float
        Time of the reading [s].
    force_N, position_m, pressure_Pa, spool_m : ndarray, shape (3,)
        Per-channel readings.
    rudder_angle_rad, rudder_rate_rad_s : float
        Rudder readings.
    """

    t_s: float
    force_N: FloatArray
    position_m: FloatArray
    pressure_Pa: FloatArray
    spool_m: FloatArray
    rudder_angle_rad: float
    rudder_rate_rad_s: float


def _index(sensor: str, channel: int | None) -> int:
    return _OFFSET[sensor] + (channel if channel is not None and sensor in CHANNEL_SENSORS else 0)


class SensorModel:
    """Turns plant states into sensor readings.

    Parameters
    ----------
    params : RigParameters
        The rig (kept for sensors that need it; the readings are of the state).
    config : SensorConfig
        Baseline bias / drift / noise per sensor kind.
    seed : int
        Seed of the noise generator.
    faults : FaultSet or None
        Sensor faults (other faults in the set are ignored here); replace
        ``model.faults`` at run time.
    """

    def __init__(self, params: RigParameters, config: SensorConfig, seed: int, *, faults: FaultSet | None = None):
        self.params = params
        self.config = config
        self.faults = faults if faults is not None else FaultSet()
        self._rng = np.random.default_rng(seed)
        self._bias = np.zeros(N_SENSORS)
        self._drift = np.zeros(N_SENSORS)
        self._std = np.zeros(N_SENSORS)
        for sensor in SENSOR_NAMES:
            spec = config.spec(sensor)
            width = N_CHANNELS if sensor in CHANNEL_SENSORS else 1
            span = slice(_OFFSET[sensor], _OFFSET[sensor] + width)
            self._bias[span] = spec.bias
            self._drift[span] = spec.drift_per_s
            self._std[span] = spec.noise_std
        self._stuck: dict[int, float] = {}
        # The per-sensor constants as Python floats, computed once with numpy (the same bits).
        self._bias_list: list[float] = self._bias.tolist()
        self._drift_list: list[float] = self._drift.tolist()
        self._variance_list: list[float] = (self._std**2).tolist()
        self._sigma_list: list[float] = np.sqrt(self._std**2).tolist()

    def measure(self, state: PlantState, t_s: float) -> Measurement:
        """Read every sensor at time ``t_s`` [s].

        Per sensor ``reading = (true + (bias + drift t)) + sqrt(variance) noise``, in
        Python floats (the same IEEE operations as the elementwise numpy expression, so the
        same bits; a handful of numpy calls per reading instead of a few dozen).
        """
        true: list[float] = (
            state.force_N.tolist() + state.position_m.tolist() + state.load_pressure_Pa.tolist()
            + state.spool_m.tolist()
        )
        true += (float(state.theta_rad), float(state.theta_dot_rad_s))
        noise: list[float] = self._rng.standard_normal(N_SENSORS).tolist()
        offset = [b + d * t_s for b, d in zip(self._bias_list, self._drift_list, strict=True)]
        sigma = self._sigma_list
        variance: list[float] | None = None
        stuck_now: set[int] = set()
        for f in self.faults.sensor_faults(t_s):
            i = _index(f.sensor, f.channel)
            if isinstance(f, SensorBias):
                offset[i] += f.bias
            elif isinstance(f, SensorDrift):
                offset[i] += f.rate_per_s * (t_s - f.start_s)
            elif isinstance(f, SensorNoise):
                if variance is None:
                    variance = list(self._variance_list)
                variance[i] += f.std**2
            elif isinstance(f, SensorStuck):
                stuck_now.add(i)
        if variance is not None:
            sigma = [math.sqrt(v) for v in variance]
        reading = [x + o + s * n for x, o, s, n in zip(true, offset, sigma, noise, strict=True)]
        for i in list(self._stuck):
            if i not in stuck_now:
                del self._stuck[i]  # fault over: the sensor reads again
        for i in stuck_now:
            if i not in self._stuck:
                self._stuck[i] = float(reading[i])
            reading[i] = self._stuck[i]
        return Measurement(
            t_s=float(t_s),
            force_N=np.array(reading[0:3]),
            position_m=np.array(reading[3:6]),
            pressure_Pa=np.array(reading[6:9]),
            spool_m=np.array(reading[9:12]),
            rudder_angle_rad=reading[12],
            rudder_rate_rad_s=reading[13],
        )


__all__ = [
    "CHANNEL_SENSORS",
    "RUDDER_SENSORS",
    "SENSOR_NAMES",
    "Measurement",
    "SensorConfig",
    "SensorConfigError",
    "SensorModel",
    "SensorSpec",
]
