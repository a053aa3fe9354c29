"""Sensor model: what the rig's transducers report about a :class:`~plant_emulator.model.PlantState`.

Per channel: attachment force, piston position, load pressure, spool position;
on the rudder: angle and rate.  Each sensor adds ``bias + drift t + noise``
(baseline from :class:`hil.faults.SensorConfig`) plus whatever sensor faults of a
:class:`~hil.faults.FaultSet` are active, each as its :meth:`~hil.faults.SensorFault.effect`
says (an offset -- bias, drift, spike, gain error --, extra noise variance, or stuck); a stuck
sensor repeats the value it gave when it stuck.  Noise comes from a seeded ``numpy`` generator
(one draw of 14 normals per call, whatever the settings, so a run is
reproducible from its seed).  No quantisation here: the CAN codec quantises.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hil.arrays import FloatArray
from hil.faults import SensorConfig as SensorConfig  # the scenario's sensor settings, re-exported
from hil.faults import SensorConfigError as SensorConfigError
from hil.faults import SensorSpec as SensorSpec
from hil.params import N_CHANNELS, POSITION, THETA, RigParameters

from .faults import CHANNEL_SENSORS, RUDDER_SENSORS, SENSOR_NAMES, FaultSet, SensorEffect
from .kernels import (
    FAULT_OFFSET,
    FAULT_VARIANCE,
    SENSOR_NOISE,
    SENSOR_ROWS,
    SENSOR_STUCK,
    SENSOR_STUCK_VALUE,
    STUCK_HOLD,
    STUCK_NO,
    STUCK_NOW,
    ensure_compiled,
    sensor_readings,
)
from .model import PlantState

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


def true_value(state: PlantState, index: int) -> float:
    """The true value of sensor ``index`` of the flat 14-vector in ``state`` (SI)."""
    if index < 12:
        per_channel = (state.force_N, state.position_m, state.load_pressure_Pa, state.spool_m)[index // 3]
        return float(per_channel[index % 3])
    return float(state.theta_rad if index == 12 else state.theta_dot_rad_s)


def true_values(z: FloatArray, stiffness_N_m: FloatArray, lever_m: float) -> FloatArray:
    """The 14 true values of the sensors (flat order) of state vector ``z``, forces as
    :class:`~plant_emulator.model.PlantState` computes them (the same bits)."""
    force = stiffness_N_m * (z[POSITION] - lever_m * z[THETA])
    true: FloatArray = np.concatenate([force, z[2:5], z[8:11], z[11:14], z[0:2]])
    return true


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
        ensure_compiled()  # now, not in the first reading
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
        # rows bias, drift, variance, sigma (SPEC_* of plant_emulator.kernels), then the rows of a node's
        # sample (a tick's noise draws, stuck state and value: SENSOR_*), one kernel argument
        self._sensor = np.zeros((SENSOR_ROWS, N_SENSORS))
        self._spec = self._sensor[:4]
        self._spec[:] = np.stack([self._bias, self._drift, self._std**2, np.sqrt(self._std**2)])
        self._noise_row = SENSOR_ROWS  # the next reading's row of the noise block: drawn when it is past the end
        self.capturing = False
        """A sensor stuck in this tick's :meth:`prepare_sample`: call :meth:`after_sample` after the kernel."""
        # active sensor faults of one reading, in order, for the kernel: (kind, sensor index), value
        self._fault_ids = np.zeros((2, 8), dtype=np.int64)
        self._fault_value = np.zeros(8)

    def measure(self, state: PlantState, t_s: float) -> Measurement:
        """Read every sensor at time ``t_s`` [s].

        Per sensor ``reading = (true + ((bias + drift t) + fault offsets in order)) + sqrt(variance) noise``,
        computed by :func:`plant_emulator.kernels.sensor_readings` (the same IEEE operations in
        the same order as the numpy reference :func:`plant_emulator.reference.measure`, so the same
        bits); a stuck sensor then repeats the value it gave when it stuck.
        """
        t_s = float(t_s)
        noise = self.next_noise()
        n_faults, stuck_now = self._gather_faults(t_s, lambda i: true_value(state, i))
        ids, values = self._fault_ids, self._fault_value
        reading = np.empty(N_SENSORS)
        sensor_readings(
            state.force_N,
            state.position_m,
            state.load_pressure_Pa,
            state.spool_m,
            float(state.theta_rad),
            float(state.theta_dot_rad_s),
            t_s,
            self._spec,
            noise,
            ids,
            values,
            n_faults,
            reading,
        )
        if self._stuck or stuck_now:
            for i in list(self._stuck):
                if i not in stuck_now:
                    del self._stuck[i]  # fault over: the sensor reads again
            for i in stuck_now:
                if i not in self._stuck:
                    self._stuck[i] = float(reading[i])
                reading[i] = self._stuck[i]
        return Measurement(
            t_s=t_s,
            force_N=reading[0:3],
            position_m=reading[3:6],
            pressure_Pa=reading[6:9],
            spool_m=reading[9:12],
            rudder_angle_rad=float(reading[12]),
            rudder_rate_rad_s=float(reading[13]),
        )

    def _gather_faults(self, t_s: float, true_of: Callable[[int], float]) -> tuple[int, set[int]]:
        """The sensor faults active at ``t_s``, in order, into the kernel's fault arrays (their number) and
        the stuck sensors; ``true_of(i)`` is the true value of sensor ``i``."""
        stuck_now: set[int] = set()
        n_faults = 0
        active = self.faults.sensor_faults(t_s) if self.faults.faults else ()
        if len(active) > len(self._fault_value):
            self._fault_ids = np.zeros((2, 2 * len(active)), dtype=np.int64)
            self._fault_value = np.zeros(2 * len(active))
        ids, values = self._fault_ids, self._fault_value
        for f in active:
            i = _index(f.sensor, f.channel)
            effect = f.effect(t_s, true_of(i))
            if effect is None:
                continue
            what, value = effect
            if what is SensorEffect.STUCK:
                stuck_now.add(i)
                continue
            kind = FAULT_OFFSET if what is SensorEffect.OFFSET else FAULT_VARIANCE
            ids[0, n_faults], ids[1, n_faults], values[n_faults] = kind, i, value
            n_faults += 1
        return n_faults, stuck_now

    def quiet_noise_row(self, t_s: float) -> int:
        """For a reading at ``t_s`` [s] on which no sensor fault acts and no sensor is stuck: the row of its
        noise draws (taken, as :meth:`prepare_sample` takes it). -1, nothing taken, if a fault acts: the
        reading then needs the true values before the kernel (:meth:`prepare_sample`)."""
        if self._stuck:
            return -1
        faults = self.faults
        if faults.faults:
            if faults is not self._faults_seen:  # a new set: does it hold sensor faults at all?
                self._faults_seen, self._sensor_faults = faults, bool(faults.all_sensor_faults)
            if self._sensor_faults and faults.sensor_faults(t_s):
                return -1
        row = self._noise_row
        if row >= SENSOR_ROWS:
            return self._take_noise_row()
        self._noise_row = row + 1
        return row

    _faults_seen: FaultSet | None = None
    _sensor_faults = False

    def _take_noise_row(self) -> int:
        """The row of the noise block holding the next reading's 14 draws (the block is drawn again in one
        call when used up: the generator's numbers are the same as 14 at a time)."""
        row = self._noise_row
        if row >= SENSOR_ROWS:
            self._rng.standard_normal(out=self._sensor[SENSOR_NOISE:])
            row = SENSOR_NOISE
        self._noise_row = row + 1
        return row

    def next_noise(self) -> FloatArray:
        """The next reading's 14 standard normal draws (a copy): every reading takes 14, whatever the
        settings, so a run is reproducible from its seed."""
        noise: FloatArray = self._sensor[self._take_noise_row()].copy()
        return noise

    def prepare_sample(self, t_s: float, true_of: Callable[[], FloatArray]) -> tuple[int, int]:
        """Before a node's :func:`~plant_emulator.kernels.emulator_sample` at ``t_s`` [s]: the active faults
        into the fault arrays, the stuck state of each sensor into its rows.

        Returns the number of faults and the row of this reading's noise draws (the draws :meth:`measure`
        would make). ``true_of()`` gives the 14 true values (:func:`true_values`); it is called only while
        faults act.
        """
        row = self._noise_row
        if row >= SENSOR_ROWS:
            row = self._take_noise_row()
        else:
            self._noise_row = row + 1
        if not self.faults.faults and not self._stuck:
            return 0, row  # no fault: the stuck row is all STUCK_NO (cleared when the last one ended)
        true: list[FloatArray] = []  # computed at the first fault that needs it

        def true_value_of(i: int) -> float:
            if not true:
                true.append(true_of())
            return float(true[0][i])

        n_faults, stuck_now = self._gather_faults(t_s, true_value_of)
        stuck_row, stuck_value = self._sensor[SENSOR_STUCK], self._sensor[SENSOR_STUCK_VALUE]
        for i in list(self._stuck):
            if i not in stuck_now:
                del self._stuck[i]  # fault over: the sensor reads again
        stuck_row.fill(STUCK_NO)
        for i in stuck_now:
            if i in self._stuck:
                stuck_row[i], stuck_value[i] = STUCK_HOLD, self._stuck[i]
            else:
                stuck_row[i] = STUCK_NOW
                self.capturing = True
        return n_faults, row

    def after_sample(self) -> None:
        """After the kernel of a :meth:`prepare_sample` that set :attr:`capturing`: remember the values the
        newly stuck sensors gave (they repeat them)."""
        stuck_row, stuck_value = self._sensor[SENSOR_STUCK], self._sensor[SENSOR_STUCK_VALUE]
        for i in np.flatnonzero(stuck_row == STUCK_HOLD).tolist():
            if i not in self._stuck:
                self._stuck[i] = float(stuck_value[i])
        self.capturing = False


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
