"""Scenario loader: the packaged library loads; each kind of bad file is rejected with file, key, reason."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from hil.faults import FAULT_TYPES, LOAD_TYPES, TimedFault
from hil.scenario import FAULT_KINDS, LOAD_KINDS, ScenarioError, load_scenario, packaged_scenarios, parse_scenario
from plant_emulator.faults import (
    ConstantLoad,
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
    ValveJam,
    ValveNullBias,
)

LIBRARY = (
    "paper",
    "sensor_bias",
    "valve_null_bias",
    "sine",
    "chirp",
    "aero_load",
    "tolerances",
    "valve_jam",
    "pressure_loss",
    "silent_channel",
    "hard_over",
    "oscillatory",
    "spurious_damping",
    "sensor_spikes",
    "sensor_gain",
)

TOP = "duration_s = 0.1\n"
COMMAND = '[command]\nkind = "step"\namplitude_rad = 0.05\n'
MINIMAL = TOP + COMMAND


@pytest.mark.parametrize("name", LIBRARY)
def test_library_loads(name: str) -> None:
    scenario = load_scenario(name)
    assert scenario.name == name
    assert scenario.duration_s > 0.0 and scenario.n_periods >= 100
    assert name in packaged_scenarios()


def test_paper_scenario() -> None:
    s = load_scenario("paper")
    assert [c.kqx for c in s.params.channels] == [2.7, 2.8, 2.9]
    assert (s.command.kind, s.command.amplitude_rad, s.command.start_s) == ("step", 0.05, 0.0)
    assert (s.control_period_s, s.duration_s, len(s.faults), s.seed) == (1e-3, 0.5, 0, 0)
    assert s.sensors.position.noise_std == 0.0 and s.sensors.force.noise_std == 0.0


def test_library_faults_are_what_their_names_say() -> None:
    (bias,) = load_scenario("sensor_bias").faults
    assert isinstance(bias, SensorBias) and (bias.sensor, bias.channel, bias.bias) == ("position", 0, 10e-6)
    (jam,) = load_scenario("valve_jam").faults
    assert isinstance(jam, ValveJam) and (jam.channel, jam.start_s) == (1, 0.2)
    (loss,) = load_scenario("pressure_loss").faults
    assert isinstance(loss, SupplyPressureLoss) and (loss.channel, loss.start_s) == (2, 0.2)
    (silent,) = load_scenario("silent_channel").faults
    assert isinstance(silent, SilentChannel)
    (null,) = load_scenario("valve_null_bias").faults
    assert isinstance(null, ValveNullBias)
    loads = load_scenario("aero_load").load
    assert {type(x) for x in loads} == {ConstantLoad, SineLoad}
    tol = load_scenario("tolerances").params.channels
    assert len({c.area for c in tol}) == 3
    assert load_scenario("chirp").command.f1_hz == 20.0
    assert load_scenario("hard_over").faults.faults == (HardOver(1, 1.0, ramp_s=0.0, start_s=0.2),)
    assert load_scenario("oscillatory").faults.faults == (OscillatoryFailure(0, 0.05, 8.0, start_s=0.2),)
    assert load_scenario("spurious_damping").faults.faults == (SpuriousDamping(2, start_s=0.2),)
    spikes = SensorSpike("position", 0, 2e-3, width_s=0.002, period_s=0.003, start_s=0.2)
    assert load_scenario("sensor_spikes").faults.faults == (spikes,)
    assert load_scenario("sensor_gain").faults.faults == (SensorGain("position", 1, 1.5, start_s=0.2),)


def _table_of(fault: TimedFault) -> str:
    """The ``[[fault]]`` / ``[[load]]`` TOML of a fault object: its kind, fields, 1-based channel."""
    lines = [f'kind = "{type(fault).KIND}"']
    for f in dataclasses.fields(fault):
        value = getattr(fault, f.name)
        if value is None:
            continue
        if f.name == "channel":
            value += 1
        lines.append(f"{f.name} = {value!r}".replace("(", "[").replace(")", "]").replace("'", '"'))
    return "\n".join(lines) + "\n"


ONE_OF_EACH = [
    ValveNullBias(1, 0.01, start_s=0.1, end_s=0.2),
    HardOver(0, -1.0, ramp_s=0.01, start_s=0.1),
    OscillatoryFailure(2, 0.05, 8.0, phase_rad=1.0),
    ValveJam(1, start_s=0.3),
    SupplyPressureLoss(2, 1e6, 0.0, start_s=0.05),
    SpuriousDamping(0, start_s=0.1, end_s=0.4),
    SilentChannel(1),
    SensorBias("force", 0, 5.0),
    SensorGain("rudder_angle", None, 0.9, start_s=0.2),
    SensorSpike("spool", 2, 1e-4, width_s=0.002, period_s=0.01, start_s=0.1),
    SensorSpike("position", 1, 1e-3),
    SensorDrift("pressure", 0, -1e3, start_s=0.1),
    SensorNoise("rudder_rate", None, 0.01),
    SensorStuck("force", 2, start_s=0.2, end_s=0.3),
]


def test_every_fault_kind_has_a_type_and_reads_back() -> None:
    assert set(FAULT_KINDS) == {t.KIND for t in FAULT_TYPES} and len(FAULT_KINDS) == len(FAULT_TYPES)
    assert set(LOAD_KINDS) == {t.KIND for t in LOAD_TYPES} | {"step"}
    for fault in ONE_OF_EACH:
        body = MINIMAL + "[[fault]]\n" + _table_of(fault)
        assert parse_scenario(body).faults.faults == (fault,), body
    for load in (ConstantLoad(3.0, start_s=0.1), SineLoad(1.0, 2.0, offset_Nm=0.5)):
        assert parse_scenario(MINIMAL + "[[load]]\n" + _table_of(load)).faults.faults == (load,)
    assert {type(f) for f in ONE_OF_EACH} == set(FAULT_TYPES)


def test_full_file(tmp_path: Path) -> None:
    csv = tmp_path / "cmd.csv"
    csv.write_text("t_s,theta_rad\n0,0\n1,0.1\n")
    path = tmp_path / "full.toml"
    path.write_text(
        """
