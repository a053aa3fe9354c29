"""Fuzzing at scale: random and mutated frames through both nodes' full tick on the in-process bus.

:func:`fuzz_rig` builds the controller (:class:`~hil.runtime.controller_node.ControllerNode`)
and the plant emulator (:class:`~plant_emulator.node.EmulatorNode`) on one
:class:`~hil.wire.loopback.LoopbackBus` channel, closes the loop between them as ``hil run``
does (one clock, the emulator's tick then the controller's), and puts a third bus on the
channel, the fuzzer's: every tick it sends ``frames_per_tick`` :class:`~hil.fuzz.frames.FuzzFrame`
s, which both nodes receive with their own traffic and read in their ticks, through their
receive paths, health monitor or fail-safe, law and sends. The fuzzer's bus also hears the
nodes' genuine frames: they are the pool the mutations start from.

Each node's :class:`~hil.rig.frames.RxPath` is a :class:`TallyingRxPath`: the node's own
receive path, whose classification of each fuzz frame is also tallied by mutation. So
"every frame classified and counted" is checked, not assumed: per node the tallies add up
to the frames sent. Ticks run back to back (no wall clock): the figure is frames/s of
both full ticks. An exception escaping a tick is caught here, counted and its first
traceback kept; the run goes on (a real loop would have died).

Not run in the test suite at scale: ``hil fuzz --frames 1000000`` is the benchmark.
"""

from __future__ import annotations

import math
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from hil.fuzz.frames import MUTATIONS, FrameMutator, FuzzFrame
from hil.params import RigParameters
from hil.rig.clock import TickTiming
from hil.rig.frames import COMMAND_ORDER, FEEDBACK_ORDER, RxFrame, RxPath
from hil.wire.codec import FrameCodec, RxStatus
from hil.wire.kernels import RX_STATUSES
from hil.wire.loopback import LoopbackBus

STATUS_NAMES: tuple[str, ...] = tuple(s.value for s in RX_STATUSES)

CONTROLLER_USES: tuple[str, ...] = (*FEEDBACK_ORDER, "HeartbeatAct", "SimAck")
"""Messages whose values the controller acts on (:meth:`~hil.rig.frames.Feedback.accept`)."""
EMULATOR_USES: tuple[str, ...] = (*COMMAND_ORDER, "SimStep")
"""Messages whose values the emulator acts on (:meth:`~hil.rig.frames.Commands.accept`; SimStep only in lockstep)."""


class TallyingRxPath(RxPath):
    """A node's receive path (:class:`RxPath`'s classification, unchanged) that also tallies the fuzz frames.

    ``tally[mutation][code]``: fuzz frames of ``mutation`` classified as ``RX_STATUSES[code]``;
    ``accepted_by_message[name]``: fuzz frames accepted (ok or skipped) as message ``name``.

    :meth:`RxPath.drain` inlines the kernel call for the common case; here every frame goes through
    :meth:`RxPath.take` (its ``_classify``, which the wire's tests hold to the same results), so that
    each is seen: the same classification and counts, a little slower.
    """

    def __init__(self, codec: FrameCodec) -> None:
        super().__init__(codec)
        self.tally: dict[str, list[int]] = {m: [0] * len(RX_STATUSES) for m in MUTATIONS}
        self.accepted_by_message: dict[str, int] = {}

    def _classify(self, msg: can.Message) -> tuple[int, RxFrame | None]:
        code, frame = super()._classify(msg)
        if type(msg) is FuzzFrame:
            self.tally[msg.mutation][code] += 1
            if frame is not None:
                self.accepted_by_message[frame[0]] = self.accepted_by_message.get(frame[0], 0) + 1
        return code, frame

    def drain(
        self, poll: Callable[[], can.Message | None], accept: Callable[[RxFrame, float], bool], budget: int
    ) -> int:
        return self.drain_each(poll, accept, budget)  # through take: every frame seen here

    @property
    def classified(self) -> int:
        """Fuzz frames classified so far."""
        return sum(sum(row) for row in self.tally.values())


@dataclass
class NodeFuzzResult:
    """What one node made of the fuzz frames."""

    name: str
    classified: int = 0
    """Fuzz frames its receive path classified (must equal the frames sent)."""
    by_status: dict[str, int] = field(default_factory=dict)
    """Fuzz frames by classification (``RxStatus`` value)."""
    by_mutation: dict[str, dict[str, int]] = field(default_factory=dict)
    """Fuzz frames by mutation, then classification (zeros left out)."""
    accepted_by_message: dict[str, int] = field(default_factory=dict)
    """Fuzz frames accepted, by the message they passed for (the node uses only some: see ``uses``)."""
    uses: tuple[str, ...] = ()
    """The messages whose values the node acts on (the others it accepts and ignores)."""
    escaped: int = 0
    """Exceptions that escaped its tick (must be 0)."""
    first_traceback: str = ""
    ticks: int = 0
    frames_total: dict[str, int] = field(default_factory=dict)
    """Its codec's counts: the fuzz frames and the peer's genuine frames together."""
    state: dict[str, Any] = field(default_factory=dict)
    """What the node did about it (health events, fail-safe entries, ...)."""

    @property
    def accepted(self) -> int:
        return self.by_status.get(RxStatus.OK.value, 0) + self.by_status.get(RxStatus.SKIPPED.value, 0)


