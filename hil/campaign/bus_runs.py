"""Bus faults in campaign runs: ``hil fiu`` faults on the frame path of a lockstep run, in one process.

``hil sim`` carries no frames (docs/fiu.md, "hil sim has no bus faults"), so a campaign's bus fault
cases run where the frames are: the controller and the plant emulator in their lockstep roles
(threads), each on its own in-process channel, and the fault insertion unit's
:class:`~hil.fiu.gateway.BusGateway` between them on its lockstep clock (the tick of the last
``SimStep`` / ``SimAck`` that crossed it). The faults then act by tick, whatever the host's speed:
the same case and seed give the same events and the same rudder, which is what makes a campaign's
bus rows reproducible.

Each node reads through a :class:`RecordingRxPath`: its own receive path, whose classification
is unchanged, noting the tick of every frame it did not take as ``ok``. With the controller's
health events and the emulator's truth file (its fail-safe columns) that is what a bus row needs:
which check saw the fault first, how many ticks after the fault's start, and what the
rig did about it (:func:`bus_row`).
"""

from __future__ import annotations

import itertools
import tempfile
import threading
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from hil.campaign.bus_cases import DETECTION_BUDGET_TICKS, BusCase, read_bus_case
from hil.fiu.gateway import BusGateway, FaultEventLog, GatewaySummary
from hil.fiu.injector import FaultInjector
from hil.fiu.plan import FaultPlan
from hil.rig.frames import RxFrame, RxPath
from hil.runtime.health import HealthSettings, HealthState
from hil.wire.buslog import BusLogger
from hil.wire.kernels import OK, RX_STATUSES

_channels = itertools.count()

# What each receive-path status says about a frame, and the check that said it.
_CHECK_OF_STATUS: dict[str, str] = {
    "bad_crc": "E2E CRC",
    "bad_length": "length check",
    "unknown_id": "identifier check",
    "id_type_mismatch": "identifier check",
    "repeated": "E2E counter (repeated)",
    "wrong_sequence": "E2E counter (sequence)",
    "skipped": "E2E counter (gap counted as lost)",
    "not_data": "frame type check",
}


def _plausibility_confirmations() -> tuple[tuple[str, str, int], ...]:
    """``(reason prefix, monitor name, confirmation ticks)`` of the health monitor's plausibility checks."""
    from hil.campaign.monitors import _MONITORS, confirmation_ticks

    return tuple(
        (prefix, name, confirmation_ticks(group, status=name.startswith("actuator status")))
        for prefix, name, group in _MONITORS
        if group
    )


_PLAUSIBILITY_CONFIRMATION = _plausibility_confirmations()


class RecordingRxPath(RxPath):
    """A node's receive path (:class:`RxPath`'s classification and counts, unchanged) that notes the tick
    of every frame it did not classify ``ok``.

    Parameters
    ----------
    codec : FrameCodec
        The node's codec (its counts are the node's).
    tick : callable
        The node's current tick (the tick the frames being read belong to).
    """

    def __init__(self, codec: Any, tick: Callable[[], int]) -> None:
        super().__init__(codec)
        self.tick_of_node = tick
        self.noted: list[tuple[int, int, str]] = []
        """``(tick, arbitration id, status)`` of each frame not taken as ``ok``."""

    def take(self, msg: can.Message) -> RxFrame | None:
        code, frame = self._classify(msg)
        status = RX_STATUSES[code]
        self._counts[status] += 1
        if code != OK:
            self.noted.append((self.tick_of_node(), int(msg.arbitration_id), status.value))
        return frame

    def drain(
        self, poll: Callable[[], can.Message | None], accept: Callable[[RxFrame, float], bool], budget: int
    ) -> int:
        return self.drain_each(poll, accept, budget)  # through take: every frame seen here


@dataclass
class LockstepRun:
    """What one lockstep run with bus faults left: both nodes, the gateway's events and counts, the truth."""

    controller: Any  # ControllerNode
    emulator: Any  # EmulatorNode
    events: list[dict[str, Any]]
    gateway: GatewaySummary
    truth: dict[str, np.ndarray]
    truth_rows: int
    controller_rx: RecordingRxPath
    emulator_rx: RecordingRxPath
    period_s: float
    reference: Callable[[float], float]
    wall_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)


def _read_truth(path: Path) -> tuple[dict[str, np.ndarray], int]:
    """The run's truth (the CSV once closed, else the journal: ``plant_emulator.truth.read_truth``) and its rows."""
    from plant_emulator.truth import read_truth

    truth = read_truth(path)
    rows = len(truth["tick"])
    return (truth if rows else {}), rows


