"""Node kills in the fault matrix: either node abandoned between two ticks, its peer's reaction measured.

Both nodes run on one in-process channel with their own tick bodies, driven tick by tick (no wall
clock, so every budget is measured to the tick), as ``tests/vcan/test_kill_restart_host.py`` runs
its 20 kills per node. A *kill* abandons a node between two ticks: no goodbye frame, no ``finish``,
its bus closed and its truth file left as it was (what the peer sees of a SIGKILL); a *restart* is
a fresh node (fresh E2E counters, plant at rest for an emulator) on the same channel. The vcan tier
(``tests/vcan/test_kill_restart.py``) kills real processes; the figures here are the peer's reaction
in ticks, which an in-process kill measures exactly.

Per kill: ticks from the kill to the peer's documented state (the emulator's fail-safe damping
after ``failsafe_ticks`` periods without a valid command; the controller's failed channels after
``timeout_ticks`` ticks without valid feedback, commanding damping), the frames the restarted node
lost to its peer's sequence check, the ticks until the loop was whole again, and the truth rows
each emulator wrote against the ticks it ran.
"""

from __future__ import annotations

import itertools
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hil.rig.clock import TickTiming
from hil.rig.frames import MODE_DAMPING
from hil.runtime.health import HealthSettings, HealthState
from hil.wire.codec import RxStatus

REJECTED_SEQUENCE = (RxStatus.REPEATED, RxStatus.WRONG_SEQUENCE)


class NodeKillError(RuntimeError):
    """The peer did not reach its documented state within the measurement's limit (a finding, with the ticks)."""


@dataclass
class KillRig:
    """Both nodes of scenario ``scenario_ref`` with ``law`` on one in-process channel, ticked by hand; either
    can be abandoned (:meth:`kill`) and a fresh one started. Each emulator writes its truth CSV into
    ``work_dir`` (``emulators``: node and path, in start order)."""

    scenario_ref: str
    law: str
    work_dir: Path
    health: HealthSettings
    failsafe_ticks: int
    channel: str = field(default_factory=lambda: f"campaign-kill-{uuid.uuid4().hex[:8]}")
    controller: Any = None
    emulator: Any = None
    ctrl_tick: int = 0
    emulators: list[tuple[Any, Path]] = field(default_factory=list)
    dead: list[Any] = field(default_factory=list)

    def __post_init__(self) -> None:
        from hil.campaign.setup import rig_setup as _setup

        s = _setup(self.scenario_ref, self.law, None)
        if s.design is None:
            raise ValueError(f"law {self.law} on {self.scenario_ref}: {s.refused}")
        self.setup = s

    def start_controller(self) -> Any:
        from hil.control.registry import make_law
        from hil.runtime.controller_node import ControllerConfig, ControllerNode
        from hil.wire.loopback import LoopbackBus

        s = self.setup
        config = ControllerConfig(
            control_period_s=s.sim.control_period_s,
            duration_s=None,
            spin_s=0.0,
            health=self.health,
            stop_after_all_failed_s=None,
        )
        node = ControllerNode(
            LoopbackBus(self.channel),
            make_law(self.law, s.design),
            s.sim.params,
            s.sim.reference,
            config,
            log=lambda line: None,
        )
        node.start_realtime()
        self.controller, self.ctrl_tick = node, 0
        return node

    def start_emulator(self) -> Any:
        from hil.wire.loopback import LoopbackBus
        from plant_emulator.model import Plant
        from plant_emulator.node import EmulatorConfig, EmulatorNode
        from plant_emulator.sensors import SensorConfig, SensorModel
        from plant_emulator.truth import TruthWriter

        s = self.setup
        path = self.work_dir / f"truth-{len(self.emulators)}.csv"
        node = EmulatorNode(
            LoopbackBus(self.channel),
            Plant(s.sim.params),
            SensorModel(s.sim.params, SensorConfig.ideal(), len(self.emulators) + 1),
            EmulatorConfig(control_period_s=s.sim.control_period_s, spin_s=0.0, failsafe_ticks=self.failsafe_ticks),
            truth=TruthWriter(path),
            log=lambda line: None,
        )
        node.start_realtime(replay_overruns=False)
        self.emulator = node
        self.emulators.append((node, path))
        return node

    def kill(self, node: Any) -> None:
        """Abandon ``node`` between ticks: it sends nothing more, nothing of it is finished or flushed."""
        node.bus.shutdown()
        self.dead.append(node)  # kept referenced: no finaliser closes its truth file
        if node is self.controller:
            self.controller = None
        else:
            self.emulator = None

    def tick(self) -> None:
        """One period: the emulator's tick, then the controller's (as ``hil run`` co-schedules them)."""
        if self.emulator is not None:
            emu = self.emulator
            # The period's deadline is now (perf_counter): every frame sent so far belongs to it.
            if not emu.realtime_tick(TickTiming(emu.summary.ticks, time.perf_counter(), 0.0, 0)):
                raise NodeKillError(f"the emulator ended its run at tick {emu.summary.ticks}")
        if self.controller is not None:
            period = self.setup.sim.control_period_s
            if not self.controller.realtime_tick(TickTiming(self.ctrl_tick, self.ctrl_tick * period, 0.0, 0)):
                raise NodeKillError(f"the controller ended its run at tick {self.ctrl_tick}")
            self.ctrl_tick += 1

    def run_until(self, condition: Any, limit: int, what: str) -> int:
        """Tick until ``condition()``; returns the ticks it took (:class:`NodeKillError` past ``limit``)."""
        for n in range(1, limit + 1):
            self.tick()
            if condition():
                return n
        raise NodeKillError(f"{what}: not within {limit} ticks")

    def shutdown(self) -> None:
        for node in (self.controller, self.emulator):
            if node is not None:
                node.bus.shutdown()
        for node, _ in self.emulators:
            if node.truth is not None:
                node.truth.close()