@dataclass
class FuzzResult:
    """The outcome of :func:`fuzz_rig`."""

    frames: int
    seed: int
    frames_per_tick: int
    made: dict[str, int]
    """Frames made, by mutation."""
    nodes: list[NodeFuzzResult]
    wall_s: float
    """Wall time of the fuzz loop (ticks and frame making; not the set-up) [s]."""

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else math.nan

    @property
    def escaped(self) -> int:
        return sum(n.escaped for n in self.nodes)

    @property
    def all_classified(self) -> bool:
        return all(n.classified == self.frames for n in self.nodes)

    def as_dict(self) -> dict[str, Any]:
        return {
            "frames": self.frames,
            "seed": self.seed,
            "frames_per_tick": self.frames_per_tick,
            "wall_s": self.wall_s,
            "frames_per_s": self.frames_per_s,
            "escaped_exceptions": self.escaped,
            "made": self.made,
            "nodes": [
                {
                    "name": n.name,
                    "classified": n.classified,
                    "accepted": n.accepted,
                    "by_status": n.by_status,
                    "by_mutation": n.by_mutation,
                    "accepted_by_message": n.accepted_by_message,
                    "uses": list(n.uses),
                    "escaped": n.escaped,
                    "first_traceback": n.first_traceback,
                    "ticks": n.ticks,
                    "frames_total": n.frames_total,
                    "state": n.state,
                }
                for n in self.nodes
            ],
        }

    def format(self) -> str:
        lines = [
            f"hil fuzz: {self.frames} frames (seed {self.seed}, {self.frames_per_tick} a tick) through both nodes' "
            f"ticks in {self.wall_s:.1f} s: {self.frames_per_s:,.0f} frames/s",
            f"  escaped exceptions: {self.escaped}",
            "  made: " + ", ".join(f"{k} {v}" for k, v in self.made.items()),
        ]
        for n in self.nodes:
            ok = "all" if n.classified == self.frames else f"ONLY {n.classified} of {self.frames}"
            used = sum(v for k, v in n.accepted_by_message.items() if k in n.uses)
            lines.append(
                f"  {n.name}: {ok} classified in {n.ticks} ticks; accepted {n.accepted}, of them {used} "
                f"as a message it acts on ({', '.join(n.uses)})"
            )
            lines.append("    " + ", ".join(f"{k} {v}" for k, v in n.by_status.items() if v))
            lines.append("    " + ", ".join(f"{k} {v}" for k, v in n.state.items()))
            if n.first_traceback:
                lines.append("    first escaped exception:\n" + n.first_traceback)
        return "\n".join(lines)


def _node_result(
    name: str, rx: TallyingRxPath, node: Any, escaped: int, first: str, uses: tuple[str, ...]
) -> NodeFuzzResult:
    by_status = dict.fromkeys(STATUS_NAMES, 0)
    by_mutation: dict[str, dict[str, int]] = {}
    for mutation, row in rx.tally.items():
        by_mutation[mutation] = {STATUS_NAMES[code]: n for code, n in enumerate(row) if n}
        for code, n in enumerate(row):
            by_status[STATUS_NAMES[code]] += n
    return NodeFuzzResult(
        name=name,
        classified=rx.classified,
        by_status=by_status,
        by_mutation=by_mutation,
        accepted_by_message=dict(sorted(rx.accepted_by_message.items())),
        uses=uses,
        escaped=escaped,
        first_traceback=first,
        ticks=int(node.summary.timing.ticks),
        frames_total={s.value: int(v) for s, v in node.codec.counts.items()},
    )


