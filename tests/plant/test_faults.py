"""Every fault changes what it should, and only when it is active."""

from __future__ import annotations

import dataclasses
from typing import get_args

import numpy as np
import pytest

from hil.params import RigParameters
from plant_emulator.batch import BatchPlant
from plant_emulator.faults import (
    ConstantLoad,
    Fault,
    FaultError,
    FaultSet,
    HardOver,
    OscillatoryFailure,
    SensorBias,
    SensorDrift,
    SensorGain,
    SensorNoise,
    SensorSpike,
    SensorStuck,
    SilentChannel,
    SineLoad,
    SpuriousDamping,
    SupplyPressureLoss,
    TableLoad,
    ValveJam,
    ValveNullBias,
)
from plant_emulator.model import ChannelMode, ModelError, Plant
from plant_emulator.reference import measure as reference_measure
from plant_emulator.sensors import SensorConfig, SensorModel

CURRENT = np.array([0.02, 0.02, 0.02])


def _run(plant: Plant, periods: int, current: np.ndarray = CURRENT) -> None:
    for _ in range(periods):
        plant.step(current, 1e-3)


def test_null_bias_moves_the_spool_from_its_start() -> None:
    ch = RigParameters.paper().channels[1]
    plant = Plant(RigParameters.paper(), faults=FaultSet.of(ValveNullBias(1, 0.004, start_s=0.05)))
    _run(plant, 50, np.zeros(3))
    assert np.all(plant.state.spool_m == 0.0)  # not active yet
    _run(plant, 100, np.zeros(3))  # 10 tau
    spool = plant.state.spool_m
    assert spool[1] == pytest.approx(ch.k_valve * 0.004, rel=1e-3)
    assert spool[0] == 0.0 and spool[2] == 0.0
    assert plant.state.theta_rad > 0.0


def test_valve_jam_freezes_the_spool() -> None:
    plant = Plant(RigParameters.paper(), faults=FaultSet.of(ValveJam(1, start_s=0.01, end_s=0.05)))
    _run(plant, 10)
    frozen = plant.state.spool_m[1]
    _run(plant, 20, -CURRENT)
    s = plant.state
    assert s.jammed == (False, True, False)
    assert s.spool_m[1] == frozen  # exactly frozen
    assert s.spool_m[0] < 0.0  # the free spools follow the reversed current
    _run(plant, 30, -CURRENT)  # fault over: the spool moves again
    assert plant.state.spool_m[1] < 0.0


def test_pressure_loss_ramps_supply_and_cuts_flow() -> None:
    loss = SupplyPressureLoss(2, final_pressure_Pa=1e6, ramp_s=0.02, start_s=0.01)
    plant = Plant(RigParameters.identical(), faults=FaultSet.of(loss))
    healthy = Plant(RigParameters.identical())
    _run(plant, 20)
    # held over each step from its start: the last step started at 19 ms, 9 ms into the ramp
    assert plant.state.supply_pressure_Pa[2] == pytest.approx(21e6 - 20e6 * 9 / 20, rel=1e-9)
    _run(plant, 60)
    _run(healthy, 80)
    s = plant.state
    assert s.supply_pressure_Pa[2] == 1e6
    assert s.supply_pressure_Pa[0] == 21e6
    # channel 3 can no longer keep up: the others drag it, it pulls back (negative force)
    assert s.force_N[2] < -1000.0
    assert s.theta_rad < healthy.state.theta_rad
    np.testing.assert_allclose(healthy.state.force_N, healthy.state.force_N[0], atol=1e-6)


@pytest.mark.parametrize(
    ("load", "t_check", "expected"),
    [
        (ConstantLoad(1000.0), 0.3, 1000.0),
        (ConstantLoad(1000.0, start_s=0.1), 0.05, 0.0),
        (SineLoad(500.0, 2.0, offset_Nm=100.0), 0.125, 600.0),
        (TableLoad((0.0, 0.2), (0.0, 2000.0)), 0.1, 1000.0),
    ],
)
def test_load_torques(load: ConstantLoad | SineLoad | TableLoad, t_check: float, expected: float) -> None:
    fs = FaultSet.of(load)
    assert fs.load_torque_Nm(t_check) == pytest.approx(expected)
    plant = Plant(RigParameters.identical(), faults=fs)
    _run(plant, round(t_check * 1e3), np.zeros(3))
    assert plant.state.external_torque_Nm == pytest.approx(fs.load_torque_Nm(t_check - 1e-3), abs=1e-9)