def rejected(node: Any) -> int:
    """Frames ``node`` refused as a repeated or out-of-sequence counter (what a peer's restart costs)."""
    return sum(int(node.codec.counts[s]) for s in REJECTED_SEQUENCE)


def _truth_rows(path: Path) -> int:
    """Whole rows of a run's truth: its CSV once closed, else its journal (a partly written last row is
    not counted), as ``plant_emulator.truth.read_truth`` reads them."""
    from plant_emulator.truth import truth_rows

    try:
        return truth_rows(path)
    except FileNotFoundError:  # no row written yet
        return 0


def run_node_kills(
    victims: tuple[str, ...],
    kills: int,
    *,
    scenario_ref: str = "sine",
    law: str = "paper-diag",
    seed: int = 20261217,
    failsafe_ticks: int = 3,
) -> list[dict[str, Any]]:
    """Kill each victim ``kills`` times at seeded ticks (50..400 ticks apart) and restart it; one row per victim.

    Returns
    -------
    list of dict
        Per victim: the peer's reaction latencies (list, ticks), its budget, the frames refused per restart,
        the ticks until the loop was whole again, truth rows against emulator ticks.
    """
    health = HealthSettings(auto_readmit=True)  # a restarted emulator's channels come back (as the rig's test)
    rng = np.random.default_rng(seed)
    order = [v for v in victims for _ in range(kills)]
    rng.shuffle(order)
    seen: dict[str, dict[str, list[int]]] = {v: {"latency": [], "refused": [], "whole": []} for v in victims}
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="hil-node-kill-") as tmp:
        rig = KillRig(scenario_ref, law, Path(tmp), health, failsafe_ticks)
        try:
            emu, ctrl = rig.start_emulator(), rig.start_controller()
            rig.run_until(lambda: not emu.fail_safe.any() and bool(ctrl.monitor.healthy.all()), 200, "start-up")
            for victim in order:
                for _ in range(int(rng.integers(50, 400))):
                    rig.tick()
                if victim == "controller":
                    _kill_controller(rig, seen["controller"])
                else:
                    _kill_emulator(rig, seen["emulator"])
            for _ in range(5):
                rig.tick()
            tick_counts = [(int(node.summary.ticks), path) for node, path in rig.emulators]
        finally:
            rig.shutdown()
        rows_vs_ticks = [(_truth_rows(path), ticks) for ticks, path in tick_counts]
    wall_s = time.perf_counter() - started
    out = []
    for victim in victims:
        s = seen[victim]
        budget = failsafe_ticks if victim == "controller" else health.timeout_ticks
        out.append(
            {
                "victim": victim,
                "kills": len(s["latency"]),
                "latency_ticks": s["latency"],
                "budget_ticks": budget,
                "within_budget": all(x <= budget for x in s["latency"]),
                "state": (
                    "emulator: fail-safe, every channel damping"
                    if victim == "controller"
                    else "controller: every channel failed ('no valid feedback'), damping commanded"
                ),
                "refused_per_restart": s["refused"],
                "whole_again_ticks": s["whole"],
                "truth_rows": sum(r for r, _ in rows_vs_ticks),
                "emulator_ticks": sum(t for _, t in rows_vs_ticks),
                "truth_files": len(rows_vs_ticks),
                "truth_files_short": sum(1 for r, t in rows_vs_ticks if r != t),
                "law": law,
                "scenario": scenario_ref,
                "wall_s": wall_s,
            }
        )
    return out


def _kill_controller(rig: KillRig, seen: dict[str, list[int]]) -> None:
    emu, ctrl = rig.emulator, rig.controller
    assert emu is not None and ctrl is not None
    killed_at = int(emu.summary.ticks)  # its last command is applied in the emulator's next tick
    rig.kill(ctrl)
    rig.run_until(lambda: bool(emu.fail_safe.all()), 50, "fail-safe after the controller's kill")
    seen["latency"].append(int(emu.summary.ticks) - 1 - killed_at)
    before = rejected(emu)
    rig.start_controller()
    seen["whole"].append(rig.run_until(lambda: not emu.fail_safe.any(), 50, "the restarted controller's commands"))
    seen["refused"].append(rejected(emu) - before)
    new = rig.controller
    rig.run_until(lambda: bool(new.monitor.healthy.all()), 200, "the restarted controller's channels")


