"""Scenario loader: the packaged library loads; each kind of bad file is rejected with file, key, reason."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.scenario import ScenarioError, load_scenario, packaged_scenarios
from plant_emulator.faults import (
    ConstantLoad,
    SensorBias,
    SilentChannel,
    SineLoad,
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