def _frames_in_log(path: Path) -> int:
    """Frames a bus log file reads back (python-can's reader of its format)."""
    with can.LogReader(path) as reader:
        return sum(1 for _ in reader)


def run_lockstep_faulted(
    plan: FaultPlan,
    *,
    scenario_ref: str = "sine",
    law: str = "paper-diag",
    duration_s: float = 0.6,
    health: HealthSettings | None = None,
    work_dir: Path | None = None,
) -> LockstepRun:
    """Run the controller, the emulator and the gateway (lockstep clock, ``plan``'s faults) in one process.

    The law is designed as the campaign designs it (:func:`hil.campaign.setup.rig_setup`: the scenario's
    parameters and settings, the rig's command latency), and the emulator applies each command at that
    latency (``command_latency_substeps``), as ``hil sim`` and the scenario rows do.

    Parameters
    ----------
    plan : FaultPlan
        The bus faults (times in s of the lockstep clock, tick x period).
    scenario_ref, law : str
        Packaged scenario (its reference and rig) and law name.
    duration_s : float
        Run length [s].
    health : HealthSettings, optional
        The controller's health monitor (default: the rig's).
    work_dir : Path, optional
        Where the truth CSV and the event log go (default: a temporary folder, removed).
    """
    import time

    from hil.campaign.setup import rig_setup as _setup
    from hil.control.registry import make_law
    from hil.runtime.controller_node import ControllerConfig, ControllerNode
    from hil.wire.loopback import LoopbackBus
    from plant_emulator.latency import latency_substeps
    from plant_emulator.model import Plant
    from plant_emulator.node import EmulatorConfig, EmulatorNode
    from plant_emulator.sensors import SensorConfig, SensorModel
    from plant_emulator.truth import TruthWriter

    s = _setup(scenario_ref, law, duration_s)
    if s.design is None:
        raise ValueError(f"law {law} on {scenario_ref}: {s.refused}")
    period_s = s.sim.control_period_s
    params = s.sim.params
    tmp = None
    if work_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="hil-bus-case-")
        work_dir = Path(tmp.name)
    try:
        channel = f"campaign-bus-{next(_channels)}-{uuid.uuid4().hex[:6]}"
        ctrl_bus, gw_ctrl = LoopbackBus(f"{channel}-c"), LoopbackBus(f"{channel}-c")
        emu_bus, gw_emu = LoopbackBus(f"{channel}-e"), LoopbackBus(f"{channel}-e")
        events_path, truth_path = work_dir / "fiu-events.jsonl", work_dir / "truth.csv"
        gateway = BusGateway(
            FaultInjector(plan.faults, seed=plan.seed),
            gw_ctrl,
            gw_emu,
            clock="lockstep",
            period_s=period_s,
            log=FaultEventLog(events_path),
        )
        plant = Plant(params)
        emulator = EmulatorNode(
            emu_bus,
            plant,
            SensorModel(params, SensorConfig.ideal(), 1),
            EmulatorConfig(
                control_period_s=period_s,
                lockstep=True,
                idle_exit_s=2.0,
                spin_s=0.0,
                command_latency_substeps=latency_substeps(s.design.settings.command_latency_s, plant.substep_s),
            ),
            truth=TruthWriter(truth_path),
            log=lambda line: None,
        )
        controller = ControllerNode(
            ctrl_bus,
            make_law(law, s.design),
            params,
            s.sim.reference,
            ControllerConfig(
                control_period_s=period_s,
                lockstep=True,
                duration_s=duration_s,
                spin_s=0.0,
                health=health or HealthSettings(),
            ),
            log=lambda line: None,
        )
        # each node logs every frame it sends and reads (candump text, as `--log` writes it), read back below
        logs = {"controller": BusLogger(work_dir / "controller.log"), "emulator": BusLogger(work_dir / "emulator.log")}
        controller.log_bus(logs["controller"])
        emulator.log_bus(logs["emulator"])
        ctrl_rx = RecordingRxPath(controller.codec, lambda: int(controller.summary.timing.ticks))
        emu_rx = RecordingRxPath(emulator.codec, lambda: int(emulator.summary.timing.ticks))
        controller.rx, emulator.rx = ctrl_rx, emu_rx
        summaries: list[GatewaySummary] = []
        fiu_thread = threading.Thread(target=lambda: summaries.append(gateway.run()), daemon=True)
        emu_thread = threading.Thread(target=emulator.run, daemon=True)
        started = time.perf_counter()
        fiu_thread.start()
        emu_thread.start()
        try:
            controller.run()
        finally:
            emulator.stop()
            emu_thread.join(10)
            gateway.stop()
            fiu_thread.join(10)
            if gateway.log is not None:
                gateway.log.close()
            for bus in (ctrl_bus, gw_ctrl, emu_bus, gw_emu):
                bus.shutdown()
            log_stats = {name: log.close() for name, log in logs.items()}
        wall_s = time.perf_counter() - started
        logged = {name: _frames_in_log(stats.path) for name, stats in log_stats.items()}
        if not summaries:
            raise RuntimeError(f"the gateway of {plan.source} did not finish within 10 s of the run's end")
        import json

        events = [json.loads(line) for line in events_path.read_text().splitlines()]
        truth, truth_rows = _read_truth(truth_path)
        return LockstepRun(
            controller,
            emulator,
            events,
            summaries[0],
            truth,
            truth_rows,
            ctrl_rx,
            emu_rx,
            period_s,
            s.sim.reference,
            wall_s,
            extra={
                "logged": logged,
                "log_dropped": {name: stats.dropped for name, stats in log_stats.items()},
            },
        )
    finally:
        if tmp is not None:
            tmp.cleanup()


