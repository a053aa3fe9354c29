"""Both nodes log the bus through the skeleton's hook; a killed node's log reads back; a lockstep run's
log drives the controller offline to the same commands."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil.params import RigParameters
from hil.replay import read_log, replay_controller, split_ticks
from hil.wire.buslog import BusLogger, LogReadError, iter_log
from hil.wire.codec import FrameCodec
from hil.wire.schedule import layout_messages
from tests.runtime.conftest import law, make_rig


def _logged_lockstep_run(tmp_path: Path, suffix: str = ".log", *, fd: bool = False) -> Any:
    rig = make_rig(tmp_path, lockstep=True, duration_s=0.2)
    ctrl_log, emu_log = BusLogger(tmp_path / f"ctrl{suffix}"), BusLogger(tmp_path / f"emu{suffix}")
    rig.controller.log_bus(ctrl_log)
    rig.emulator.log_bus(emu_log)
    if fd:
        rig.controller.use_fd()
        rig.emulator.use_fd()
    try:
        rig.run_lockstep()
    finally:
        for bus in rig.buses:
            bus.shutdown()
    return rig, ctrl_log.close(), emu_log.close()


def test_each_node_logs_what_it_sent_and_received_with_directions(tmp_path: Path) -> None:
    rig, ctrl, emu = _logged_lockstep_run(tmp_path)
    assert ctrl.dropped == emu.dropped == 0
    codec = FrameCodec()
    ctrl_frames, emu_frames = list(iter_log(ctrl.path)), list(iter_log(emu.path))
    sent_by_ctrl = [m for m in ctrl_frames if not m.is_rx]
    received_by_emu = [m for m in emu_frames if m.is_rx]
    # Every frame the controller sent is in its log as sent; its received frames are the codec's count.
    assert sum(rig.controller.codec.counts.values()) == sum(m.is_rx for m in ctrl_frames)
    assert all("CTRL" in codec.spec_by_id(m.arbitration_id).senders for m in sent_by_ctrl)  # type: ignore[union-attr]
    assert all("ACT" in codec.spec_by_id(m.arbitration_id).senders for m in ctrl_frames if m.is_rx)  # type: ignore[union-attr]
    n_commands = sum(m.arbitration_id == codec.spec("CmdCurrent").frame_id for m in sent_by_ctrl)
    assert n_commands == rig.controller.summary.ticks == 200
    # What the emulator received is what the controller sent, byte for byte, in order.
    assert [bytes(m.data) for m in received_by_emu] == [bytes(m.data) for m in sent_by_ctrl[: len(received_by_emu)]]
    assert len(received_by_emu) >= len(sent_by_ctrl) - 2  # the controller's last damping frames may not be read


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_controller_replay_of_a_lockstep_log_reproduces_its_commands(tmp_path: Path, fd: bool) -> None:
    """A log of either frame layout: the replayed controller sends that layout's command frame."""
    _, ctrl, _ = _logged_lockstep_run(tmp_path, ".blf", fd=fd)
    log = read_log(ctrl.path)
    assert log.error is None
    ticks = split_ticks(log.frames, FrameCodec(), 1e-3)
    assert [t.tick for t in ticks] == list(range(200))  # numbered by the SimStep after each command
    comparison = replay_controller(
        log,
        law("paper"),
        RigParameters.paper(),
        lambda t: 0.05 if t >= 0.01 else 0.0,
        commands_path=tmp_path / "replayed.log",
    )
    assert comparison.ticks == 200 and comparison.unmatched == 0
    assert comparison.identical, comparison.format()
    assert comparison.max_abs_diff_A.max() <= comparison.resolution_A / 2
    command_id = FrameCodec().spec("CmdCurrentFd" if fd else "CmdCurrent").frame_id
    replayed = [m for m in iter_log(tmp_path / "replayed.log") if m.arbitration_id == command_id]
    assert len(replayed) == 200 and not any(m.is_rx for m in replayed)
    assert all(m.is_fd == fd for m in replayed)


def test_controller_replay_with_another_reference_reports_the_ticks_that_differ(tmp_path: Path) -> None:
    _, ctrl, _ = _logged_lockstep_run(tmp_path)
    comparison = replay_controller(
        read_log(ctrl.path), law("paper"), RigParameters.paper(), lambda t: 0.05 if t >= 0.1 else 0.0
    )
    differing = [tick for tick, _ in comparison.differing]
    assert differing and differing[0] >= 10  # the same commands until the logged step at 10 ms
    assert comparison.max_abs_diff_A.max() > 1e-3
    assert "differ by more than the codec's resolution" in comparison.format()


