"""The nodes' end-of-run JSON (``--summary-json``, ``hil run``'s two summary files) carries every field of
their summaries, JSON-ready, so a count added to a summary cannot be left out of it."""

from __future__ import annotations

import dataclasses
import json

from hil.cli.controller import summary_dict as controller_summary_dict
from hil.runtime.controller_node import ControllerSummary
from hil.runtime.health import HealthEvent, HealthState
from plant_emulator.cli import summary_dict as emulator_summary_dict
from plant_emulator.node import EmulatorSummary


def _numbered(summary: ControllerSummary | EmulatorSummary) -> None:
    """Give each int field its own value, so a field written under another's name would show."""
    for n, f in enumerate(dataclasses.fields(summary), start=1):
        if isinstance(getattr(summary, f.name), int) and not isinstance(getattr(summary, f.name), bool):
            setattr(summary, f.name, 100 + n)
    summary.stop_reason = "stopped by the test"
    summary.frames = {"ok": 7, "bad_crc": 2}
    summary.timing.add_tick(1e-4, 2e-5, 3e-5, 0.0, 0.0)


def test_the_controller_summary_json_has_every_field() -> None:
    summary = ControllerSummary()
    _numbered(summary)
    summary.health_events.append(HealthEvent(12, 2, HealthState.OK, HealthState.FAILED, "feedback silent"))
    out = json.loads(json.dumps(controller_summary_dict(summary)))
    for f in dataclasses.fields(summary):
        assert f.name in out, f.name
        value = getattr(summary, f.name)
        if isinstance(value, int | str | dict):
            assert out[f.name] == value, f.name
    assert out["timing"]["ticks"] == 1
    assert out["health_events"] == [
        {"tick": 12, "channel": 2, "from": "OK", "to": "FAILED", "reason": "feedback silent"}
    ]


def test_the_emulator_summary_json_has_every_field() -> None:
    summary = EmulatorSummary()
    _numbered(summary)
    summary.first_failsafe_tick = 40
    summary.command_latency.add(300e-6)
    summary.command_latency.add(500e-6)
    out = json.loads(json.dumps(emulator_summary_dict(summary)))
    for f in dataclasses.fields(summary):
        value = getattr(summary, f.name)
        if f.name == "command_latency":
            assert out["commands_applied"] == 2
            assert out["command_latency_us"] == value.summary_us()
            continue
        assert f.name in out, f.name
        if isinstance(value, int | str | dict):
            assert out[f.name] == value, f.name
    assert out["timing"]["ticks"] == 1
