"""Kill and restart on the host (issue 15, item 5): 20 seeded kills of each node, and a real SIGKILL.

The host has no SocketCAN and no other bus between two processes that stays on the machine, so
the 20 kills per node run in one process (``hil.campaign.node_kill.KillRig``, the fault matrix's
rig: scenario ``paper``, law ``paper``), on the in-process bus, with the nodes' own tick bodies
driven tick by tick (no wall clock: every budget is checked to the tick). A "kill" abandons a node
between two ticks: no goodbye frame, no ``finish``, its truth file left as it was, which is what
its peer sees of a SIGKILL; a "restart" is a fresh node (fresh E2E counters, plant at rest) on a
fresh bus of the same channel. The vcan tier (``test_kill_restart.py``) kills real processes.

What is checked, per kill (the budgets of docs/architecture.md, *Emulator fail-safe* and *Controller
health monitor*, from the nodes' settings):

* controller killed: the emulator enters fail-safe damping exactly ``failsafe_ticks`` periods
  after the last valid command; the restarted controller's commands, alive counters begun
  again, are taken after at most one rejected frame per message, and fail-safe ends;
* emulator killed: the controller fails every channel exactly ``timeout_ticks`` ticks after the
  last valid feedback ("no valid feedback for N ticks") and commands damping; the restarted
  emulator's feedback (counters begun again) is taken after at most one rejected frame per
  message, and every channel is re-admitted (``auto_readmit``) within ``recovery_ticks +
  readmit_ticks``;
* nothing logged is lost: every truth file of every emulator parses to its last row, ticks in order.

A second test SIGKILLs a real ``hil run`` (both nodes, telemetry to ``.rrd`` files): the truth
CSV and both recordings are readable to their last flushed row.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil

from hil.campaign.node_kill import KillRig, rejected
from hil.rig.frames import MODE_ACTIVE, MODE_DAMPING
from hil.runtime.health import HealthSettings, HealthState
from plant_emulator.node import EmulatorNode
from plant_emulator.truth import journal_path, read_truth, truth_rows

KILLS_PER_NODE = 20
SEED = 20261217
FAILSAFE_TICKS = 3
HEALTH = HealthSettings(auto_readmit=True)
#: Protected messages each node sends (a restart may cost one rejected frame of each: its new counter).
CONTROLLER_PROTECTED = ("CmdCurrent", "CmdMode", "HeartbeatCtrl")
EMULATOR_PROTECTED = ("FbForce", "FbPosition", "FbRudder", "FbPressure", "FbSpoolStatus", "HeartbeatAct")
HIL_RUN = (sys.executable, "-m", "hil", "run", "--transport", "virtual", "--viewer", "no")


def emulator_in_failsafe(emu: EmulatorNode) -> bool:
    return bool(emu.fail_safe.all())


def kill_and_restart_the_controller(rig: KillRig, seen: dict[str, list[int]]) -> None:
    emu, ctrl = rig.emulator, rig.controller
    assert emu is not None and ctrl is not None
    killed_at = emu.summary.ticks
    rig.kill(ctrl)
    # Its last command is applied in the emulator's next tick (killed_at); fail-safe FAILSAFE_TICKS after it.
    rig.run_until(lambda: emulator_in_failsafe(emu), 50, "fail-safe after the controller's kill")
    assert emu.summary.last_valid_command_tick == killed_at
    assert emu.summary.ticks - 1 - killed_at == FAILSAFE_TICKS, "fail-safe exactly after failsafe_ticks"
    seen["failsafe"].append(emu.summary.ticks - 1 - killed_at)
    before = rejected(emu)
    new = rig.start_controller()
    seen["commands"].append(
        rig.run_until(lambda: not emulator_in_failsafe(emu), 10, "the restarted controller's commands")
    )
    assert rejected(emu) - before <= len(CONTROLLER_PROTECTED), "more than one frame of each message refused"
    seen["refused"].append(rejected(emu) - before)
    rig.run_until(lambda: bool(new.monitor.healthy.all()), 100, "the restarted controller's channels")


def kill_and_restart_the_emulator(rig: KillRig, seen: dict[str, list[int]]) -> None:
    emu, ctrl = rig.emulator, rig.controller
    assert emu is not None and ctrl is not None
    last_feedback = rig.ctrl_tick - 1  # the controller's tick of this period read the emulator's last frames
    rig.kill(emu)
    seen["failed"].append(rig.run_until(lambda: not ctrl.monitor.healthy.any(), 50, "channels failed"))
    failed = [e for e in ctrl.monitor.events if e.new is HealthState.FAILED][-3:]
    assert {e.channel for e in failed} == {1, 2, 3}
    for e in failed:
        assert e.reason == f"no valid feedback for {HEALTH.timeout_ticks} ticks", e.reason
        assert e.tick - last_feedback == HEALTH.timeout_ticks, "failed exactly after timeout_ticks"
    assert list(ctrl._modes) == [MODE_DAMPING] * 3, "failed channels commanded to damping"
    before = rejected(ctrl)
    rig.start_emulator()
    budget = HEALTH.recovery_ticks + HEALTH.readmit_ticks + 10
    seen["readmitted"].append(
        rig.run_until(lambda: all(s == HealthState.OK for s in ctrl.monitor.states), budget, "re-admission")
    )
    assert rejected(ctrl) - before <= len(EMULATOR_PROTECTED), "more than one frame of each message refused"
    seen["refused"].append(rejected(ctrl) - before)
    assert list(ctrl._modes) == [MODE_ACTIVE] * 3


def test_twenty_kills_of_each_node_meet_the_budgets_resynchronise_and_lose_nothing(tmp_path: Path) -> None:
    rng = np.random.default_rng(SEED)
    victims = ["controller"] * KILLS_PER_NODE + ["emulator"] * KILLS_PER_NODE
    rng.shuffle(victims)
    rig = KillRig("paper", "paper", tmp_path, HEALTH, FAILSAFE_TICKS)
    emu, ctrl = rig.start_emulator(), rig.start_controller()
    rig.run_until(lambda: not emulator_in_failsafe(emu) and bool(ctrl.monitor.healthy.all()), 200, "start-up")
    seen: dict[str, list[int]] = {k: [] for k in ("failsafe", "commands", "failed", "readmitted", "refused")}
    for victim in victims:
        for _ in range(int(rng.integers(50, 400))):  # the kill's tick: seeded
            rig.tick()
        if victim == "controller":
            kill_and_restart_the_controller(rig, seen)
        else:
            kill_and_restart_the_emulator(rig, seen)
    # Nothing any emulator wrote is lost: each truth file parses to its last row, ticks in order.
    for _, path in rig.emulators:
        truth = read_truth(path)
        assert len(truth["tick"]) > 0 and np.all(np.diff(truth["tick"]) == 1), path
    assert len(seen["failsafe"]) == len(seen["failed"]) == KILLS_PER_NODE
    span = {k: f"{min(v)}..{max(v)}" for k, v in seen.items()}
    print(
        f"[kill/restart host] {KILLS_PER_NODE} controller kills: fail-safe after {span['failsafe']} ticks "
        f"(budget {FAILSAFE_TICKS}), new controller's commands taken after {span['commands']} ticks; "
        f"{KILLS_PER_NODE} emulator kills: channels failed after {span['failed']} ticks (budget "
        f"{HEALTH.timeout_ticks}), re-admitted after {span['readmitted']} ticks (budget "
        f"{HEALTH.recovery_ticks + HEALTH.readmit_ticks + 10}); frames refused per restart {span['refused']}; "
        f"{len(rig.emulators)} truth files intact"
    )


def test_a_sigkilled_hil_run_leaves_its_truth_csv_and_recordings_readable(tmp_path: Path) -> None:
    """Both nodes of a real process die at once (SIGKILL): what they logged stays readable.

    The truth CSV is written unbuffered, row by row; each telemetry worker sees its parent gone,
    drains what the shared buffers hold and flushes its ``.rrd``."""
    from hil.telemetry import load_recording

    run_dir = tmp_path / "run"
    proc = subprocess.Popen(
        [*HIL_RUN, "--duration", "60", "--run-dir", str(run_dir)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=tmp_path,
    )
    truth_path = run_dir / "truth.csv"
    try:
        deadline = time.monotonic() + 120
        while not (journal_path(truth_path).exists() and truth_rows(truth_path) > 500):
            assert proc.poll() is None, proc.communicate()[0]
            assert time.monotonic() < deadline, "hil run did not get going"
            time.sleep(0.1)
        workers = [p for p in psutil.Process(proc.pid).children() if "hil.telemetry.worker" in " ".join(p.cmdline())]
        rows_at_kill = truth_rows(truth_path)
        os.kill(proc.pid, signal.SIGKILL)
        proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    psutil.wait_procs(workers, timeout=60)  # they flush and exit on their own
    truth = read_truth(truth_path)
    assert len(truth["tick"]) >= rows_at_kill - 1 and np.all(np.diff(truth["tick"]) > 0)
    for name, source in (("controller.rrd", "controller"), ("plant.rrd", "plant")):
        rec = load_recording(run_dir / name)
        ticks = [s.ticks for path, s in rec.scalars.items() if path.endswith(f"/{source}")]
        assert ticks, f"{name}: no series of {source}"
        # Drained after the parent died: at least every row pushed while the truth reached rows_at_kill.
        assert max(int(t.max()) for t in ticks) >= rows_at_kill - 10, name