def test_fd_frames_carry_the_loop_with_the_positions_at_their_finer_resolution(tmp_path: Path) -> None:
    (tmp_path / "classic").mkdir()
    (tmp_path / "fd").mkdir()
    classic, _, _ = _logged_lockstep_run(tmp_path / "classic")
    fd, ctrl, _ = _logged_lockstep_run(tmp_path / "fd", fd=True)
    frames = list(iter_log(ctrl.path))
    codec = FrameCodec()
    names = {codec.spec_by_id(m.arbitration_id).name for m in frames}  # type: ignore[union-attr]
    # Both directions in the DBC's CAN FD layout: its FD messages as FD frames, the rest classic.
    assert names == set(layout_messages(codec, fd=True))
    assert all(m.is_fd == codec.spec_by_id(m.arbitration_id).is_fd for m in frames)  # type: ignore[union-attr]
    assert {m.is_fd for m in frames if not m.is_rx} == {m.is_fd for m in frames if m.is_rx} == {False, True}
    # The same loop, but for the positions: FbForcePositionFd carries them at 0.1 um (FbPosition: 1 um).
    from plant_emulator.truth import read_truth

    tables = [read_truth(rig.truth_path) for rig in (classic, fd)]
    truth = [np.column_stack(list(t.values())) for t in tables]
    x = np.column_stack([tables[1][f"x{n}"] for n in (1, 2, 3)])
    fd_id = codec.spec("FbForcePositionFd").frame_id
    decoded = [codec.decode(m.arbitration_id, bytes(m.data)).values for m in frames if m.arbitration_id == fd_id]
    received = np.array([[v[f"Position{n}"] for n in (1, 2, 3)] for v in decoded if v is not None])
    assert len(received) >= len(x)
    np.testing.assert_allclose(received[: len(x)], x, rtol=0, atol=0.5e-7 + 1e-15)
    assert not np.array_equal(truth[0], truth[1])
    theta = list(tables[0]).index("theta")
    np.testing.assert_allclose(truth[1][:, theta], truth[0][:, theta], rtol=0, atol=1e-4)


def test_a_killed_node_leaves_a_log_that_reads_back_to_its_last_flushed_frame(tmp_path: Path) -> None:
    path = tmp_path / "plant.log"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "plant_emulator",
            "-i",
            "virtual",
            "--forever",
            "--rerun",
            "none",
            "--no-truth",
            "--run-dir",
            str(tmp_path),
            "--log",
            str(path),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 120
        while not path.exists() or path.stat().st_size < 20_000:
            assert proc.poll() is None and time.monotonic() < deadline, "the emulator did not log"
            time.sleep(0.1)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    complete = path.read_bytes().count(b"\n")
    frames: list[Any] = []
    try:
        for msg in iter_log(path):
            frames.append(msg)
    except LogReadError as exc:  # only a line the kill cut short may be unreadable: the last
        assert exc.position == f"line {complete + 1}"
    assert len(frames) == complete >= 200
    assert not any(m.is_rx for m in frames)  # the emulator alone: everything it logged, it sent
    stamps = np.array([m.timestamp for m in frames])
    assert np.all(np.diff(stamps) >= 0)


def test_replay_rebuilds_the_health_monitors_events_from_the_frames(tmp_path: Path) -> None:
    from hil.faults import FaultSet, SilentChannel
    from hil.replay import replay_to_rerun
    from hil.runtime.health import HealthState
    from hil.telemetry import controller_schema, load_recording, parse_rerun_spec

    rig = make_rig(tmp_path, lockstep=True, duration_s=0.3, faults=FaultSet.of(SilentChannel(channel=1, start_s=0.1)))
    logger = BusLogger(tmp_path / "ctrl.asc")
    rig.controller.log_bus(logger)
    try:
        rig.run_lockstep()
    finally:
        for bus in rig.buses:
            bus.shutdown()
    logger.close()
    live = rig.controller.summary.health_events
    assert any(e.new is HealthState.FAILED and e.channel == 2 for e in live)
    rrd = tmp_path / "replay.rrd"
    summary = replay_to_rerun(read_log(tmp_path / "ctrl.asc"), parse_rerun_spec(f"save:{rrd}"))
    assert [(e.tick, e.channel, e.old, e.new) for e in summary.health_events] == [
        (e.tick, e.channel, e.old, e.new) for e in live
    ]
    recording = load_recording(rrd)
    events = [t for t in recording.texts if t.entity_path == "/events/controller"]
    assert [t.text for t in events] == [e.format() for e in live]
    assert [t.tick for t in events] == [e.tick for e in live]
    _, health = recording.series(controller_schema(), "health_2")
    assert health[-1] == HealthState.FAILED and health[0] == HealthState.OK
    assert summary.by_cause["ok"] == summary.frames  # every frame of the log was classified, none rejected