def test_constant_load_is_carried_by_the_channels() -> None:
    # with the spools centred the oil holds the load: r sum(F) = M_L after the transient
    plant = Plant(RigParameters.identical(), faults=FaultSet.of(ConstantLoad(3000.0, start_s=0.01)))
    _run(plant, 300, np.zeros(3))
    s = plant.state
    assert 0.54 * s.force_N.sum() == pytest.approx(3000.0, rel=1e-2)
    assert s.theta_rad < 0.0  # the load pushed the rudder back a little


def test_reset_starts_in_equilibrium_with_a_load() -> None:
    params = RigParameters.identical()
    ch = params.channels[0]
    plant = Plant(params, faults=FaultSet.of(ConstantLoad(3000.0)))
    s = plant.state
    assert 0.54 * s.force_N.sum() == pytest.approx(3000.0, rel=1e-9)
    _run(plant, 10, np.zeros(3))
    # no transient (the load alone would accelerate the rudder at M/J = 222 rad/s^2);
    # only the leakage creep C P / A of the loaded pistons remains, spools centred
    creep = ch.leakage * s.load_pressure_Pa[0] / ch.area / 0.54
    assert -1.2 * creep < plant.state.theta_dot_rad_s < 0.0


def test_silent_channel_flag_only() -> None:
    fs = FaultSet.of(SilentChannel(0, start_s=0.02, end_s=0.04))
    plant, reference = Plant(RigParameters.paper(), faults=fs), Plant(RigParameters.paper())
    seen = []
    for _ in range(60):
        seen.append(plant.silent_channels())
        plant.step(CURRENT, 1e-3)
        reference.step(CURRENT, 1e-3)
    assert seen[10] == frozenset() and seen[30] == frozenset({0}) and seen[50] == frozenset()
    np.testing.assert_array_equal(plant.state_vector(), reference.state_vector())


def test_faults_switch_at_run_time() -> None:
    plant = Plant(RigParameters.paper())
    _run(plant, 10, np.zeros(3))
    plant.faults = plant.faults.with_fault(ValveNullBias(0, 0.01, start_s=plant.time_s))
    _run(plant, 10, np.zeros(3))
    assert plant.state.spool_m[0] > 0.0


@pytest.mark.parametrize(
    "make",
    [
        lambda: ValveJam(3),
        lambda: ValveNullBias(0, float("nan")),
        lambda: SupplyPressureLoss(0, final_pressure_Pa=-1.0),
        lambda: ConstantLoad(1.0, start_s=0.5, end_s=0.2),
        lambda: SineLoad(1.0, 0.0),
        lambda: TableLoad((0.0, 0.0), (1.0, 2.0)),
        lambda: SensorBias("thermometer", 0, 1.0),
        lambda: SensorBias("rudder_angle", 0, 1.0),
        lambda: SensorBias("force", None, 1.0),
        lambda: HardOver(0, float("inf")),
        lambda: HardOver(0, 1.0, ramp_s=-0.1),
        lambda: OscillatoryFailure(0, 0.05, 0.0),
        lambda: OscillatoryFailure(0, -0.05, 5.0),
        lambda: SpuriousDamping(True),
        lambda: SensorGain("position", 0, float("nan")),
        lambda: SensorSpike("position", 0, 1e-3, width_s=0.0),
        lambda: SensorSpike("position", 0, 1e-3, width_s=0.003, period_s=0.003),
        lambda: ValveJam(0, start_s=True),
    ],
)
def test_invalid_faults_rejected(make: object) -> None:
    with pytest.raises(FaultError):
        make()  # type: ignore[operator]


def _one_of_each(start_s: float, end_s: float | None) -> list[Fault]:
    """One valid fault of every type, over the window ``[start_s, end_s)``."""
    return [
        ValveNullBias(0, 0.01, start_s=start_s, end_s=end_s),
        ValveJam(1, start_s=start_s, end_s=end_s),
        SupplyPressureLoss(2, 1e6, 0.01, start_s=start_s, end_s=end_s),
        SilentChannel(0, start_s=start_s, end_s=end_s),
        ConstantLoad(10.0, start_s=start_s, end_s=end_s),
        SineLoad(10.0, 2.0, 0.0, 0.0, start_s=start_s, end_s=end_s),
        TableLoad((0.0, 1.0), (0.0, 5.0), start_s=start_s, end_s=end_s),
        SensorBias("force", 0, 1.0, start_s=start_s, end_s=end_s),
        SensorDrift("rudder_angle", None, 1e-3, start_s=start_s, end_s=end_s),
        SensorNoise("pressure", 2, 1.0, start_s=start_s, end_s=end_s),
        SensorStuck("spool", 1, start_s=start_s, end_s=end_s),
        HardOver(1, 2.0, start_s=start_s, end_s=end_s),
        OscillatoryFailure(2, 0.05, 5.0, start_s=start_s, end_s=end_s),
        SpuriousDamping(0, start_s=start_s, end_s=end_s),
        SensorGain("force", 1, 1.2, start_s=start_s, end_s=end_s),
        SensorSpike("rudder_angle", None, 0.01, start_s=start_s, end_s=end_s),
    ]


