"""The gateway: two buses, every frame forwarded from one to the other through a :class:`FaultInjector`.

Two ways to drive it, one pipeline:

:class:`TickGateway`
    In one process, on the co-scheduled clock of :func:`hil.runtime.together.run_together`:
    pumped after each node's tick with that tick, so the faults see tick x period, never
    wall time. The nodes keep their latencies (a command of tick k reaches the emulator for
    tick k+1, feedback of tick k the controller in tick k).
:class:`BusGateway`
    Between two python-can buses (``hil fiu``: e.g. the controller on vcan0, the emulator on
    vcan1), a reader thread per bus. Its clock is ``realtime`` (wall time since the first
    frame of the controller side) or ``lockstep``: the tick of the last ``SimStep`` /
    ``SimAck`` that crossed it, so a lockstep run with faults is as deterministic as one
    without (frames held for later ticks leave right after the frame that starts their tick).

Every injected event goes to a :class:`FaultEventLog`: a JSON-lines file and a Rerun event queue
(the controller's in one process; ``hil fiu`` has a publisher of its own, with its counts, see
:mod:`hil.fiu.telemetry`).
"""

from __future__ import annotations

import json
import math
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import IO, Any, Protocol

import can

from hil.fiu.faults import Frame, Side, Wire
from hil.fiu.injector import FaultInjector, InjectedEvent
from hil.wire.codec import BitLayout

SIM_STEP_ID, SIM_ACK_ID = 0x7F0, 0x7F1
"""The lockstep handshake's identifiers (the DBC's ``SimStep`` and ``SimAck``; checked on construction)."""


def to_frame(msg: can.Message) -> Frame:
    remote = bool(msg.is_remote_frame)
    return Frame(
        int(msg.arbitration_id),
        b"" if remote else bytes(msg.data or b""),
        bool(msg.is_extended_id),
        remote,
        bool(msg.is_fd),
        int(msg.dlc) if remote else 0,
    )


def to_message(frame: Frame) -> can.Message:
    if frame.is_remote_frame:
        return can.Message(
            arbitration_id=frame.arbitration_id,
            is_extended_id=frame.is_extended_id,
            is_remote_frame=True,
            dlc=frame.remote_dlc,
            check=False,
        )
    return can.Message(
        arbitration_id=frame.arbitration_id,
        is_extended_id=frame.is_extended_id,
        is_fd=frame.is_fd,
        data=frame.data,
        check=False,  # a DLC fault sends what it was told, 0 bytes included
    )


def _send(bus: Any, frame: Frame) -> bool:
    """Write ``frame``; False when the bus refused it (a full queue, a frame it cannot carry): counted by the
    caller, the gateway goes on."""
    try:
        bus.send(to_message(frame))
    except Exception:  # any refusal of a bus write is counted, never the end of the gateway
        return False
    return True


class EventSink(Protocol):
    def __call__(self, events: Sequence[InjectedEvent]) -> None: ...


class FaultEventLog:
    """Where the injected events go: a JSON-lines file (one object a line, flushed with each batch)
    and any number of further sinks (a Rerun event queue: :func:`event_queue_sink`).

    Parameters
    ----------
    path : Path, optional
        The JSON-lines file (None: none).
    sinks : sequence of callables
        Each gets every batch of events.
    """

    def __init__(self, path: Path | None = None, sinks: Sequence[EventSink] = ()) -> None:
        self.path = path
        self._file: IO[str] | None = path.open("w", encoding="utf-8") if path is not None else None
        self.sinks = list(sinks)
        self.written = 0

    def write(self, events: Sequence[InjectedEvent]) -> None:
        if not events:
            return
        if self._file is not None:
            self._file.write("".join(json.dumps(e.as_dict(), separators=(",", ":")) + "\n" for e in events))
            self._file.flush()
        for sink in self.sinks:
            sink(events)
        self.written += len(events)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
        for sink in self.sinks:
            close = getattr(sink, "close", None)
            if close is not None:
                close()


