"""Kill and restart on vcan0 (issue 15, item 5): real processes, SIGKILL at seeded random ticks.

Phase 1 kills the controller ``KILLS`` times; the first emulator survives them all. Each time the
emulator must enter fail-safe damping within its ``--failsafe-ticks`` of the last command, and the
restarted controller's commands, alive counters begun again, must be taken (fail-safe ends, every
channel commanded active). Phase 2 kills the emulator ``KILLS`` times. Each time the controller
must do what docs/architecture.md says it does when its actuators are lost: fail every channel
after ``--failed-after`` ticks without feedback, command damping (read back from the candump log), and end its
run cleanly once every channel has been failed for 0.5 s; a restarted emulator and controller
then close the loop again. Nothing logged is lost: every emulator's truth CSV parses to its last
row, with at least the rows it had when it was killed, and the candump log of the whole run
decodes and shows every restart (an alive counter begun again).

``KILLS`` is 1 per node here, to keep the tier short (a controller takes some 10 s to start in
the software-emulated VM); ``HIL_KILL_RESTART_KILLS=N`` asks for more (the VM passes ``HIL_*``
variables in). The 20 kills per node, and a controller that survives its actuators' restart and
re-admits them, run on the host in one process, checked to the tick (``test_kill_restart_host.py``):
in a loaded VM a controller does not see the 100 periods in a row of feedback that re-admission
asks for. Telemetry is off here (a Rerun worker takes minutes to start in the VM); the ``.rrd``
after a SIGKILL is checked on the host.
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from tests.vcan.test_two_process_loop import (
    TIMEOUT_S,
    VM_FAILSAFE_TICKS,
    VM_REALTIME_CONTROLLER,
    VM_REALTIME_EMULATOR,
    Proc,
    TruthTail,
    _no_process_outlives_its_test,  # noqa: F401 (autouse: no process outlives its test)
    announce,
    bus_recorder,
    controller,
    emulator,
    finish,
    read_csv,
    wait_commanded,
)

pytestmark = [pytest.mark.vcan, pytest.mark.timeout(3 * TIMEOUT_S)]

KILLS = int(os.environ.get("HIL_KILL_RESTART_KILLS", "1"))
SEED = 20261217
FAILED_AFTER = int(VM_REALTIME_CONTROLLER[VM_REALTIME_CONTROLLER.index("--failed-after") + 1])
CONTROLLER = (*VM_REALTIME_CONTROLLER, "--duration", "3600")
MODE_DAMPING = 1.0
RESTART_SILENCE_S = 1.0
"""Silence of one message longer than this [s] before a counter of 0 is a restart (a node takes seconds to start)."""


def wait_for(tail: TruthTail, condition: object, what: str, *procs: Proc) -> None:
    """Poll the truth file until ``condition(last_row)``; the processes must stay up meanwhile."""
    deadline = time.monotonic() + TIMEOUT_S
    while True:
        for p in procs:
            assert p.poll() is None, f"process {p.args!r} exited early:\n{p.communicate()[0]}"
        tail.update()
        if tail.last and condition(tail.last):  # type: ignore[operator]
            return
        assert time.monotonic() < deadline, what
        time.sleep(0.2)


class Rows:
    """Whole rows of an emulator's growing truth (its journal while it runs): the journal's size says how
    many, nothing is parsed (the VM has 2 CPUs)."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def count(self) -> int:
        from plant_emulator.truth import truth_rows

        try:
            return truth_rows(self.path)
        except FileNotFoundError:
            return 0

    def wait_past(self, extra: int, *procs: Proc) -> int:
        """Wait until ``extra`` more rows are written; returns the row count then."""
        target = self.count() + extra
        deadline = time.monotonic() + TIMEOUT_S
        while self.count() < target:
            for p in procs:
                assert p.poll() is None, f"process {p.args!r} exited early:\n{p.communicate()[0]}"
            assert time.monotonic() < deadline, f"{self.path}: {target} rows not reached"
            time.sleep(0.05)
        return self.count()


def commanded_active(row: dict[str, float]) -> bool:
    return all(row[f"fail_safe{n}"] == 0.0 and row[f"mode{n}"] == 0.0 for n in (1, 2, 3))