def test_every_fault_type_is_active_only_inside_its_window() -> None:
    faults = _one_of_each(0.2, 0.5)
    assert {type(f) for f in faults} == set(get_args(Fault))
    for f in faults:
        assert [f.is_active(t) for t in (0.1, 0.2, 0.49, 0.5, 9.0)] == [False, True, True, False, False], f
    for f in _one_of_each(0.2, None):
        assert f.is_active(1e6), f


@pytest.mark.parametrize("window", [(-1.0, None), (float("nan"), None), (0.5, 0.5), (0.5, 0.1)])
def test_every_fault_type_rejects_a_bad_window_naming_itself(window: tuple[float, float | None]) -> None:
    for kind in get_args(Fault):
        good = next(f for f in _one_of_each(0.0, None) if type(f) is kind)
        with pytest.raises(FaultError, match=rf"^{kind.__name__}\.(start_s|end_s) "):
            dataclasses.replace(good, start_s=window[0], end_s=window[1])


# --------------------------------------------------------------------------- the faults monitors are built for


def test_hard_over_ramps_to_its_current_and_runs_away_until_damped() -> None:
    k = RigParameters.paper().channels[1].k_valve
    fault = HardOver(1, 1.0, ramp_s=0.01, start_s=0.02)
    fs = FaultSet.of(fault)
    nominal = np.full(3, 21e6)
    assert fs.plant_inputs(0.019, nominal).null_bias_A[1] == 0.0
    assert fs.plant_inputs(0.025, nominal).null_bias_A[1] == pytest.approx(0.5)
    assert fs.plant_inputs(0.5, nominal).null_bias_A.tolist() == [0.0, 1.0, 0.0]
    plant = Plant(RigParameters.paper(), faults=fs)
    # The controller's limit (0.5 A) against it: the spool still ends at k (1.0 - 0.5) A, the piston runs away.
    _run(plant, 100, np.array([0.0, -0.5, 0.0]))
    s = plant.state
    assert s.spool_m[1] == pytest.approx(k * 0.5, rel=1e-2)
    assert abs(s.force_N[1]) > 10e3, "the runaway channel fights the other two"
    plant.set_mode(1, ChannelMode.DAMPING)  # what the monitor commands: the valve is disconnected
    _run(plant, 100, np.array([0.0, -0.5, 0.0]))
    assert abs(plant.state.spool_m[1]) < 1e-3 * k


def test_oscillatory_failure_adds_a_sine_of_its_frequency_to_the_current() -> None:
    fault = OscillatoryFailure(0, 0.05, 10.0, phase_rad=0.5, start_s=0.1)
    fs = FaultSet.of(fault)
    nominal = np.full(3, 21e6)
    for t in (0.1, 0.1125, 0.137, 0.3):
        expected = 0.05 * np.sin(2 * np.pi * 10.0 * (t - 0.1) + 0.5)
        assert fs.plant_inputs(t, nominal).null_bias_A[0] == pytest.approx(expected, abs=1e-15)
    assert fs.plant_inputs(0.099, nominal).null_bias_A[0] == 0.0
    plant = Plant(RigParameters.paper(), faults=fs)
    spool = []
    for _ in range(600):
        plant.step(np.zeros(3), 1e-3)
        spool.append(plant.state.spool_m[0])
    late = np.array(spool[200:])  # 0.2 .. 0.6 s: four periods
    crossings = np.count_nonzero(np.diff(np.sign(late - late.mean())) != 0)
    assert crossings == 8, "two zero crossings per period at 10 Hz"
    ch = RigParameters.paper().channels[0]
    lag = 1.0 / np.hypot(1.0, 2 * np.pi * 10.0 * ch.tau_valve)  # the spool is a first-order lag of the current
    assert np.ptp(late) == pytest.approx(2 * 0.05 * ch.k_valve * lag, rel=0.02)