name = "full"
duration_s = 1
seed = 3
[plant]
supply_pressure = 20e6
[plant.rudder]
inertia = 10
[sensors.force]
noise_std = 5.0
[command]
kind = "csv"
path = "cmd.csv"
[controller]
law = "adaptive_sync"
k_s = 10
boundary_layer = 0.1
reading = "explicit"
h_from_bound = true
[[fault]]
kind = "sensor_stuck"
sensor = "rudder_angle"
start_s = 0.3
[[load]]
kind = "table"
times_s = [0, 1]
torques_Nm = [0, 100]
"""
    )
    s = load_scenario(path)
    assert s.params.channels[2].supply_pressure == 20e6 and s.params.channels[2].kqx == 2.9
    assert s.params.rudder.inertia == 10.0
    assert s.sensors.force.noise_std == 5.0
    assert s.command.path == csv
    assert s.controller.law == "adaptive_sync"
    assert dict(s.controller.settings) == {
        "k_s": 10.0,
        "boundary_layer": 0.1,
        "reading": "explicit",
        "h_from_bound": True,
    }
    assert s.seed == 3 and len(s.faults) == 2 and len(s.load) == 1


BAD = [
    # (file body, key in the message, words of the reason)
    ("duration_s = 1\n", "command", "required"),
    (TOP + "colour = 'red'\n" + COMMAND, "colour", "unknown key"),
    (MINIMAL.replace("0.1", "'long'"), "duration_s", "must be a number"),
    (MINIMAL.replace("0.1", "-1.0"), "duration_s", "> 0"),
    (TOP + "control_period_s = 1.0\n" + COMMAND, "control_period_s", "<= duration_s"),
    (TOP + "seed = 1.5\n" + COMMAND, "seed", "integer"),
    (MINIMAL + "[plant]\nkqx = -1\n", "plant.kqx", "must be > 0"),
    (
        MINIMAL + "[[plant.channel]]\n[[plant.channel]]\narea = 0\n[[plant.channel]]\n",
        "plant.channel[2].area",
        "must be > 0",
    ),
    (MINIMAL + "[plant.rudder]\ninertia = -2\n", "plant.rudder.inertia", "must be a number > 0"),
    (MINIMAL + "[plant]\nkqxx = 2.8\n", "plant.kqxx", "unknown channel parameter"),
    (MINIMAL + "[[plant.channel]]\nkqx = 2.8\n", "plant.channel", "exactly 3"),
    (MINIMAL + "[plant.rudder]\nmass = 3\n", "plant.rudder.mass", "unknown rudder parameter"),
    (MINIMAL + "[sensors.thermometer]\nnoise_std = 1\n", "sensors.thermometer", "unknown sensor"),
    (MINIMAL + "[sensors.force]\nnoise_std = -1\n", "sensors.force.noise_std", ">= 0"),
    (MINIMAL.replace('"step"', '"square"'), "command.kind", "must be one of"),
    (MINIMAL + "frequency_hz = 2\n", "command.frequency_hz", "command kind 'step'"),
    ('duration_s = 1\n[command]\nkind = "sine"\namplitude_rad = 0.1\n', "command.frequency_hz", "required"),
    ('duration_s = 1\n[command]\nkind = "csv"\npath = "nope.csv"\n', "command.path", "not found"),
    (MINIMAL + "[controller]\ngains = [1, 2]\n", "controller.gains", "number, string or boolean"),
    (MINIMAL + '[[fault]]\nkind = "gremlin"\nchannel = 1\n', "fault[1].kind", "must be one of"),
    (MINIMAL + '[[fault]]\nkind = "valve_jam"\nchannel = 4\n', "fault[1].channel", "1..3"),
    (MINIMAL + '[[fault]]\nkind = "valve_jam"\n', "fault[1].channel", "required"),
    (
        MINIMAL + '[[fault]]\nkind = "valve_jam"\nchannel = 1\nstart_s = 0.3\nend_s = 0.1\n',
        "fault[1].end_s",
        "> start_s",
    ),
    (MINIMAL + '[[fault]]\nkind = "valve_jam"\nchannel = 1\ncurrent_A = 1\n', "fault[1].current_A", "unknown key"),
    (
        MINIMAL + '[[fault]]\nkind = "sensor_bias"\nsensor = "rudder_angle"\nchannel = 1\nbias = 1\n',
        "fault[1].channel",
        "not allowed",
    ),
    (MINIMAL + '[[load]]\nkind = "sine"\namplitude_Nm = 1\nfrequency_hz = 0\n', "load[1].frequency_hz", "> 0"),
    (MINIMAL + '[[load]]\nkind = "table"\ntimes_s = [0, 0]\ntorques_Nm = [1, 2]\n', "load[1].times_s", "increasing"),
    (TOP + "fault = 3\n" + COMMAND, "fault", "array of tables"),
    (MINIMAL + '[[fault]]\nkind = "hard_over"\nchannel = 1\n', "fault[1].current_A", "is required"),
    (MINIMAL + '[[fault]]\nkind = "hard_over"\nchannel = 1\ncurrent_A = 1\nramp_s = -1\n', "fault[1].ramp_s", ">= 0"),
    (
        MINIMAL + '[[fault]]\nkind = "oscillatory"\nchannel = 2\namplitude_A = 0.1\nfrequency_hz = 0\n',
        "fault[1].frequency_hz",
        "> 0",
    ),
    (
        MINIMAL + '[[fault]]\nkind = "oscillatory"\nchannel = 2\namplitude_A = 0.1\n',
        "fault[1].frequency_hz",
        "required",
    ),
    (
        MINIMAL + '[[fault]]\nkind = "spurious_damping"\nchannel = 3\ncurrent_A = 1\n',
        "fault[1].current_A",
        "unknown key",
    ),
    (
        MINIMAL + '[[fault]]\nkind = "sensor_gain"\nsensor = "force"\nchannel = 1\ngain = "high"\n',
        "fault[1].gain",
        "must be a number",
    ),
    (
        MINIMAL + '[[fault]]\nkind = "sensor_spike"\nsensor = "force"\nchannel = 1\namplitude = 1\nwidth_s = 0.003\n'
        "period_s = 0.002\n",
        "fault[1].period_s",
        "must be > width_s",
    ),
    (MINIMAL + '[[fault]]\nkind = "sensor_spike"\nsensor = "force"\nchannel = 1\n', "fault[1].amplitude", "required"),
    ("duration_s = = 1\n", "", "not valid TOML"),
]


@pytest.mark.parametrize(("body", "key", "reason"), BAD)
def test_bad_files_rejected(tmp_path: Path, body: str, key: str, reason: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(body)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    err = info.value
    assert err.file == str(path)
    assert err.key == key
    assert reason in err.reason
    assert str(path) in str(err) and reason in str(err)
    assert isinstance(err, ValueError)


def test_missing_file_and_unknown_name(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "absent.toml")
    with pytest.raises(ScenarioError, match="no packaged scenario"):
        load_scenario("no_such_scenario")