def damping_after(log_path: Path, after_s: float) -> float | None:
    """Time of the first CmdMode frame in the candump log that commands damping on every channel after
    ``after_s`` [s, the log's clock], or None."""
    import can

    from hil.wire.codec import FrameCodec

    codec = FrameCodec()  # a passive reader: its own counter state
    mode_id = codec.spec("CmdMode").frame_id
    with can.LogReader(str(log_path)) as reader:
        for msg in reader:
            if msg.arbitration_id != mode_id or msg.timestamp <= after_s:
                continue
            result = codec.decode_message(msg)
            if result.values is not None and all(result.values[f"ModeCmd{n}"] == MODE_DAMPING for n in (1, 2, 3)):
                return float(msg.timestamp)
    return None


def last_frame_time(log_path: Path, frame_id: int, before_s: float = float("inf")) -> float:
    """Time of the last frame ``frame_id`` in the candump log before ``before_s`` [s]."""
    import can

    last = float("nan")
    with can.LogReader(str(log_path)) as reader:
        for msg in reader:
            if msg.arbitration_id == frame_id and msg.timestamp < before_s:
                last = float(msg.timestamp)
    return last


def counter_restarts(log_path: Path, name: str) -> int:
    """How often a sender of ``name`` began again in the candump log.

    A sender begun again falls silent (it was killed, or it ended, and a new process had to start)
    and then sends its alive counter from 0, the first value a fresh codec sends. Both are asked
    for: a counter that merely fails to step by one would miss the restart whenever the killed
    sender's last counter was 14 (0 follows 14 on a wrap too: one run in 15).
    """
    import can

    from hil.wire.codec import FrameCodec

    spec = FrameCodec().spec(name)
    previous_s, restarts = None, 0
    with can.LogReader(str(log_path)) as reader:
        for msg in reader:
            if msg.arbitration_id == spec.frame_id and len(msg.data) == spec.length:
                counter = msg.data[1] & 0x0F
                if previous_s is not None and msg.timestamp - previous_s > RESTART_SILENCE_S and counter == 0:
                    restarts += 1
                previous_s = msg.timestamp
    return restarts


def failsafe_after(truth: dict[str, np.ndarray], row: int) -> int:
    """Command age [periods] at the first fail-safe entry at or after ``row`` (asserts there is one)."""
    entries = np.nonzero(np.diff(truth["fail_safe1"]) == 1.0)[0] + 1
    later = entries[entries >= row]
    assert later.size, f"no fail-safe entry after row {row}"
    k = int(later[0])
    skipped = int(truth["tick"][k] - truth["tick"][k - 1] - 1)
    age = int(truth["cmd_age"][k])
    assert VM_FAILSAFE_TICKS <= age <= VM_FAILSAFE_TICKS + skipped, f"fail-safe at command age {age}"
    return age