def test_spurious_damping_holds_the_channel_in_damping_whatever_it_is_commanded() -> None:
    fs = FaultSet.of(SpuriousDamping(2, start_s=0.01, end_s=0.05))
    plant = Plant(RigParameters.paper(), faults=fs)
    _run(plant, 10)
    assert plant.state.mode[2] is ChannelMode.ACTIVE
    _run(plant, 20)
    plant.set_mode(2, ChannelMode.ACTIVE)  # commanded active: it will not go
    _run(plant, 10)
    s = plant.state
    assert plant.modes[2] is ChannelMode.ACTIVE, "the command is remembered"
    assert s.mode[2] is ChannelMode.DAMPING, "the actuator runs (and reports) damping"
    assert abs(s.spool_m[2]) < 0.05 * abs(s.spool_m[0]), "its valve ignores the current"
    _run(plant, 100)  # fault over at 0.05 s: the commanded mode applies again (10 valve time constants)
    s = plant.state
    assert s.mode[2] is ChannelMode.ACTIVE
    assert s.spool_m[2] == pytest.approx(s.spool_m[0], rel=0.05)


def test_batch_plant_refuses_spurious_damping_rather_than_ignore_it() -> None:
    batch = BatchPlant([RigParameters.paper()] * 2, faults=[None, FaultSet.of(SpuriousDamping(0))])
    with pytest.raises(ModelError, match="SpuriousDamping"):
        batch.step(np.zeros((2, 3)), 1e-3)


def _errors(faults: FaultSet, ticks: int, sensor_index: int) -> list[float]:
    """Reading minus truth of one sensor over ``ticks`` 1 ms readings of a plant at rest (ideal sensors)."""
    plant = Plant(RigParameters.paper())
    _run(plant, 20)
    model = SensorModel(plant.params, SensorConfig(), seed=0, faults=faults)
    state = plant.state
    out = []
    for k in range(ticks):
        m = model.measure(state, k * 1e-3)
        flat = np.concatenate([m.force_N, m.position_m, m.pressure_Pa, m.spool_m, [m.rudder_angle_rad]])
        true = np.concatenate(
            [state.force_N, state.position_m, state.load_pressure_Pa, state.spool_m, [state.theta_rad]]
        )
        out.append(float(flat[sensor_index] - true[sensor_index]))
    return out


def test_a_single_spike_lasts_its_width() -> None:
    spike = SensorSpike("position", 1, 2e-3, width_s=0.002, start_s=0.003)
    errors = _errors(FaultSet.of(spike), 10, 4)
    assert [round(e / 2e-3, 9) for e in errors] == [0, 0, 0, 1, 1, 0, 0, 0, 0, 0]


def test_repeated_spikes_come_every_period_within_the_window() -> None:
    # Two readings on, one off: a check confirming 3 bad readings in a row never confirms.
    spikes = SensorSpike("rudder_angle", None, 0.01, width_s=0.002, period_s=0.003, start_s=0.002, end_s=0.011)
    errors = _errors(FaultSet.of(spikes), 13, 12)
    assert [round(e / 0.01, 9) for e in errors] == [0, 0, 1, 1, 0, 1, 1, 0, 1, 1, 0, 0, 0]


def test_gain_error_scales_the_true_value() -> None:
    plant = Plant(RigParameters.paper())
    _run(plant, 50)
    state = plant.state
    model = SensorModel(plant.params, SensorConfig(), seed=0, faults=FaultSet.of(SensorGain("force", 2, 0.5)))
    m = model.measure(state, 0.05)
    assert m.force_N[2] == pytest.approx(0.5 * state.force_N[2], rel=1e-12)
    assert abs(state.force_N[2]) > 1.0
    np.testing.assert_array_equal(m.force_N[:2], state.force_N[:2])


def test_the_numpy_reference_reads_the_new_sensor_faults_to_the_bit() -> None:
    faults = FaultSet.of(
        SensorGain("force", 0, 1.3, start_s=0.002),
        SensorSpike("position", 2, 1e-3, width_s=0.001, period_s=0.002),
        SensorGain("rudder_rate", None, -1.0),
        SensorSpike("pressure", 1, 5e4, width_s=0.003, start_s=0.004),
    )
    plant = Plant(RigParameters.paper())
    config = SensorConfig()
    compiled = SensorModel(plant.params, config, seed=3, faults=faults)
    reference = SensorModel(plant.params, config, seed=3, faults=faults)
    for k in range(12):
        plant.step(CURRENT, 1e-3)
        state = plant.state
        a, b = compiled.measure(state, k * 1e-3), reference_measure(reference, state, k * 1e-3)
        for name in ("force_N", "position_m", "pressure_Pa", "spool_m"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert (a.rudder_angle_rad, a.rudder_rate_rad_s) == (b.rudder_angle_rad, b.rudder_rate_rad_s)
