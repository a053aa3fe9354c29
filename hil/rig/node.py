"""One node skeleton under both nodes: one tick body, driven by a pluggable clock.

A node (:class:`RigNode`) is a tick body, :meth:`RigNode.tick`, and a clock that says when
the next tick is due. As in PX4's lockstep scheduler, lockstep is only a clock; the tick body
is the same in both modes:

realtime   :class:`RealtimeClock`: absolute deadlines on the wall clock
           (:class:`~hil.rig.clock.FixedRateClock`); the tick reads its frames itself, at most
           ``max_rx_per_tick`` of them.
lockstep   the ``SimStep``/``SimAck`` handshake. The controller leads (:class:`LockstepLeader`):
           after its tick k it hands period k to the emulator with ``SimStep(k)``, and its tick
           k+1 is due when ``SimAck(k+1)`` arrives. The emulator follows
           (:class:`LockstepFollower`): its tick k is due when ``SimStep(k)`` arrives, and it
           answers with the feedback of tick k+1 and ``SimAck(k+1)``. The frames that arrive
           while a lockstep clock waits are the tick's frames: the tick reads none itself.

A clock tells the tick body two things (:class:`NodeClock`): whether the tick reads its frames
(``reads_frames``) and what to do once the tick's frames are sent (``hand_over``: None in
realtime). The skeleton holds what both nodes share: the run (warm-up, start, loop, end),
counted sends, the stop request, the run length, the merge of the codec's frame counts into
the summary, and the loop's timing bookkeeping.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any, ClassVar, Generic, Protocol, TypeVar, cast

import can

from hil.rig.clock import FixedRateClock, LoopTiming, TickTiming
from hil.rig.frames import Commands, Feedback, NodeTx, RxPath
from hil.wire.codec import FrameCodec
from hil.wire.raw_socketcan import frame_io

if TYPE_CHECKING:
    from hil.wire.buslog import BusLogger


def warm_up_kernels() -> dict[str, float]:
    """:func:`hil.jit.warm_up`: compile (or load from the cache) every kernel imported so far.

    Imported here, when a run starts, not with this module: numba takes half a second to import,
    which ``--help`` and a node's construction need not pay (a module that defines kernels
    imports it anyway).
    """
    from hil import jit

    return jit.warm_up()


class StartupTimeoutError(TimeoutError):
    """The peer did not show up at start-up (no feedback from the actuators, no lockstep reset answer)."""


class LockstepTimeoutError(TimeoutError):
    """A lockstep peer did not answer a step in time."""


class NodeConfig(Protocol):
    """What the skeleton reads of a node's configuration (both nodes' config dataclasses have it)."""

    @property
    def control_period_s(self) -> float: ...

    @property
    def duration_s(self) -> float | None: ...

    @property
    def lockstep(self) -> bool: ...

    @property
    def spin_s(self) -> float: ...

    @property
    def lockstep_timeout_s(self) -> float: ...


@dataclass
class NodeSummary:
    """What both nodes report at the end of a run."""

    ticks: int = 0
    stop_reason: str = ""
    timing: LoopTiming = field(default_factory=LoopTiming.new)
    frames: dict[str, int] = field(default_factory=dict)
    """The codec's receive counts by cause, and ``tx_error`` (sends that failed)."""
    rx_budget_exhausted: int = 0
    """Ticks that hit ``max_rx_per_tick`` (a flooded bus)."""

    def fields_for_json(self) -> dict[str, Any]:
        """Every field by its name, ``timing`` as :meth:`LoopTiming.summary`: the end-of-run JSON of a node
        (``--summary-json``), so a count added to a summary is in it. A field JSON cannot hold (events,
        histograms) is the node's CLI to convert."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values["timing"] = self.timing.summary()
        return values


class NodeClock(Protocol):
    """When a node's ticks are due, and how a tick's frames arrive."""

    reads_frames: bool
    """True: the tick reads its frames (realtime). False: the clock read them while it waited (lockstep)."""
    hand_over: Callable[[int], None] | None
    """Called with the tick once its frames are sent (lockstep: the step goes to the peer); None in realtime."""

    @property
    def overruns(self) -> int: ...

    @property
    def skipped_ticks(self) -> int: ...

    def start(self) -> None:
        """Before tick 0: wait for the peer (raises :class:`StartupTimeoutError`; returns early on a stop)."""

    def begin(self) -> None:
        """Tick 0 is due now."""

    def wait_next(self) -> TickTiming | None:
        """Block until the next tick is due; None when the run ends (the clock sets the stop reason)."""


C = TypeVar("C", bound=NodeConfig)
S = TypeVar("S", bound=NodeSummary)


class RigNode(Generic[C, S]):
    """A CAN node of the rig: one tick body on a pluggable clock.

    Subclasses give :meth:`tick` (the one tick body), :meth:`prepare` (tick 0 next) and
    :meth:`make_clock` (their lockstep role, or realtime).

    Parameters
    ----------
    bus : can.BusABC
        The node's bus; the tick's sends and reads go through :func:`hil.wire.raw_socketcan.frame_io`.
    config : NodeConfig
        The node's configuration dataclass.
    summary : NodeSummary
        The node's (empty) end-of-run report.
    sender : str
        DBC node name (``"CTRL"``, ``"ACT"``): which frames the node sends.
    codec : FrameCodec, optional
    log : callable
        Where progress lines go (never called inside a tick, but for a failed send).
    """

    name: ClassVar[str] = "node"
    """How log lines name the node."""

    def __init__(
        self,
        bus: can.BusABC,
        config: C,
        summary: S,
        *,
        sender: str,
        codec: FrameCodec | None,
        log: Callable[[str], None],
    ) -> None:
        self.bus = bus
        self.io = frame_io(bus)  # the tick's sends and reads (SocketCAN: its raw socket)
        self.config = config
        self.codec = codec or FrameCodec()
        self.tx = NodeTx(self.codec, sender, config.control_period_s)
        self.rx = RxPath(self.codec)  # every frame the node reads: compiled E2E checks, counted in codec.counts
        self.summary = summary
        self.log = log
        self.clock: NodeClock | None = None
        self._stop = False
        self._total: int | None = None
        self._skipped_past_end = 0  # periods the last overrun skipped beyond the run's length
        # Set from the clock (use_clock); realtime until told otherwise, for co-scheduled runners.
        self._reads_frames = True
        self._hand_over: Callable[[int], None] | None = None
        self.bus_log: BusLogger | None = None
        self.fd = False
        """The DBC's CAN FD frame layout is the one sent (:meth:`use_fd`)."""

    def log_bus(self, logger: BusLogger) -> None:
        """From now on every frame this node sends or receives also goes to ``logger`` (one queue append each).

        The hook is here, once for both nodes: the tick's sends and reads go through :attr:`io`, the
        start-up and lockstep waits through :attr:`bus`; both are wrapped.
        """
        from hil.wire.buslog import LoggedBus, LoggedIO

        self.bus_log = logger
        self.io = LoggedIO(self.io, logger)
        self.bus = cast(can.BusABC, LoggedBus(self.bus, logger))  # recv/send logged, the rest passed through

    def use_fd(self, fd: bool = True) -> None:
        """Send the DBC's CAN FD frame layout (``--fd``; :func:`hil.wire.schedule.layout_messages`), or the
        classic one: its CAN FD messages go as CAN FD frames with bit-rate switching, the rest as classic
        frames, so the bus must be opened for FD (SocketCAN: ``fd=True``, MTU 72). Either layout's frames
        are received (a node reads both)."""
        self.fd = fd
        self.tx.use_layout(fd=fd)

    # ------------------------------------------------------------------ what a node gives
    def tick(self, tt: TickTiming) -> bool:
        """The node's one tick body. Returns False when the run should end (stop reason set)."""
        raise NotImplementedError

    def prepare(self) -> None:
        """Tick 0 comes next: reset what the tick body counts from."""
        raise NotImplementedError

    def make_clock(self) -> NodeClock:
        """The clock :meth:`run` uses (realtime, or the node's role in the lockstep handshake)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ the run
    def stop(self) -> None:
        """Ask the loop to end after the current tick (safe from a signal handler)."""
        self._stop = True

    @property
    def stop_requested(self) -> bool:
        return self._stop

    def use_clock(self, clock: NodeClock) -> None:
        """Drive the tick body from ``clock`` (its frame intake and its hand-over)."""
        self.clock = clock
        self._reads_frames = clock.reads_frames
        self._hand_over = clock.hand_over

    def warm_up(self) -> dict[str, float]:
        """Compile (or load from the cache) every kernel imported so far: the first tick never compiles.

        Called before the clock starts and before any peer waits on this node (see :mod:`hil.jit`).
        """
        return warm_up_kernels()

    def run(self) -> S:
        """Run until the duration is reached, :meth:`stop` is called or the peer is lost; then :meth:`finish`."""
        try:
            self.run_ticks(self.make_clock())
        except (StartupTimeoutError, LockstepTimeoutError) as exc:
            self.summary.stop_reason = str(exc)
        finally:
            self.finish()
        return self.summary

    def run_ticks(self, clock: NodeClock) -> None:
        """Warm up, start ``clock`` (wait for the peer), then tick until the run ends."""
        self.use_clock(clock)
        self.warm_up()  # kernels compiled before any deadline, and before the peer waits on us
        try:
            clock.start()
            if self._stop:
                return
            self.prepare()
            clock.begin()
            tick, wait = self.tick, clock.wait_next
            while not self._stop:
                tt = wait()
                if tt is None or not tick(tt):
                    break
        finally:
            self.end_ticks(clock)

    def end_ticks(self, clock: NodeClock) -> None:
        """The loop has ended: take the clock's overrun counts; say so if it ended on a stop request."""
        self.summary.timing.overruns = clock.overruns
        self.summary.timing.skipped_ticks = clock.skipped_ticks - self._skipped_past_end
        if self._stop and not self.summary.stop_reason:
            self.summary.stop_reason = "stopped on request"

    def finish(self) -> None:
        """Complete the summary: the codec's frame counts (and the failed sends), a stop reason."""
        s = self.summary
        s.frames = {status.value: n for status, n in self.codec.counts.items()} | {
            k: v for k, v in s.frames.items() if k == "tx_error"
        }
        if not s.stop_reason:
            s.stop_reason = "stopped"

    # ------------------------------------------------------------------ shared by the tick bodies
    def reached_duration(self, tick: int) -> bool:
        """True once ``tick`` is past the configured run length."""
        return self._total is not None and tick >= self._total

    def _ticks_total(self) -> int | None:
        d = self.config.duration_s
        return None if d is None else round(d / self.config.control_period_s)

    def _duration_reached(self) -> str:
        return f"duration {self.config.duration_s:g} s reached"

    def _run_length_reached(self, tt: TickTiming) -> bool:
        """``tt`` is past the run's length: say so, and leave the periods its overrun skipped beyond
        the end out of the run's skipped ticks (so ticks run + skipped = the run's periods). Returns False."""
        self.summary.stop_reason = self._duration_reached()
        if self._total is not None:
            self._skipped_past_end = min(tt.skipped, max(0, tt.tick - self._total))
        return False

    def _send(self, msg: can.Message) -> None:
        try:
            self.io.send(msg)
        except can.CanError as exc:  # a full TX queue must not kill the loop; it is counted
            self._send_failed(exc)

    def _send_failed(self, exc: can.CanError) -> None:
        """Count a send that failed (logged at the 1st, 10th, 100th and 1000th), for a tick that sends itself."""
        n = self.summary.frames["tx_error"] = self.summary.frames.get("tx_error", 0) + 1
        if n in (1, 10, 100, 1000):
            self.log(f"{self.name}: send failed ({exc}); {n} so far")

    def _account(self, lateness_s: float, io_s: float, compute_s: float) -> None:
        """The tick's timing (outside its measured spans)."""
        timing = self.summary.timing
        timing.ticks += 1
        timing.lateness.add(lateness_s)
        timing.io.add(io_s)
        timing.compute.add(compute_s)


