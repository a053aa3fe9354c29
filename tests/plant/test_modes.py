"""Channel modes: DAMPING / OFF isolate the valve and open the bypass."""

from __future__ import annotations

import numpy as np
import pytest

from hil.params import RigParameters
from plant_emulator.model import ChannelMode, ModelError, Plant


def test_damping_channel_ignores_current_and_damps() -> None:
    params = RigParameters.identical()
    plant = Plant(params)
    plant.set_mode(0, ChannelMode.DAMPING)
    for _ in range(200):
        plant.step(np.array([0.5, 0.02, 0.02]), 1e-3)  # channel 1's big current must do nothing
    s = plant.state
    assert s.spool_m[0] == 0.0
    assert s.theta_dot_rad_s > 0.0  # the two active channels move the rudder
    ch = params.channels[0]
    # quasi-steady damper: P = -A v / (C + C_bypass), force ~ -A^2 v / C_bypass
    expected = -(ch.area**2) * s.velocity_m_s[0] / (ch.leakage + ch.bypass_leakage)
    assert s.load_pressure_Pa[0] * ch.area == pytest.approx(expected, rel=0.05)
    assert s.force_N[0] < 0.0  # it resists the motion


def test_off_has_damping_hydraulics() -> None:
    runs = []
    for mode in (ChannelMode.DAMPING, ChannelMode.OFF):
        plant = Plant(RigParameters.paper())
        plant.set_mode(2, mode)
        for _ in range(50):
            plant.step(np.array([0.02, 0.02, 0.02]), 1e-3)
        runs.append(plant.state_vector())
        assert plant.state.mode[2] is mode
    np.testing.assert_array_equal(runs[0], runs[1])


def test_spool_relaxes_to_centre_when_damping() -> None:
    plant = Plant(RigParameters.paper())
    for _ in range(50):
        plant.step(np.array([0.05, 0.05, 0.05]), 1e-3)
    xv0 = plant.state.spool_m[1]
    plant.set_mode(1, ChannelMode.DAMPING)
    plant.step(np.array([0.05, 0.05, 0.05]), 0.01)  # one tau
    assert plant.state.spool_m[1] == pytest.approx(xv0 * np.exp(-1.0), rel=1e-6)


def test_back_to_active_resumes_control() -> None:
    plant = Plant(RigParameters.identical())
    plant.set_mode(0, ChannelMode.DAMPING)
    plant.step(np.zeros(3), 0.01)
    plant.set_mode(0, ChannelMode.ACTIVE)
    for _ in range(100):
        plant.step(np.array([0.02, 0.02, 0.02]), 1e-3)
    s = plant.state
    assert s.spool_m[0] == pytest.approx(s.spool_m[1], rel=1e-3)


def test_bad_arguments() -> None:
    plant = Plant(RigParameters.paper())
    with pytest.raises(ModelError, match="channel"):
        plant.set_mode(3, ChannelMode.OFF)
    with pytest.raises(ModelError, match="whole multiple"):
        plant.step(np.zeros(3), 1.5e-4)
    with pytest.raises(ModelError, match="shape"):
        plant.step(np.zeros(2), 1e-3)
    with pytest.raises(ModelError, match="finite"):
        plant.step(np.array([np.nan, 0.0, 0.0]), 1e-3)


def test_time_and_reset() -> None:
    plant = Plant(RigParameters.paper())
    for _ in range(1000):
        plant.step(np.array([0.01, 0.0, 0.0]), 1e-3)
    assert plant.time_s == pytest.approx(1.0, abs=1e-12)
    plant.reset(theta0_rad=0.01)
    assert plant.time_s == 0.0
    s = plant.state
    assert s.theta_rad == 0.01
    np.testing.assert_allclose(s.position_m, 0.54 * 0.01)
    np.testing.assert_allclose(s.force_N, 0.0, atol=1e-6)
    assert plant.state_vector().shape == (14,)