def _kill_emulator(rig: KillRig, seen: dict[str, list[int]]) -> None:
    emu, ctrl = rig.emulator, rig.controller
    assert emu is not None and ctrl is not None
    last_feedback = rig.ctrl_tick - 1  # the controller's tick of this period read the emulator's last frames
    rig.kill(emu)
    rig.run_until(lambda: not ctrl.monitor.healthy.any(), 50, "channels failed after the emulator's kill")
    failed = [e for e in ctrl.monitor.events if e.new is HealthState.FAILED][-3:]
    seen["latency"].append(max(e.tick for e in failed) - last_feedback)
    if list(ctrl._modes) != [MODE_DAMPING] * 3:
        raise NodeKillError("the controller did not command damping on its failed channels")
    before = rejected(ctrl)
    rig.start_emulator()
    budget = ctrl.config.health.recovery_ticks + ctrl.config.health.readmit_ticks + 50
    seen["whole"].append(
        rig.run_until(lambda: all(s == HealthState.OK for s in ctrl.monitor.states), budget, "re-admission")
    )
    seen["refused"].append(rejected(ctrl) - before)


def run_process_kill(work_dir: Path, *, rows_before_kill: int = 500, start_timeout_s: float = 180.0) -> dict[str, Any]:
    """SIGKILL a real ``hil run`` (both nodes in one process, telemetry to ``.rrd`` files) once its truth CSV
    has ``rows_before_kill`` rows; what its logs hold afterwards.

    Both nodes die at once, so no peer reacts: this row measures what a SIGKILL costs the logs (the truth
    CSV, written row by row, and the two recordings, drained by their telemetry workers once the parent
    is gone), against the rows the truth file had when the signal was sent.

    Raises
    ------
    NodeKillError
        ``hil run`` ended or did not get going before the kill.
    """
    import os
    import signal
    import subprocess
    import sys

    import psutil

    from hil.telemetry import load_recording

    run_dir = work_dir / "run"
    truth_path = run_dir / "truth.csv"
    command = [sys.executable, "-m", "hil", "run", "--transport", "virtual", "--viewer", "no"]
    proc = subprocess.Popen(
        [*command, "--duration", "120", "--run-dir", str(run_dir)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=work_dir,
    )
    workers: list[Any] = []
    try:
        deadline = time.monotonic() + start_timeout_s
        while _truth_rows(truth_path) <= rows_before_kill:
            if proc.poll() is not None:
                raise NodeKillError(f"hil run ended before the kill: {proc.communicate()[0][-2000:]}")
            if time.monotonic() > deadline:
                raise NodeKillError(f"hil run wrote no {rows_before_kill} truth rows within {start_timeout_s:g} s")
            time.sleep(0.05)
        workers = [p for p in psutil.Process(proc.pid).children() if "hil.telemetry.worker" in " ".join(p.cmdline())]
        rows_at_kill = _truth_rows(truth_path)
        os.kill(proc.pid, signal.SIGKILL)
        proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    psutil.wait_procs(workers, timeout=60)  # they see the parent gone, drain and flush on their own
    from plant_emulator.truth import read_truth

    rows_after = _truth_rows(truth_path)
    ticks = [int(t) for t in read_truth(truth_path)["tick"]]
    recordings: dict[str, int | None] = {}
    unreadable: dict[str, str] = {}
    for name, source in (("controller.rrd", "controller"), ("plant.rrd", "plant")):
        try:
            rec = load_recording(run_dir / name)
        except (OSError, ValueError) as exc:  # unreadable: that is the finding
            recordings[name] = None
            unreadable[name] = str(exc)
            continue
        series = [s.ticks for path, s in rec.scalars.items() if path.endswith(f"/{source}")]
        recordings[name] = max(int(t.max()) for t in series) if series else None
    return {
        "victim": "hil run (both nodes, one process): SIGKILL",
        "returncode": proc.returncode,
        "truth_rows_at_kill": rows_at_kill,
        "truth_rows_readable": rows_after,
        "truth_last_tick": ticks[-1] if ticks else None,
        "truth_ticks_increasing": all(b > a for a, b in itertools.pairwise(ticks)),
        # the realtime loop on a loaded host skips ticks (overruns): those have no row
        "truth_tick_gaps": sum(1 for a, b in itertools.pairwise(ticks) if b > a + 1),
        "recordings_last_tick": recordings,
        "recordings_unreadable": unreadable,
    }


__all__ = ["KillRig", "NodeKillError", "rejected", "run_node_kills", "run_process_kill"]
