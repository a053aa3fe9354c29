"""Real-time hygiene: the ``--fifo`` option, SCHED_FIFO for the loop's thread only, both nodes' processes."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from hil.cli import build_parser
from hil.cli.run import _forwarded
from hil.rig.hygiene import AUTO, DEFAULT_FIFO_PRIORITY, add_realtime_arguments, fifo_request, hygiene_argv
from plant_emulator.cli import build_parser as emulator_parser

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(
    ("text", "expected"), [("auto", AUTO), ("AUTO", AUTO), ("off", None), ("none", None), ("1", 1), ("99", 99)]
)
def test_fifo_request_reads_auto_off_and_priorities(text: str, expected: object) -> None:
    assert fifo_request(text) == expected


@pytest.mark.parametrize("text", ["0", "100", "-3", "high", ""])
def test_fifo_request_refuses_what_is_not_a_priority(text: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError):
        fifo_request(text)


def test_the_default_is_auto_and_a_bad_value_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser()
    add_realtime_arguments(parser)
    assert parser.parse_args([]).fifo == AUTO
    with pytest.raises(SystemExit) as exit_info:
        parser.parse_args(["--fifo", "120"])
    assert exit_info.value.code == 2
    assert "1..99" in capsys.readouterr().err


def test_hil_run_forwards_the_hygiene_options_to_both_node_processes() -> None:
    args = build_parser().parse_args(["run", "--fifo", "20", "--mlockall", "--no-gc-freeze", "--recording-id", "r1"])
    forwarded = _forwarded(args)
    assert forwarded[forwarded.index("--fifo") + 1] == "20"
    assert "--mlockall" in forwarded and "--no-gc-freeze" in forwarded
    # What the controller's process is given, the emulator's process takes the same way.
    emulator = emulator_parser().parse_args(forwarded)
    assert (emulator.fifo, emulator.mlockall, emulator.no_gc_freeze) == (20, True, True)
    off = build_parser().parse_args(["run", "--fifo", "off"])
    assert hygiene_argv(off) == ["--fifo", "off"]
    assert emulator_parser().parse_args(hygiene_argv(off)).fifo is None


_PROBE = """
import json, os, subprocess, sys, threading
from hil.rig.hygiene import apply_hygiene
report = apply_hygiene(freeze_gc=False, fifo_priority=sys.argv[1] if sys.argv[1] == "auto" else int(sys.argv[1]))
seen = {}
t = threading.Thread(target=lambda: seen.update(thread=os.sched_getscheduler(0)))
t.start()
t.join()
child = subprocess.run(
    [sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"], capture_output=True, text=True
)
print(json.dumps({
    "applied": report.applied, "refused": report.refused,
    "main": os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0),
    "priority": os.sched_getparam(0).sched_priority,
    "thread": seen["thread"], "child": int(child.stdout),
}))
"""


@pytest.mark.parametrize("request_text", ["auto", "7"])
def test_sched_fifo_is_the_loops_thread_alone_or_refused_and_said(request_text: str) -> None:
    """In a child process (the test's own worker must keep normal scheduling)."""
    out = subprocess.run(
        [sys.executable, "-c", _PROBE, request_text], capture_output=True, text=True, cwd=ROOT, timeout=60, check=True
    )
    probe = json.loads(out.stdout)
    priority = DEFAULT_FIFO_PRIORITY if request_text == "auto" else int(request_text)
    if "sched" in probe["applied"]:
        assert probe["main"] == os.SCHED_FIFO and probe["priority"] == priority
        assert f"SCHED_FIFO {priority}" in probe["applied"]["sched"]
        # Threads and processes started afterwards (publishers, helpers) are not real-time.
        assert probe["thread"] == os.SCHED_OTHER and probe["child"] == os.SCHED_OTHER
    else:  # not permitted here: said, and the loop keeps normal scheduling
        assert "normal scheduling" in probe["refused"]["sched"]
        assert probe["main"] == os.SCHED_OTHER


def test_the_emulator_process_reports_its_hygiene_at_start(tmp_path: Path) -> None:
    bus = ["-i", "virtual", "-c", f"hygiene-{os.getpid()}"]
    run = ["--duration", "0.1", "--rerun", "none", "--run-dir", str(tmp_path), "--fifo", "off"]
    out = subprocess.run(
        [sys.executable, "-m", "plant_emulator", *bus, *run],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
        check=True,
    )
    line = next(line for line in out.stdout.splitlines() if "real-time hygiene" in line)
    assert "gc: frozen" in line and "SCHED_FIFO" not in line