def event_queue_sink(post: Callable[[int, float, str], None]) -> EventSink:
    """A sink posting each event's text to a node's event queue (``EventQueue.post(tick, time_s, text)``)."""

    def sink(events: Sequence[InjectedEvent]) -> None:
        for e in events:
            post(e.tick, e.time_s, e.text())

    return sink


@dataclass
class GatewaySummary:
    """What the gateway did in one run."""

    received: dict[str, int] = field(default_factory=dict)
    """Frames read from each side."""
    released: dict[str, int] = field(default_factory=dict)
    """Frames written towards each side."""
    actions: dict[str, int] = field(default_factory=dict)
    """Fault actions by name (``drop``, ``bit_flip``...)."""
    events: int = 0
    tx_errors: int = 0
    """Writes a bus refused (counted, the gateway goes on)."""
    held_at_end: int = 0
    """Delayed frames still held when the run ended (never sent)."""
    last_tick: int = 0
    stop_reason: str = ""
    idle_faults: list[str] = field(default_factory=list)
    """Faults that acted on no frame in the run (``FaultInjector.idle_faults``): a plan that did nothing."""

    def as_dict(self) -> dict[str, Any]:
        """Every field, JSON-ready."""
        return asdict(self)

    def format(self) -> str:
        acts = ", ".join(f"{k} {v}" for k, v in sorted(self.actions.items())) or "none"
        return (
            f"fiu: frames in {self.received}, out {self.released}; actions: {acts}; events {self.events}, "
            f"bus write errors {self.tx_errors}, held at end {self.held_at_end}, last tick {self.last_tick}"
            + (f"; {self.stop_reason}" if self.stop_reason else "")
            + (f"\nfiu: faults that acted on no frame: {'; '.join(self.idle_faults)}" if self.idle_faults else "")
        )


def _summary(injector: FaultInjector, log: FaultEventLog | None, tx_errors: int, tick: int) -> GatewaySummary:
    return GatewaySummary(
        received={s.value: n for s, n in injector.received.items()},
        released={s.value: n for s, n in injector.released.items()},
        actions=dict(sorted(injector.counts.items())),
        events=0 if log is None else log.written,
        tx_errors=tx_errors,
        held_at_end=injector.pending,
        last_tick=tick,
        idle_faults=injector.idle_faults(),
    )


class FrameEnd(Protocol):
    """One side's frame I/O in one process (:class:`hil.wire.loopback.LoopbackIO`)."""

    def send(self, msg: can.Message) -> None: ...

    def poll(self) -> can.Message | None: ...


class TickGateway:
    """The gateway inside one process, pumped by the co-scheduled clock (see the module docstring).

    Parameters
    ----------
    injector : FaultInjector
    controller_end, emulator_end : FrameEnd
        The gateway's end of the controller's channel and of the emulator's.
    period_s : float
        The loop period [s]: the faults' time is tick x period.
    log : FaultEventLog, optional
    """

    def __init__(
        self,
        injector: FaultInjector,
        controller_end: FrameEnd,
        emulator_end: FrameEnd,
        *,
        period_s: float,
        log: FaultEventLog | None = None,
    ) -> None:
        self.injector = injector
        self.ends = {Side.CONTROLLER: controller_end, Side.EMULATOR: emulator_end}
        self.period_s = period_s
        self.log = log
        self.tx_errors = 0
        self.tick = 0

    def pump(self, tick: int) -> None:
        """Take every frame waiting on both sides, then send what is due at ``tick``."""
        injector = self.injector
        t_s = tick * self.period_s
        self.tick = tick
        for side, end in self.ends.items():
            poll = end.poll
            while (msg := poll()) is not None:
                if not msg.is_error_frame:  # a gateway forwards data and remote frames, not a bus's error frames
                    injector.receive(side, to_frame(msg), tick, t_s)
        for side, frame in injector.advance(tick, t_s):
            if not _send(self.ends[side], frame):
                self.tx_errors += 1
        if self.log is not None:
            self.log.write(injector.take_events())

    def __call__(self, tick: int) -> None:
        self.pump(tick)

    def summary(self) -> GatewaySummary:
        return _summary(self.injector, self.log, self.tx_errors, self.tick)