def fuzz_rig(
    frames: int,
    *,
    seed: int = 0,
    frames_per_tick: int = 16,
    params: RigParameters | None = None,
    progress: Callable[[int], None] | None = None,
) -> FuzzResult:
    """Send ``frames`` fuzz frames through both nodes' full ticks (see the module docstring).

    Parameters
    ----------
    frames : int
        Fuzz frames to send (each is read by both nodes).
    seed : int
        Seed of the frame stream and of the sensor noise.
    frames_per_tick : int
        Fuzz frames sent before each tick (both nodes read at most 64 frames a tick).
    params : RigParameters, optional
        Default: the paper's rig.
    progress : callable, optional
        Told the frames sent so far, about every 100,000.

    Returns
    -------
    FuzzResult

    Raises
    ------
    ValueError
        If ``frames`` < 0 or ``frames_per_tick`` is not in 1..48.
    """
    from hil.control.registry import design_law, make_law, settings_for_law
    from hil.rig.node import warm_up_kernels
    from hil.runtime.controller_node import ControllerConfig, ControllerNode
    from plant_emulator.model import Plant
    from plant_emulator.node import EmulatorConfig, EmulatorNode
    from plant_emulator.sensors import SensorConfig, SensorModel

    if frames < 0:
        raise ValueError(f"frames must be >= 0, got {frames}")
    if not 1 <= frames_per_tick <= 48:
        raise ValueError(f"frames_per_tick must be in 1..48 (a tick reads 64 frames at most), got {frames_per_tick}")
    params = params or RigParameters.paper()
    period_s = 1e-3
    channel = f"hil-fuzz-{id(object())}"
    ctrl_bus, emu_bus, fuzz_bus = LoopbackBus(channel), LoopbackBus(channel), LoopbackBus(channel)
    quiet: Callable[[str], None] = lambda line: None  # noqa: E731 (a failed send is counted, not printed)
    settings = settings_for_law("paper")  # the rig's command latency, as every node
    law = make_law("paper", design_law("paper", params, period_s, settings).design)
    controller = ControllerNode(
        ctrl_bus,
        law,
        params,
        lambda t_s: 0.05 if t_s >= 0.01 else 0.0,
        ControllerConfig(control_period_s=period_s, duration_s=None, spin_s=0.0, stop_after_all_failed_s=None),
        log=quiet,
    )
    emulator = EmulatorNode(
        emu_bus,
        Plant(params),
        SensorModel(params, SensorConfig.ideal(), seed),
        EmulatorConfig(control_period_s=period_s, spin_s=0.0),
        log=quiet,
    )
    rx = {"controller": TallyingRxPath(controller.codec), "plant emulator": TallyingRxPath(emulator.codec)}
    controller.rx, emulator.rx = rx["controller"], rx["plant emulator"]
    mutator = FrameMutator(controller.codec, seed)
    valid: dict[int, can.Message] = {}
    heard = fuzz_bus.queue
    escaped = {"controller": 0, "plant emulator": 0}
    first = {"controller": "", "plant emulator": ""}

    def run_tick(name: str, tick_body: Callable[[TickTiming], bool], tt: TickTiming) -> None:
        try:
            tick_body(tt)
        except Exception:  # the finding this benchmark exists to count
            escaped[name] += 1
            if not first[name]:
                first[name] = traceback.format_exc()

    warm_up_kernels()
    emulator.start_realtime(replay_overruns=False)
    controller.start_realtime()
    send, next_frame = fuzz_bus.send, mutator.next_frame
    sent = tick = 0
    next_report = 100_000
    started = time.perf_counter()
    try:
        while True:
            n = min(frames_per_tick, frames - sent)
            for _ in range(n):
                send(next_frame(valid))
            sent += n
            # Deadline now (perf_counter): every frame sent so far belongs to this period.
            tt = TickTiming(tick, time.perf_counter(), 0.0, 0)
            run_tick("plant emulator", emulator.realtime_tick, tt)
            run_tick("controller", controller.realtime_tick, tt)
            tick += 1
            while heard:  # the nodes' genuine frames: the latest of each identifier is the pool
                msg = heard.popleft()
                valid[msg.arbitration_id] = msg
            if progress is not None and sent >= next_report:
                progress(sent)
                next_report += 100_000
            if sent >= frames and all(r.classified >= frames for r in rx.values()):
                break
            if sent >= frames and tick > frames // frames_per_tick + 1000:
                break  # frames left unread after 1000 more ticks: reported as not classified
        wall_s = time.perf_counter() - started
        controller.finish()
        emulator.finish()
    finally:
        for bus in (ctrl_bus, emu_bus, fuzz_bus):
            bus.shutdown()
    results = [
        _node_result(name, rx[name], node, escaped[name], first[name], uses)
        for name, node, uses in (
            ("controller", controller, CONTROLLER_USES),
            ("plant emulator", emulator, EMULATOR_USES),
        )
    ]
    cs, es = controller.summary, emulator.summary
    results[0].state = {
        "health events": len(controller.monitor.events),
        "channels healthy at the end": int(np.count_nonzero(controller.monitor.healthy)),
        "rx budget exhausted": cs.rx_budget_exhausted,
        "tx errors": cs.frames.get("tx_error", 0),
    }
    results[1].state = {
        "fail-safe entries": es.failsafe_entries,
        "fail-safe exits": es.failsafe_exits,
        "rx budget exhausted": es.rx_budget_exhausted,
        "tx errors": es.frames.get("tx_error", 0),
    }
    return FuzzResult(frames, seed, frames_per_tick, dict(mutator.made), results, wall_s)
