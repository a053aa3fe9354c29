"""Offline runs fail channels as the rig does: ``hil sim`` and ``hil compare`` run the rig's health monitor."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hil.analysis.compare import run_law
from hil.cli import main
from hil.rig.frames import MODE_ACTIVE, MODE_DAMPING
from hil.runtime.health import HealthState
from hil.sim import SimError, TickRecord, feedback_schedule, run_scenario

FAULTS = [
    # scenario, failed channel (1-based), the monitor's reason, fault start [s]
    ("valve_jam", 2, "spool does not follow the current", 0.2),
    ("pressure_loss", 3, "low supply pressure", 0.2),
    ("silent_channel", 1, "no valid feedback for 3 ticks", 0.2),
]


@pytest.mark.parametrize(("scenario", "channel", "reason", "start_s"), FAULTS)
def test_hil_sim_fails_the_faulty_channel_and_says_so(
    scenario: str, channel: int, reason: str, start_s: float, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    metrics_path = tmp_path / "m.json"
    rc = main(["sim", "--scenario", scenario, "--duration", "0.35", "--metrics", str(metrics_path)])
    assert rc == 0
    out = capsys.readouterr().out
    assert f"failed_channels          {channel}\n" in out
    assert any(
        line.startswith("health: ") and f"channel {channel}" in line and "FAILED" in line and reason in line
        for line in out.splitlines()
    )
    metrics = json.loads(metrics_path.read_text())
    assert metrics["failed_channels"] == [channel]
    assert any(reason in event for event in metrics["health_events"])
    # Failed after the fault began, and only that channel.
    result, _ = run_scenario(scenario, duration_s=0.35)
    failed_rows = ~result.healthy[:, channel - 1]
    assert failed_rows.any()
    assert result.t[np.argmax(failed_rows)] >= start_s
    others = [i for i in range(3) if i != channel - 1]
    assert result.healthy[:, others].all()


@pytest.mark.parametrize("scenario", [f[0] for f in FAULTS])
def test_a_failed_channel_is_commanded_to_damping_and_stays_out(scenario: str) -> None:
    channel = {f[0]: f[1] for f in FAULTS}[scenario]
    i = channel - 1
    seen: list[tuple[int, int, str, int, bool]] = []

    def on_tick(r: TickRecord) -> None:  # the record's Feedback is refilled next tick: read it now
        seen.append(
            (
                r.tick,
                int(r.health_states[i]),
                r.plant.modes[i].name,
                int(r.feedback.mode[i]),
                bool(r.law.inputs.healthy[i]),
            )
        )

    run_scenario(scenario, duration_s=0.4, on_tick=on_tick)
    failed = [tick for tick, state, *_ in seen if state == HealthState.FAILED]
    assert failed and failed == list(range(failed[0], seen[-1][0] + 1))  # failed once, never re-admitted
    for tick, _, mode, _, used in seen:
        # The controller commands damping on the tick it fails the channel, and the law leaves it out.
        assert mode == ("DAMPING" if tick >= failed[0] else "ACTIVE")
        assert used == (tick < failed[0])
    # The actuator reports the mode back in FbSpoolStatus: active before, damping after.
    reported = [(tick, raw) for tick, _, _, raw, _ in seen]
    assert all(raw == MODE_ACTIVE for tick, raw in reported if tick <= failed[0])
    assert reported[-1][1] == MODE_DAMPING


def test_compare_notes_name_the_failed_channel() -> None:
    run = run_law("valve_jam", "paper", duration_s=0.35)
    assert run.result is not None and run.result.failed_channels == [2]
    assert run.notes and "channel 2" in run.notes[0] and "FAILED" in run.notes[0]
    assert "spool does not follow the current" in run.notes[0]


def test_a_healthy_run_fails_nothing(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--scenario", "paper", "--duration", "0.1"]) == 0
    out = capsys.readouterr().out
    assert "failed_channels          none\n" in out and "health: " not in out
    result, _ = run_scenario("paper", duration_s=0.1)
    assert result.health_events == [] and result.healthy.all()


def test_the_feedback_schedule_is_the_dbc_s() -> None:
    periods, phases = feedback_schedule(1e-3)
    assert periods == {"force": 1, "position": 1, "rudder": 4, "pressure": 4, "spool": 10}
    assert set(phases) == set(periods)
    assert feedback_schedule(2e-3)[0]["spool"] == 5  # the DBC's 10 ms at a 2 ms period


@pytest.mark.parametrize("period_s", [0.0, -1e-3])
def test_no_schedule_is_a_clear_error_not_a_fallback(period_s: float) -> None:
    with pytest.raises(SimError, match="no feedback schedule from the DBC"):
        feedback_schedule(period_s)


def test_hil_compare_prints_the_monitor_s_events(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(
        [
            "compare",
            "--scenario",
            "pressure_loss",
            "--laws",
            "paper",
            "--duration",
            "0.3",
            "--no-figures",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    out = capsys.readouterr().out
    assert any(
        line.startswith("paper: ") and "channel 3" in line and "low supply pressure" in line
        for line in out.splitlines()
    )
    saved = json.loads((tmp_path / "pressure_loss-compare.json").read_text())
    assert saved["laws"]["paper"]["metrics"]["failed_channels"] == [3]


def test_ideal_measure_adds_only_the_active_sensor_bias() -> None:
    from hil.faults import FaultSet, SensorBias
    from hil.params import RigParameters
    from hil.sim import ideal_measure
    from plant_emulator.model import Plant

    plant = Plant(RigParameters.paper())
    plant.reset()
    bias = SensorBias(sensor="position", channel=1, bias=10e-6, start_s=0.1)
    measure = ideal_measure(FaultSet((bias,)))
    state = plant.state
    before, during = measure(state, 0.05), measure(state, 0.2)
    np.testing.assert_array_equal(before.position_m, state.position_m)
    np.testing.assert_array_equal(during.position_m - state.position_m, [0.0, 10e-6, 0.0])
    assert during.rudder_angle_rad == state.theta_rad and during.t_s == 0.2