class LockstepTicks:
    """The lockstep tick from the handshake frames that cross the gateway.

    ``SimStep(k)`` (controller side) and ``SimAck(k)`` (emulator side) put the clock at tick k;
    a reset step and its acknowledgement (``SimReset`` / ``SimResetDone``, tick field = a nonce)
    at tick 0.
    """

    def __init__(self, wire: Wire) -> None:
        codec = wire.codec
        step, ack = codec.spec("SimStep"), codec.spec("SimAck")
        if (step.frame_id, ack.frame_id) != (SIM_STEP_ID, SIM_ACK_ID):
            raise ValueError("the DBC's SimStep / SimAck identifiers are not the gateway's")
        self._layouts = {
            SIM_STEP_ID: (step, _layout(wire, "SimStep"), "SimStepTick", "SimReset"),
            SIM_ACK_ID: (ack, _layout(wire, "SimAck"), "SimAckTick", "SimResetDone"),
        }

    def tick_of(self, frame: Frame) -> int | None:
        """The tick ``frame`` starts, or None when it is no handshake frame (or not a readable one)."""
        entry = self._layouts.get(frame.arbitration_id)
        if entry is None:
            return None
        spec, layout, tick_name, reset_name = entry
        if len(frame.data) != spec.length:
            return None
        raw = layout.unpack(frame.data)
        if spec.signal(reset_name).to_si(raw[reset_name]) >= 0.5:
            return 0
        value = spec.signal(tick_name).to_si(raw[tick_name])
        return int(value) if math.isfinite(value) else None


def _layout(wire: Wire, name: str) -> BitLayout:
    return wire.layout(name)