class RealtimeClock:
    """Realtime: a :class:`~hil.rig.clock.FixedRateClock` on absolute deadlines.

    Parameters
    ----------
    period_s : float
        Tick period [s].
    spin_s : float
        Spin before each deadline [s].
    start_up : callable, optional
        What the node waits for before tick 0 (the controller: the actuators' first feedback).
    first_deadline : callable, optional
        Tick 0's deadline (perf_counter s) once started (the controller: phased after the actuators'
        feedback); None or returning None: now.
    """

    reads_frames = True
    hand_over: Callable[[int], None] | None = None

    def __init__(
        self,
        period_s: float,
        *,
        spin_s: float,
        start_up: Callable[[], None] | None = None,
        first_deadline: Callable[[], float | None] | None = None,
    ) -> None:
        self.fixed_rate = FixedRateClock(period_s, spin_s=spin_s)
        self._start_up = start_up
        self._first_deadline = first_deadline
        self.wait_next: Callable[[], TickTiming] = self.fixed_rate.wait_next  # no call in between

    @property
    def overruns(self) -> int:
        return self.fixed_rate.overruns

    @property
    def skipped_ticks(self) -> int:
        return self.fixed_rate.skipped_ticks

    def start(self) -> None:
        if self._start_up is not None:
            self._start_up()

    def begin(self) -> None:
        self.fixed_rate.start(None if self._first_deadline is None else self._first_deadline())


