"""``hil replay``: a live run's log gives the live run's dashboard values; a log played onto a bus."""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import can
import numpy as np
import pytest

from hil.replay import LogContents, play
from hil.telemetry import controller_schema, load_recording
from hil.telemetry.schema import FEEDBACK_SERIES, FRAME_CAUSES
from hil.wire.buslog import iter_log

#: What a live controller records that crosses the bus (the rest, law internals and loop timing, does not).
BUS_SERIES = (*FEEDBACK_SERIES, "rudder_measured", *(f"frames_{c}" for c in FRAME_CAUSES), "health_1", "health_2")
CURRENTS = ("current_1", "current_2", "current_3")


@pytest.fixture(scope="module", params=["classic", "fd"])
def live_run(tmp_path_factory: pytest.TempPathFactory, request: pytest.FixtureRequest) -> Path:
    """A ``hil run``'s folder, in the classic frame layout or the CAN FD one (``--fd``): its log replays alike."""
    run_dir = tmp_path_factory.mktemp(f"live-{request.param}")
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "hil",
            "run",
            "--scenario",
            "paper",
            "--duration",
            "0.3",
            "--run-dir",
            str(run_dir),
            "--viewer",
            "no",
            "--transport",
            "virtual",
            *(["--fd"] if request.param == "fd" else []),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert (run_dir / "controller-bus.log").stat().st_size > 0  # a run folder holds its bus log by default
    fd_frames = [m.is_fd for m in iter_log(run_dir / "controller-bus.log")]
    assert any(fd_frames) == (request.param == "fd"), "the log is not of the run's frame layout"
    return run_dir


def test_a_live_run_and_its_replayed_log_give_the_same_signal_values(live_run: Path) -> None:
    out = live_run / "replay"
    result = subprocess.run(
        [sys.executable, "-m", "hil", "replay", str(live_run / "controller-bus.log"), "--run-dir", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    schema = controller_schema()
    live, replay = load_recording(live_run / "controller.rrd"), load_recording(out / "replay.rrd")
    assert replay.has_blueprint and set(replay.scalars) == set(live.scalars)  # same entity paths
    # Rows in tick order: a realtime log numbers its ticks by time, the live loop by its clock.
    for name in BUS_SERIES:
        _, a = live.series(schema, name)
        _, b = replay.series(schema, name)
        np.testing.assert_array_equal(a, b, err_msg=name)
    _, first = live.series(schema, "force_1")
    assert np.isfinite(first).sum() >= 20  # a loaded host skips periods; whatever ran is compared
    for name in CURRENTS:  # the live row holds the law's output, the log the frame's: one step apart at most
        _, a = live.series(schema, name)
        _, b = replay.series(schema, name)
        np.testing.assert_allclose(a, b, rtol=0, atol=0.5e-5 + 1e-12, err_msg=name)
    ticks, _ = replay.series(schema, "force_1")
    assert np.all(np.diff(ticks) >= 1)
    timeline = replay.scalars["/force/controller"].timelines
    assert "sim_time" in timeline and "tick" in timeline


def test_a_live_runs_log_replays_the_controller_to_its_commands(live_run: Path) -> None:
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "hil",
            "controller",
            "--replay",
            str(live_run / "controller-bus.log"),
            "--scenario",
            "paper",
            "--rerun",
            "none",
            "--run-dir",
            str(live_run / "ctrl-replay"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert " 0 differ by more than the codec's resolution" in result.stdout
    assert (live_run / "ctrl-replay" / "replay-commands.log").stat().st_size > 0


def test_a_log_played_onto_a_bus_arrives_in_order_with_its_spacing_scaled(tmp_path: Path) -> None:
    t0 = 1000.0
    frames = [can.Message(timestamp=t0 + 0.01 * i, arbitration_id=0x110 + i % 3, data=bytes([i])) for i in range(30)]
    tx = can.Bus(interface="virtual", channel="play-test")
    rx = can.Bus(interface="virtual", channel="play-test")
    got: list[can.Message] = []

    def listen() -> None:
        while len(got) < len(frames):
            msg = rx.recv(2.0)
            if msg is None:
                return
            got.append(msg)

    thread = threading.Thread(target=listen)
    thread.start()
    try:
        summary = play(LogContents(tmp_path / "x.log", frames).frames, tx, speed=4.0)
    finally:
        thread.join(5)
        tx.shutdown()
        rx.shutdown()
    assert summary.sent == 30 and summary.failed == 0
    assert [bytes(m.data) for m in got] == [bytes(m.data) for m in frames]
    assert summary.span_s == pytest.approx(0.29)
    with pytest.raises(ValueError, match="speed"):
        play(frames, tx, speed=0.0)
