"""The controller's printed summary: a failure is never hidden behind a stalled host's flaps."""

from __future__ import annotations

from hil.runtime.controller_node import MAX_EVENTS_LISTED, ControllerSummary
from hil.runtime.health import HealthEvent, HealthState

OK, SUSPECT, FAILED = HealthState.OK, HealthState.SUSPECT, HealthState.FAILED


def test_failures_are_listed_after_any_number_of_suspect_flaps() -> None:
    events = []
    for tick in range(2 * MAX_EVENTS_LISTED):
        events += [HealthEvent(tick, ch, OK, SUSPECT, "feedback missing this tick") for ch in (1, 2, 3)]
        events += [HealthEvent(tick + 1, ch, SUSPECT, OK, "feedback valid again") for ch in (1, 2, 3)]
    events += [HealthEvent(500, ch, SUSPECT, FAILED, "implausible: x") for ch in (1, 2, 3)]
    text = ControllerSummary(ticks=600, stop_reason="test", health_events=events).format()
    assert f"health events: {len(events)} ({len(events) - 3} OK/SUSPECT flaps not listed)" in text
    for ch in (1, 2, 3):
        assert f"tick 500: channel {ch} SUSPECT -> FAILED (implausible: x)" in text
    assert "feedback missing this tick" not in text


def test_many_failures_are_capped_with_a_count() -> None:
    events = [HealthEvent(t, 1, OK, FAILED, "r") for t in range(MAX_EVENTS_LISTED + 7)]
    text = ControllerSummary(health_events=events).format()
    assert text.count("OK -> FAILED") == MAX_EVENTS_LISTED and "... 7 more" in text


def test_the_emulator_summary_has_no_blank_lines_for_counts_that_are_zero() -> None:
    from plant_emulator.node import EmulatorSummary

    text = EmulatorSummary(ticks=10, stop_reason="stopped", held_ticks=15).format()
    assert "" not in text.splitlines(), text
    assert text.splitlines()[-1] == "  periods passed with the held command (not replayed) 15"