class LockstepLeader:
    """The controller's lockstep clock: it hands each period to the emulator and waits for its answer.

    ``start`` repeats ``SimStep(reset, nonce)`` until the emulator acknowledges it (start order does
    not matter: the emulator resets once per nonce); the frames up to that ``SimAck`` are tick 0's.
    After tick k, ``hand_over`` sends ``SimStep(k)``; tick k+1 is due when ``SimAck(k+1)`` arrives,
    with the frames before it.

    Parameters
    ----------
    node : RigNode
        The controller (its bus, codec, sends, stop request).
    feedback : Feedback
        Where the received frames go.
    scenario_id : int
        Sent in every ``SimStep``.
    startup_timeout_s : float
        Longest wait for the reset's acknowledgement [s].
    """

    reads_frames = False
    overruns = 0
    skipped_ticks = 0
    RESET_RETRY_S = 0.5
    """How long one reset waits for its acknowledgement before it is sent again [s]."""

    def __init__(
        self, node: RigNode[Any, Any], feedback: Feedback, *, scenario_id: int, startup_timeout_s: float
    ) -> None:
        self.node = node
        self.feedback = feedback
        self.scenario_id = scenario_id
        self.startup_timeout_s = startup_timeout_s
        self.retries = 0
        """Resets sent again (the emulator did not answer within RESET_RETRY_S)."""
        self._tick = -1
        self.hand_over: Callable[[int], None] | None = self._step

    def _sim_step(self, tick: int, *, reset: bool) -> None:
        """``SimStep(tick)``; a reset carries this run's nonce in the tick field instead."""
        self.node._send(
            self.node.tx.message(
                "SimStep",
                {
                    "SimStepTick": float(tick),
                    "SimScenarioId": float(self.scenario_id),
                    "SimReset": 1.0 if reset else 0.0,
                    "SimStop": 0.0,
                },
            )
        )

    def _step(self, tick: int) -> None:
        self._sim_step(tick, reset=False)

    def _await_ack(self, tick: int, timeout_s: float) -> bool:
        """Collect frames until ``SimAck(tick)``; False on timeout or stop."""
        node, fb = self.node, self.feedback
        recv, take = node.bus.recv, node.rx.take
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            msg = recv(min(remaining, 0.1))
            if msg is None:
                if node.stop_requested:
                    return False
                continue
            frame = take(msg)
            if frame is not None:
                fb.accept(frame, msg.timestamp)
            if fb.sim_ack_tick == tick:
                return True

    def start(self) -> None:
        node = self.node
        deadline = time.monotonic() + self.startup_timeout_s
        nonce = 1 + (os.getpid() * 7919 + int(time.time() * 1e3)) % 0x7FFFFFFE
        self.feedback.clear()
        while True:
            self._sim_step(nonce, reset=True)
            if self._await_ack(nonce, self.RESET_RETRY_S):
                break
            self.retries += 1
            if node.stop_requested:
                node.summary.stop_reason = "stopped before the emulator answered"
                return
            if time.monotonic() > deadline:
                raise StartupTimeoutError(
                    f"lockstep: the emulator did not acknowledge a reset within {self.startup_timeout_s:g} s"
                )
        node.rx.reset_receiver()

    def begin(self) -> None:
        self._tick = -1

    def wait_next(self) -> TickTiming | None:
        tick = self._tick + 1
        waited_s = 0.0
        if tick > 0:  # tick 0's frames came with the reset's acknowledgement
            started = time.perf_counter()
            self.feedback.clear()
            timeout_s = self.node.config.lockstep_timeout_s
            if not self._await_ack(tick, timeout_s):
                if self.node.stop_requested:
                    return None
                raise LockstepTimeoutError(
                    f"lockstep: no SimAck for tick {tick} within {timeout_s:g} s (emulator stopped?)"
                )
            waited_s = time.perf_counter() - started
        self._tick = tick
        return TickTiming(tick, tick * self.node.config.control_period_s, 0.0, 0, waited_s)