def _first(values: Sequence[tuple[int, str, str]]) -> tuple[int, str, str] | None:
    return min(values, key=lambda v: v[0]) if values else None


def bus_row(case: BusCase | None, run: LockstepRun, *, start_s: float) -> dict[str, Any]:
    """The fault matrix row of one lockstep run (``case`` None: the fault-free run, measured from ``start_s``).

    Detection is the first tick, from the fault's start (or its first logged action, when that is earlier),
    at which the rig noticed it: a receiver counted a frame as not ``ok`` (which check: :data:`_CHECK_OF_STATUS`), the
    controller's health monitor moved a channel out of OK (its reason), or the emulator went to
    fail-safe. The latency counts ticks from there (a frame crosses in one tick: feedback of tick k+1
    passes the gateway in its tick k). Costs are over ``start_s`` to the end of the run.
    """
    from hil.campaign.monitors import _monitor

    period = run.period_s
    events = run.events
    first_event = min((e["tick"] for e in events), default=None)
    start_tick = round(start_s / period)
    # A fault touches its first frame at its start; some log that later (a reorder logs the overtaking frame,
    # not the hold): what the rig noticed counts from the earlier of the two.
    since = start_tick if first_event is None else min(first_event, start_tick)
    ctrl, emu = run.controller, run.emulator
    # (tick, monitor, what it did) of everything the rig noticed from the fault's start on
    noticed: list[tuple[int, str, str]] = []
    rejected = {"controller": 0, "emulator": 0}
    lost_counted = {"controller": 0, "emulator": 0}
    for node, rx in (("controller", run.controller_rx), ("emulator", run.emulator_rx)):
        for tick, _frame_id, status in rx.noted:
            if tick < since:
                continue
            if status == "skipped":
                lost_counted[node] += 1
            else:
                rejected[node] += 1
            noticed.append((tick, f"{node}: {_CHECK_OF_STATUS.get(status, status)}", status))
    health = [e for e in ctrl.summary.health_events if e.tick >= since]
    for e in health:
        if e.new is not HealthState.OK:
            name = _monitor(f"channel {e.channel}: {e.reason}")[0]
            noticed.append((e.tick, f"controller health: {name}", e.new.name.lower()))
    failsafe_tick = None
    truth = run.truth
    if truth and "fail_safe1" in truth:
        fs = np.vstack([truth[f"fail_safe{n}"] for n in (1, 2, 3)]).max(axis=0) > 0.5
        ticks = truth["tick"].astype(int)
        entered = np.flatnonzero(fs[1:] & ~fs[:-1]) + 1
        entered = entered[ticks[entered] >= since]
        if entered.size:
            failsafe_tick = int(ticks[entered[0]])
            noticed.append((failsafe_tick, "emulator: command timeout (fail-safe)", "failsafe"))
    failed = [e for e in health if e.new is HealthState.FAILED]
    first = _first(noticed) if case is not None else None
    latency = None if first is None or first_event is None else first[0] - since
    # A plausibility monitor has its own documented confirmation (checks on its feedback group's frames); the
    # frame-stream budget is issue 15's. Both + 1 for feedback: the frame's tick across the gateway.
    budget = DETECTION_BUDGET_TICKS
    if first is not None and first[1].startswith("controller health: "):
        confirm = next(
            (c for prefix, name, c in _PLAUSIBILITY_CONFIRMATION if first[1].endswith(name)),
            None,
        )
        if confirm is not None:
            budget = confirm + 1
    suspect_ticks = sum(1 for e in health if e.new is HealthState.SUSPECT)
    n_rejected: int = sum(rejected.values())
    n_lost: int = sum(lost_counted.values())
    parts = []
    if failed:
        channels = sorted({e.channel for e in failed})
        parts.append(
            f"channels {', '.join(map(str, channels))} failed, damping"
            if len(channels) > 1
            else f"channel {channels[0]} failed, damping"
        )
    if failsafe_tick is not None:
        parts.append("actuators in fail-safe (damping)")
    if not parts and suspect_ticks:
        parts.append(f"channel(s) suspect {suspect_ticks} time(s), then OK")
    if n_rejected:
        parts.append("frames rejected (counted)")
    if not parts and n_lost:
        parts.append("gap counted as lost, data used")
    if case is not None and not ctrl.summary.stop_reason.startswith("duration"):
        parts.append(f"run ended early: {ctrl.summary.stop_reason}")
    if case is None:
        action, detected = "-", "-"
    elif first_event is None:
        action, detected = "the fault never acted", "-"
    elif parts:
        judged = bool(failed) or failsafe_tick is not None or suspect_ticks > 0 or n_rejected > 0
        action, detected = "; ".join(parts), "yes" if judged else "counted only"
    else:
        action, detected = "accepted: not detected", "**no** (finding)"
    # costs over the fault's window (start_s to the end of the run)
    tracking = spread = None
    if truth and "theta" in truth:
        t = truth["t"]
        inside = t >= start_s - 1e-9
        if inside.any():
            ref = np.array([run.reference(float(x)) for x in t[inside]])
            tracking = float(np.max(np.abs(truth["theta"][inside] - ref)))
            force = np.vstack([truth[f"F{n}"][inside] for n in (1, 2, 3)])
            spread = float(np.max(force.max(axis=0) - force.min(axis=0)))
    gw = run.gateway
    # frames: what each node sent (the gateway read it), what the gateway delivered, what the peer read
    sent_fb, sent_cmd = gw.received.get("emulator", 0), gw.received.get("controller", 0)
    delivered_fb, delivered_cmd = gw.released.get("controller", 0), gw.released.get("emulator", 0)
    read_fb = sum(v for k, v in ctrl.codec.counts.items())
    read_cmd = sum(v for k, v in emu.codec.counts.items())
    return {
        "fault": "fault-free" if case is None else case.name,
        "kind": "none" if case is None else case.kind,
        "target": "-" if case is None else case.target,
        "start_s": start_s,
        "first_action_tick": first_event,
        "fault_actions": len(events),
        "actions": dict(sorted(gw.actions.items())),
        "detected": detected,
        "monitor": first[1] if first is not None else "-",
        "latency_ticks": latency,
        "budget_ticks": budget,
        "within_budget": None if latency is None else latency <= budget,
        "action": action,
        "rejected": rejected,
        "counted_lost": lost_counted,
        "channels_failed": len({e.channel for e in failed}),
        "failsafe_tick": failsafe_tick,
        "tracking_max_rad": tracking,
        "peak_force_spread_N": spread,
        "controller_ticks": int(ctrl.summary.ticks),
        "truth_rows": int(run.truth_rows),
        "frames_sent": {"feedback": sent_fb, "commands": sent_cmd},
        "frames_delivered": {"feedback": delivered_fb, "commands": delivered_cmd},
        "frames_read": {"feedback": read_fb, "commands": read_cmd},
        # what each node's bus log holds, read back, against what it sent and read
        "logged": run.extra.get("logged", {}),
        "log_expected": {"controller": sent_cmd + read_fb, "emulator": sent_fb + read_cmd},
        "controller_frames": {k.value: int(v) for k, v in ctrl.codec.counts.items() if v},
        "emulator_frames": {k.value: int(v) for k, v in emu.codec.counts.items() if v},
        "stop_reason": ctrl.summary.stop_reason,
        "wall_s": run.wall_s,
    }


def run_bus_case(
    case: BusCase | None, *, scenario_ref: str, law: str, duration_s: float, start_s: float = 0.2
) -> dict[str, Any]:
    """One bus fault case (None: the fault-free lockstep run) in :func:`run_lockstep_faulted`, as its row."""
    plan = FaultPlan(() if case is None else case.faults, seed=0 if case is None else case.seed, source="campaign")
    run = run_lockstep_faulted(plan, scenario_ref=scenario_ref, law=law, duration_s=duration_s)
    row = bus_row(case, run, start_s=start_s if case is None else case.start_s)
    row["law"], row["scenario"] = law, scenario_ref
    return row


__all__ = [
    "DETECTION_BUDGET_TICKS",
    "BusCase",
    "LockstepRun",
    "RecordingRxPath",
    "bus_row",
    "read_bus_case",
    "run_bus_case",
    "run_lockstep_faulted",
]
