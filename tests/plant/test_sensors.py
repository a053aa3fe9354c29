"""Sensor model: bias, drift, noise, stuck; seeded."""

from __future__ import annotations

import numpy as np
import pytest

from hil.params import RigParameters
from plant_emulator.faults import FaultSet, SensorBias, SensorDrift, SensorNoise, SensorStuck
from plant_emulator.model import Plant
from plant_emulator.sensors import SensorConfig, SensorConfigError, SensorModel, SensorSpec


def _plant() -> Plant:
    plant = Plant(RigParameters.paper())
    for _ in range(20):
        plant.step(np.array([0.01, 0.01, 0.01]), 1e-3)
    return plant


def test_ideal_sensors_read_the_state() -> None:
    plant = _plant()
    m = SensorModel(plant.params, SensorConfig.ideal(), seed=1).measure(plant.state, plant.time_s)
    s = plant.state
    np.testing.assert_array_equal(m.force_N, s.force_N)
    np.testing.assert_array_equal(m.position_m, s.position_m)
    np.testing.assert_array_equal(m.pressure_Pa, s.load_pressure_Pa)
    np.testing.assert_array_equal(m.spool_m, s.spool_m)
    assert m.rudder_angle_rad == s.theta_rad and m.rudder_rate_rad_s == s.theta_dot_rad_s


def test_bias_and_drift_from_config_and_faults() -> None:
    plant = _plant()
    s = plant.state
    config = SensorConfig(rudder_angle=SensorSpec(bias=1e-3, drift_per_s=2e-3))
    faults = FaultSet.of(SensorBias("position", 0, 10e-6, start_s=0.5), SensorDrift("force", 2, 100.0, start_s=1.0))
    model = SensorModel(plant.params, config, seed=0, faults=faults)
    m0 = model.measure(s, 0.25)
    assert m0.rudder_angle_rad == pytest.approx(s.theta_rad + 1e-3 + 2e-3 * 0.25)
    assert m0.position_m[0] == s.position_m[0]
    m1 = model.measure(s, 1.5)
    assert m1.position_m[0] - s.position_m[0] == pytest.approx(10e-6)
    assert m1.position_m[1] == s.position_m[1]
    assert m1.force_N[2] - s.force_N[2] == pytest.approx(50.0)


def test_noise_std_and_seed() -> None:
    plant = _plant()
    s = plant.state
    config = SensorConfig(pressure=SensorSpec(noise_std=1e4))
    faults = FaultSet.of(SensorNoise("rudder_rate", None, 0.01))
    a = SensorModel(plant.params, config, seed=7, faults=faults)
    b = SensorModel(plant.params, config, seed=7, faults=faults)
    readings = np.array([a.measure(s, 0.0).pressure_Pa - s.load_pressure_Pa for _ in range(4000)])
    assert readings.std() == pytest.approx(1e4, rel=0.05)
    assert abs(readings.mean()) < 1e4 * 5 / np.sqrt(readings.size)
    rates = np.array([b.measure(s, 0.0).rudder_rate_rad_s for _ in range(4000)])
    assert (rates - s.theta_dot_rad_s).std() == pytest.approx(0.01, rel=0.05)
    c = SensorModel(plant.params, config, seed=7, faults=faults)
    d = SensorModel(plant.params, config, seed=7, faults=faults)
    np.testing.assert_array_equal(c.measure(s, 0.0).pressure_Pa, d.measure(s, 0.0).pressure_Pa)


def test_stuck_sensor_freezes_then_recovers() -> None:
    plant = _plant()
    model = SensorModel(
        plant.params, SensorConfig(), seed=0, faults=FaultSet.of(SensorStuck("spool", 1, start_s=0.03, end_s=0.06))
    )
    values = []
    while plant.time_s < 0.08:
        plant.step(np.array([0.01, 0.01, 0.01]) * (1 + 10 * plant.time_s), 1e-3)
        values.append((plant.time_s, model.measure(plant.state, plant.time_s).spool_m[1], plant.state.spool_m[1]))
    stuck = [v for t, v, _ in values if 0.03 <= t < 0.06 - 1e-9]
    assert len(set(stuck)) == 1
    _, v_last, true_last = values[-1]
    assert v_last == true_last != stuck[0]


def test_bad_config() -> None:
    with pytest.raises(SensorConfigError):
        SensorSpec(noise_std=-1.0)
    with pytest.raises(SensorConfigError):
        SensorConfig().spec("thermometer")