class LockstepFollower:
    """The emulator's lockstep clock: its tick k is due when ``SimStep(k)`` arrives.

    While it waits it takes the frames into the node's :class:`~hil.rig.frames.Commands` and plays
    the handshake: a reset (``SimReset``, once per nonce) resets the node and answers with
    ``SimAck(nonce)``; ``SimStop`` ends the run; a step for another tick is logged and ignored; a
    wait longer than ``lockstep_timeout_s`` is reported (``on_timeout``), and after ``idle_exit_s``
    of them (once a controller has been stepping us) ends the run. After tick k, ``hand_over``
    answers ``SimAck(k+1)`` (the node has sent tick k+1's feedback before it).

    Parameters
    ----------
    node : RigNode
        The emulator (its bus, codec, sends, stop request, run length).
    commands : callable
        The node's current :class:`~hil.rig.frames.Commands` (a reset replaces them).
    reset : callable
        Resets the node to tick 0 and sends tick 0's feedback.
    on_timeout : callable
        Told the seconds waited so far when a step is late.
    idle_exit_s : float, optional
        Leave when no ``SimStep`` came for this long (None: wait forever).
    """

    reads_frames = False
    overruns = 0
    skipped_ticks = 0

    def __init__(
        self,
        node: RigNode[Any, Any],
        *,
        commands: Callable[[], Commands],
        reset: Callable[[], None],
        on_timeout: Callable[[float], None],
        idle_exit_s: float | None,
    ) -> None:
        self.node = node
        self.commands = commands
        self.reset = reset
        self.on_timeout = on_timeout
        self.idle_exit_s = idle_exit_s
        self.nonce: int | None = None
        """The nonce of the last reset done."""
        self._tick: int | None = None  # the step expected next; None before the first reset
        self._command_missing = False
        self._scenario_id = 0.0
        self.hand_over: Callable[[int], None] | None = self._answer

    def start(self) -> None:
        pass  # the controller's reset is part of the wait: the follower starts in any order

    def begin(self) -> None:
        pass

    def _ack(self, tick: int, *, reset_done: bool, command_missing: bool) -> None:
        node = self.node
        node._send(
            node.tx.message(
                "SimAck",
                {
                    "SimAckTick": float(tick),
                    "SimAckScenarioId": self._scenario_id,
                    "SimCmdMissing": float(command_missing),
                    "SimResetDone": float(reset_done),
                },
            )
        )

    def _answer(self, tick: int) -> None:
        self._tick = tick + 1
        self._ack(tick + 1, reset_done=False, command_missing=self._command_missing)

    def wait_next(self) -> TickTiming | None:
        node, s = self.node, self.node.summary
        if self._tick is not None and node.reached_duration(self._tick):
            s.stop_reason = node._duration_reached()  # no step beyond the run length is waited for
            return None
        timeout_s = node.config.lockstep_timeout_s
        recv, take = node.bus.recv, node.rx.take
        started = time.perf_counter()
        commands = self.commands()
        waited = 0.0
        commands.sim_step_tick = None
        has_run = s.ticks > 0 or self.nonce is not None
        while not node.stop_requested:
            msg = recv(timeout_s)
            if msg is None:
                waited += timeout_s
                self.on_timeout(waited)
                # Idle exit only once a controller has been stepping us: at start-up we wait for it.
                if has_run and self.idle_exit_s is not None and waited >= self.idle_exit_s:
                    s.stop_reason = f"no SimStep for {waited:g} s"
                    return None
                continue
            frame = take(msg)
            if frame is not None:
                commands.accept(frame, msg.timestamp)
            if commands.sim_step_tick is None:
                continue
            step_tick, values = commands.sim_step_tick, commands.sim_values or {}
            commands.sim_step_tick = None
            self._scenario_id = float(values["SimScenarioId"]) if values else 0.0
            if values.get("SimStop", 0.0) >= 0.5:
                s.stop_reason = "SimStop received"
                return None
            if values.get("SimReset", 0.0) >= 0.5:
                if step_tick == self.nonce and self._tick == 0:
                    waited = 0.0
                    continue  # a repeat of the reset just done (queued while we were starting)
                self.nonce = step_tick
                self.reset()  # tick 0's feedback without integrating: the controller computes u_0 from it
                commands = self.commands()
                commands.sim_step_tick = None
                node.rx.reset_receiver()
                self._tick = 0
                self._ack(step_tick, reset_done=True, command_missing=False)
                has_run, waited = True, 0.0
                continue
            if self._tick is None or step_tick != self._tick:
                node.log(f"{node.name}: lockstep: SimStep({step_tick}) while at tick {self._tick}; ignored")
                waited = 0.0
                continue
            self._command_missing = not commands.current_fresh
            tick = self._tick
            return TickTiming(tick, tick * node.config.control_period_s, 0.0, 0, time.perf_counter() - started)
        return None