def test_either_node_killed_and_restarted_the_other_meets_its_budget(vcan_channel: str, tmp_path: Path) -> None:
    rng = np.random.default_rng(SEED)
    log_path = tmp_path / "bus.log"
    logger, recorder = bus_recorder(vcan_channel, log_path)  # candump where installed
    emu_dirs = [tmp_path / f"emulator-{i}" for i in range(KILLS + 1)]
    ctrl_dirs = [tmp_path / f"controller-{i}" for i in range(2 * KILLS + 1)]
    for d in (*emu_dirs, *ctrl_dirs):
        d.mkdir()
    started = time.monotonic()

    # Phase 1: the controller killed KILLS times; emulator 0 survives.
    emu = emulator(vcan_channel, emu_dirs[0], *VM_REALTIME_EMULATOR)
    ctrl = controller(vcan_channel, ctrl_dirs[0], *CONTROLLER, design="none-50hz")
    announce(vcan_channel, emulator=emu.pid, controller=ctrl.pid, logger=logger.pid)
    truth0 = emu_dirs[0] / "truth.csv"
    wait_commanded(truth0, 50, emu, ctrl)
    tail, rows0 = TruthTail(truth0), Rows(truth0)
    ctrl_kill_rows: list[int] = []
    for i in range(KILLS):
        ctrl_kill_rows.append(rows0.wait_past(int(rng.integers(10, 60)), emu, ctrl))  # seeded kill tick
        ctrl.kill()
        finish(ctrl, f"controller {i} (killed)")
        wait_for(tail, lambda r: r["fail_safe1"] == 1.0, f"no fail-safe after controller {i} was killed", emu)
        ctrl = controller(vcan_channel, ctrl_dirs[i + 1], *CONTROLLER, design="none-50hz")
        announce(vcan_channel, emulator=emu.pid, controller=ctrl.pid)
        wait_for(tail, commanded_active, f"controller {i + 1} did not take over", emu, ctrl)
    phase1_s = time.monotonic() - started

    # Phase 2: the emulator killed KILLS times; each time its controller ends as documented, both restart.
    emu_kill_rows: list[int] = []
    kill_times: list[float] = []
    stopped: list[dict[str, object]] = []
    for i in range(KILLS):
        emu_kill_rows.append(Rows(emu_dirs[i] / "truth.csv").wait_past(int(rng.integers(10, 60)), emu, ctrl))
        emu.kill()
        kill_times.append(time.time())  # the log's clock: the kernel's receive time, same host clock
        finish(emu, f"emulator {i} (killed)")
        out = finish(ctrl, f"controller {KILLS + i} (its actuators lost)")  # it ends by itself
        assert ctrl.returncode == 0, out
        stopped.append(json.loads((ctrl_dirs[KILLS + i] / "controller-summary.json").read_text()))
        emu = emulator(vcan_channel, emu_dirs[i + 1], *VM_REALTIME_EMULATOR)
        ctrl = controller(vcan_channel, ctrl_dirs[KILLS + i + 1], *CONTROLLER, design="none-50hz")
        announce(vcan_channel, emulator=emu.pid, controller=ctrl.pid)
        wait_for(TruthTail(emu_dirs[i + 1] / "truth.csv"), commanded_active, f"emulator {i + 1}: no loop", emu, ctrl)
    ctrl.send_signal(signal.SIGTERM)
    finish(ctrl, f"controller {2 * KILLS}")
    emu.send_signal(signal.SIGTERM)
    finish(emu, f"emulator {KILLS}")
    logger.send_signal(signal.SIGINT)
    finish(logger, recorder, 120)
    total_s = time.monotonic() - started

    # The emulator after each controller kill: fail-safe damping within --failsafe-ticks of the last command.
    truth = read_csv(truth0)
    ages = [failsafe_after(truth, row - 1) for row in ctrl_kill_rows]

    # The controller after each emulator kill: every channel failed after --failed-after ticks, then it ended.
    missing_seen = []
    for summary in stopped:
        assert "every channel failed" in str(summary["stop_reason"]), summary["stop_reason"]
        skipped_ticks = int(summary["timing"]["skipped_ticks"])  # type: ignore[index]
        last = {}
        for e in summary["health_events"]:  # type: ignore[attr-defined]
            if e["to"] == "FAILED":
                last[e["channel"]] = e
        assert set(last) == {1, 2, 3}, summary["health_events"]
        for e in last.values():
            assert e["reason"].startswith("no valid feedback for "), e
            missing = int(e["reason"].split("for ")[1].split(" ticks")[0])
            assert FAILED_AFTER <= missing <= FAILED_AFTER + skipped_ticks, e
            missing_seen.append(missing)

    # ... and commanded damping on every channel after the emulator's last frame (the candump log).
    from hil.wire.codec import FrameCodec

    fb_force = FrameCodec().spec("FbForce").frame_id
    for t_kill in kill_times:
        t_last = last_frame_time(log_path, fb_force, t_kill + 0.5)
        assert damping_after(log_path, t_last) is not None, "no damping commanded after the emulator died"

    # Nothing logged is lost: every truth file to its last row; the candump log shows every restart.
    for i, d in enumerate(emu_dirs):
        t = read_csv(d / "truth.csv")
        assert np.all(np.diff(t["tick"]) > 0), d
        if i < KILLS:
            assert len(t["tick"]) >= emu_kill_rows[i] - 1, f"emulator {i}: rows lost after its kill"
    restarts = {name: counter_restarts(log_path, name) for name in ("CmdCurrent", "FbForce")}
    assert restarts["CmdCurrent"] >= 2 * KILLS and restarts["FbForce"] >= KILLS, restarts
    print(
        f"[vcan tier] kill/restart: {KILLS} controller kill(s), fail-safe at command age {ages} periods "
        f"(budget {VM_FAILSAFE_TICKS}); {KILLS} emulator kill(s), every channel failed after {missing_seen} "
        f"ticks without feedback (budget {FAILED_AFTER}), damping commanded, the controller ended cleanly; "
        f"{len(emu_dirs)} truth files and the candump log intact (counter restarts {restarts}); "
        f"phase 1 {phase1_s:.0f} s, total {total_s:.0f} s"
    )