class BusGateway:
    """The gateway between two python-can buses (see the module docstring).

    Parameters
    ----------
    injector : FaultInjector
    controller_bus, emulator_bus : can.BusABC
        The two buses (they must be different channels, or the gateway hears its own frames).
    clock : {"realtime", "lockstep"}
    period_s : float
        The loop period [s] (lockstep: the time of tick k is k x period; realtime: the tick is time // period).
    log : FaultEventLog, optional
    duration_s : float, optional
        End after this much of the gateway's time.
    idle_exit_s : float, optional
        End when no frame came for this long [s wall time], once frames have come.
    telemetry : callable, optional
        Called with (tick, time, injector) after each step (:class:`hil.fiu.telemetry.FiuTelemetry`).
    """

    def __init__(
        self,
        injector: FaultInjector,
        controller_bus: can.BusABC,
        emulator_bus: can.BusABC,
        *,
        clock: str = "realtime",
        period_s: float = 1e-3,
        log: FaultEventLog | None = None,
        duration_s: float | None = None,
        idle_exit_s: float | None = None,
        telemetry: Callable[[int, float, FaultInjector], None] | None = None,
    ) -> None:
        if clock not in ("realtime", "lockstep"):
            raise ValueError(f"clock must be 'realtime' or 'lockstep', got {clock!r}")
        self.injector = injector
        self.buses = {Side.CONTROLLER: controller_bus, Side.EMULATOR: emulator_bus}
        self.clock = clock
        self.period_s = period_s
        self.log = log
        self.duration_s = duration_s
        self.idle_exit_s = idle_exit_s
        self.telemetry = telemetry
        self.ticks = LockstepTicks(injector.wire) if clock == "lockstep" else None
        self.tx_errors = 0
        self.read_errors = 0
        self._stop = threading.Event()
        self._inbox: queue.SimpleQueue[tuple[Side, can.Message]] = queue.SimpleQueue()
        self._t0: float | None = None
        self._tick = 0
        self._t_s = 0.0

    def stop(self) -> None:
        """End the run (safe from a signal handler or another thread)."""
        self._stop.set()

    def _reader(self, side: Side) -> None:
        bus, inbox, stop = self.buses[side], self._inbox, self._stop
        while not stop.is_set():
            try:
                msg = bus.recv(0.1)
            except (can.CanError, OSError, ValueError):  # a bad read is counted; the gateway goes on
                self.read_errors += 1
                time.sleep(0.01)
                continue
            if msg is not None and not msg.is_error_frame:
                inbox.put((side, msg))

    def _now_realtime(self) -> None:
        if self._t0 is not None:
            self._t_s = time.monotonic() - self._t0
            self._tick = math.floor(self._t_s / self.period_s + 1e-9)

    def _send_due(self) -> None:
        for side, frame in self.injector.advance(self._tick, self._t_s):
            if not _send(self.buses[side], frame):
                self.tx_errors += 1

    def run(self) -> GatewaySummary:
        """Forward until :meth:`stop`, the duration or the idle exit; returns the summary."""
        readers = [threading.Thread(target=self._reader, args=(side,), daemon=True) for side in Side]
        for reader in readers:
            reader.start()
        injector, inbox = self.injector, self._inbox
        last_frame = time.monotonic()
        seen_any = False
        reason = "stopped"
        try:
            while not self._stop.is_set():
                if self.clock == "realtime":
                    due = injector.next_due_s()
                    timeout = 0.05 if due is None or self._t0 is None else min(0.05, max(0.0, due - self._t_s))
                else:
                    timeout = 0.1
                try:
                    side, msg = inbox.get(timeout=timeout) if timeout > 0 else inbox.get_nowait()
                except queue.Empty:
                    side, msg = None, None
                if msg is None:
                    if seen_any and self.idle_exit_s is not None and time.monotonic() - last_frame > self.idle_exit_s:
                        reason = f"no frame for {self.idle_exit_s:g} s"
                        break
                else:
                    seen_any, last_frame = True, time.monotonic()
                    if self._t0 is None and side is Side.CONTROLLER:
                        self._t0 = time.monotonic()
                if self.clock == "realtime":
                    self._now_realtime()
                frame = None if msg is None or side is None else to_frame(msg)
                if frame is not None and side is not None:
                    injector.receive(side, frame, self._tick, self._t_s)
                self._send_due()
                if frame is not None and self.ticks is not None:
                    tick = self.ticks.tick_of(frame)
                    if tick is not None and tick != self._tick:
                        self._tick, self._t_s = tick, tick * self.period_s
                        self._send_due()  # held for this tick: out right after the frame that started it
                if self.log is not None:
                    self.log.write(injector.take_events())
                if self.telemetry is not None:
                    self.telemetry(self._tick, self._t_s, injector)
                if self.duration_s is not None and self._t_s >= self.duration_s:
                    reason = f"duration {self.duration_s:g} s reached"
                    break
        finally:
            self._stop.set()
            for reader in readers:
                reader.join(1.0)
        summary = _summary(injector, self.log, self.tx_errors, self._tick)
        summary.stop_reason = reason
        return summary


class InProcessFiu:
    """The gateway between two in-process channels, for :func:`hil.runtime.together.run_together`.

    The controller gets :attr:`controller_bus`, the emulator :attr:`emulator_bus` (two
    :class:`~hil.wire.loopback.LoopbackBus` channels); :attr:`gateway` holds the other end of each
    and is the ``gateway`` argument of ``run_together``.

    Parameters
    ----------
    injector : FaultInjector
    channel : str
        Prefix of the two channels' names (unique in the process).
    period_s : float
        The loop period [s].
    log : FaultEventLog, optional
    """

    def __init__(
        self, injector: FaultInjector, *, channel: str, period_s: float, log: FaultEventLog | None = None
    ) -> None:
        from hil.wire.loopback import LoopbackBus, LoopbackIO

        self.controller_bus = LoopbackBus(f"{channel}-controller")
        self.emulator_bus = LoopbackBus(f"{channel}-emulator")
        self._ends = (LoopbackBus(f"{channel}-controller"), LoopbackBus(f"{channel}-emulator"))
        self.gateway = TickGateway(
            injector, LoopbackIO(self._ends[0]), LoopbackIO(self._ends[1]), period_s=period_s, log=log
        )

    def shutdown(self) -> None:
        for bus in (self.controller_bus, self.emulator_bus, *self._ends):
            bus.shutdown()
        if self.gateway.log is not None:
            self.gateway.log.close()
