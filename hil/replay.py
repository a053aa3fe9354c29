"""A bus log back into the rig: its dashboard, its controller, its bus.

Three uses of one reading of the log (:func:`read_log`, any format of :mod:`hil.wire.buslog`):

* :func:`replay_to_rerun` decodes every frame with the DBC (E2E classified by the rig's
  compiled receive path, every cause counted) and rebuilds the controller's per-tick view:
  the feedback it received in each tick, the command it sent, its frame counts and, from the
  frames, its channel health monitor (the same :class:`~hil.runtime.health.ChannelHealthMonitor`
  the node runs) with its events. Rows go to a Rerun recording with the live controller's
  schema, entity paths and blueprint, on the log's own timeline (``sim_time`` = the frame's
  time since the log's first frame). What never crosses the bus (the reference, the law's
  internal terms, the loop's timing) stays empty.
* :func:`replay_controller` runs the controller node itself offline on the log's feedback
  frames (no bus, no clock: deterministic and as fast as it computes) and compares the
  commands it sends with the log's (:class:`CommandComparison`).
* :func:`play` sends the log onto a bus with its original timing, as ``can.player`` does
  (python-can's :class:`can.MessageSync`), optionally faster or slower.

A controller tick of a log is the frames the controller received before one ``CmdCurrent`` (the one
frame it sends every tick; ``CmdCurrentFd`` in a log of the CAN FD layout) and that command: the
split needs no direction flags, so a tap's log (``hil monitor``, candump) works as well as a node's
own. Lockstep logs number their ticks by the ``SimStep`` after each command; realtime logs by the
commands' times (periods a stalled controller skipped included).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can
import numpy as np
from numpy.typing import NDArray

from hil.params import N_CHANNELS, RigParameters
from hil.rig.clock import TickTiming
from hil.rig.frames import CURRENT_COMMAND, CURRENT_COMMANDS, CURRENT_SIGNALS, Feedback, RxFrame
from hil.wire.buslog import LogReadError, copy_frame, iter_log, open_writer
from hil.wire.codec import FrameCodec
from hil.wire.kernels import RX_STATUSES, SKIPPED, KernelReceiver

if TYPE_CHECKING:
    from hil.control.laws import ControlLaw
    from hil.runtime.controller_node import ControllerNode
    from hil.runtime.health import HealthEvent, HealthSettings

COMMAND_MESSAGES = tuple(sorted(CURRENT_COMMANDS))
"""The frame the controller sends once every tick, in either frame layout (``CmdCurrent``, or
``CmdCurrentFd`` with ``--fd``): it closes a tick of the log."""
CONTROLLER = "CTRL"


# ---------------------------------------------------------------------------------------- reading
@dataclass
class LogContents:
    """The frames of one log, and the error that ended the reading early (if any)."""

    path: Path
    frames: list[can.Message]
    error: LogReadError | None = None

    @property
    def span_s(self) -> float:
        if len(self.frames) < 2:
            return 0.0
        return float(self.frames[-1].timestamp - self.frames[0].timestamp)


def read_log(path: Path | str) -> LogContents:
    """Every frame :func:`~hil.wire.buslog.iter_log` can read; a read error is kept, not raised.

    Raises
    ------
    LogFormatError
        For an unknown format (nothing is read).
    """
    path = Path(path)
    frames: list[can.Message] = []
    try:
        for msg in iter_log(path):
            frames.append(msg)
    except LogReadError as exc:
        return LogContents(path, frames, exc)
    return LogContents(path, frames)


@dataclass
class LogTick:
    """One controller tick of a log: the frames it received, then its command (and what it sent after)."""

    tick: int
    received: list[can.Message]
    command: can.Message
    sent: list[can.Message] = field(default_factory=list)

    @property
    def time_s(self) -> float:
        """When the command went out (the log's clock) [s]."""
        return float(self.command.timestamp)


def split_ticks(frames: Sequence[can.Message], codec: FrameCodec, control_period_s: float) -> list[LogTick]:
    """The log's controller ticks (see the module docstring); frames after the last command are left out."""
    command_ids = _command_ids(codec)
    step_id = codec.spec("SimStep").frame_id
    controller_ids = {s.frame_id for s in codec.specs.values() if CONTROLLER in s.senders}
    step_layout = codec.database.get_message_by_name("SimStep")
    ticks: list[LogTick] = []
    pending: list[can.Message] = []
    lockstep = any(m.arbitration_id == step_id for m in frames)
    first_time: float | None = None
    for msg in frames:
        if msg.arbitration_id in command_ids and not msg.is_error_frame and not msg.is_remote_frame:
            if first_time is None:
                first_time = float(msg.timestamp)
            if lockstep:
                tick = ticks[-1].tick + 1 if ticks else 0  # set from the SimStep that follows, when there is one
            else:
                by_time = round((float(msg.timestamp) - first_time) / control_period_s)
                tick = max(by_time, ticks[-1].tick + 1) if ticks else 0
            ticks.append(LogTick(tick, pending, msg))
            pending = []
        elif msg.arbitration_id in controller_ids:
            if ticks:
                ticks[-1].sent.append(msg)
            if lockstep and ticks and msg.arbitration_id == step_id:
                try:
                    values = _signal_values(step_layout, msg.data)
                except Exception:  # a corrupted step frame: the tick keeps its count
                    continue
                if float(values.get("SimReset", 0.0)) < 0.5:
                    ticks[-1].tick = int(values["SimStepTick"])
        else:
            pending.append(msg)
    return ticks


def _command_ids(codec: FrameCodec) -> set[int]:
    return {codec.spec(name).frame_id for name in COMMAND_MESSAGES}


def _command_currents(codec: FrameCodec, msg: can.Message) -> NDArray[np.float64]:
    """The valve currents [A] of a command frame of either layout (raises when it does not decode)."""
    spec = codec.spec_by_id(msg.arbitration_id)
    if spec is None or spec.name not in CURRENT_COMMANDS:
        raise ValueError(f"frame 0x{msg.arbitration_id:X} is not a current command")
    values = _signal_values(codec.database.get_message_by_name(spec.name), msg.data)
    return np.array([float(values[s]) for s in CURRENT_SIGNALS])


def _signal_values(message: Any, data: bytes | bytearray) -> dict[str, float]:
    """cantools' decode of one frame's payload (SI values by signal name; raises on a frame it cannot decode)."""
    decoded: Any = message.decode(bytes(data), decode_choices=False)
    return {str(k): float(v) for k, v in dict(decoded).items()}


class _Classifier:
    """The rig's compiled receive path over a log: one status per frame, every cause counted."""

    def __init__(self, codec: FrameCodec) -> None:
        self.receiver = KernelReceiver(codec, orders=_orders())
        self.frames: dict[int, RxFrame] = {
            frame_id: (kernel.spec.name, self.receiver.values[frame_id], kernel.names)
            for frame_id, kernel in self.receiver.by_id.items()
        }
        self.by_cause: dict[str, int] = {status.value: 0 for status in RX_STATUSES}
        self.by_message: dict[str, dict[str, int]] = {}
        self._names = {frame_id: kernel.spec.name for frame_id, kernel in self.receiver.by_id.items()}

    def take(self, msg: can.Message) -> RxFrame | None:
        code = self.receiver.receive_message(msg)
        cause = RX_STATUSES[code].value
        self.by_cause[cause] += 1
        name = self._names.get(msg.arbitration_id, f"0x{msg.arbitration_id:X}")
        per = self.by_message.setdefault(name, {})
        per[cause] = per.get(cause, 0) + 1
        if code > SKIPPED:
            return None
        return self.frames[msg.arbitration_id]

    def reset(self) -> None:
        self.receiver.reset_receiver()


def _orders() -> dict[str, tuple[str, ...]]:
    from hil.rig.frames import COMMAND_ORDER, FEEDBACK_ORDER

    return {**FEEDBACK_ORDER, **COMMAND_ORDER}


def _is_reset_ack(frame: RxFrame) -> bool:
    name, values, names = frame
    return name == "SimAck" and values[names.index("SimResetDone")] >= 0.5


# ---------------------------------------------------------------------------------------- to Rerun
def _at_most(items: Sequence[Any], limit: int, line: Callable[[Any], str]) -> list[str]:
    """The first ``limit`` of ``items`` as lines, and a last line that says how many more there were."""
    lines = [line(item) for item in items[:limit]]
    if len(items) > limit:
        lines.append(f"    ... {len(items) - limit} more")
    return lines


@dataclass
class ReplaySummary:
    """What :func:`replay_to_rerun` read and rebuilt."""

    path: Path
    frames: int
    ticks: int
    span_s: float
    by_cause: dict[str, int]
    by_message: dict[str, dict[str, int]]
    health_events: list[HealthEvent]
    recording: list[Path]
    error: LogReadError | None = None

    def format(self) -> str:
        rejected = {k: v for k, v in self.by_cause.items() if k not in ("ok", "skipped") and v}
        lines = [
            f"hil replay: {self.path}: {self.frames} frames over {self.span_s:.3f} s, {self.ticks} controller ticks",
            f"  frames: ok {self.by_cause.get('ok', 0)}, skipped {self.by_cause.get('skipped', 0)}, "
            f"rejected {sum(rejected.values())} {rejected if rejected else ''}".rstrip(),
        ]
        if self.by_message:
            width = max(len(n) for n in self.by_message)
            for name, causes in sorted(self.by_message.items()):
                bad = {k: v for k, v in causes.items() if k not in ("ok", "skipped")}
                lines.append(f"    {name:<{width}}  {sum(causes.values()):>8}  {bad or ''}".rstrip())
        lines.append(f"  health events (rebuilt from the frames): {len(self.health_events)}")
        lines += _at_most(self.health_events, 20, lambda e: f"    {e.format()}")
        if self.recording:
            lines.append("  recording: " + ", ".join(str(p) for p in self.recording))
        if self.error is not None:
            lines.append(f"  stopped early: {self.error}")
        return "\n".join(lines)


def replay_to_rerun(
    log: LogContents,
    sinks: Any,
    *,
    params: RigParameters | None = None,
    health: HealthSettings | None = None,
    control_period_s: float = 1e-3,
    codec: FrameCodec | None = None,
    recording_id: str | None = None,
    default_save_path: Path | None = None,
) -> ReplaySummary:
    """Rebuild the controller's dashboard from ``log`` into a Rerun recording (see the module docstring).

    Parameters
    ----------
    log : LogContents
        From :func:`read_log` (a reading that stopped early replays what it read).
    sinks : RerunSinkSpec
        Where the recording goes (``--rerun``).
    params, health, control_period_s
        What the health monitor judges with (the rig's defaults).
    default_save_path : Path, optional
        The ``.rrd`` a plain ``save`` writes.
    """
    from hil.runtime.health import ChannelHealthMonitor, HealthSettings, HealthState
    from hil.telemetry import EventLevel, TelemetryPublisher, TickBuffer, controller_schema, plant_schema
    from hil.telemetry.schema import FEEDBACK_SERIES, FRAME_CAUSES, TICK_SERIES

    codec = codec or FrameCodec()
    params = params or RigParameters.paper()
    schema = controller_schema()
    capacity = 8192
    buffer = TickBuffer(schema, capacity=capacity)
    publisher = TelemetryPublisher(
        [buffer],
        sinks,
        recording_id=recording_id,
        default_save_path=default_save_path,
        blueprint_schemas=[controller_schema(), plant_schema()],
        wall_time=False,
        mode="thread",
        period_s=3600.0,  # published by hand below: offline, nothing may be dropped
    )
    monitor = ChannelHealthMonitor(params, health or HealthSettings(), control_period_s)
    monitor.start(0)
    everything = _Classifier(codec)
    controller_view = _Classifier(codec)  # what the controller itself received (its frames_* counts)
    row = np.full(schema.n_fields, np.nan)
    samples = row[schema.contiguous(FEEDBACK_SERIES)].reshape(4, N_CHANNELS)
    fb = Feedback(force_N=samples[0], position_m=samples[1], pressure_Pa=samples[2], spool_m=samples[3])
    tick_pack = schema.packer(TICK_SERIES, row)
    currents = row[schema.contiguous([f"current_{n}" for n in range(1, N_CHANNELS + 1)])]
    health_view = row[schema.contiguous([f"health_{n}" for n in range(1, N_CHANNELS + 1)])]
    health_view[:] = monitor.states
    ticks = split_ticks(log.frames, codec, control_period_s)
    t0 = float(log.frames[0].timestamp) if log.frames else 0.0
    for msg in log.frames:  # every frame of the log, in its order, whoever sent it
        everything.take(msg)
    seen_events = 0
    try:
        publisher.start()
        for lt in ticks:
            fb.clear()
            for msg in lt.received:
                frame = controller_view.take(msg)
                if frame is not None:
                    fb.accept(frame, float(msg.timestamp))
                    if _is_reset_ack(frame):  # the lockstep leader forgets the counters here too
                        controller_view.reset()
            monitor.update(lt.tick, fb)
            try:
                currents[:] = _command_currents(codec, lt.command)
            except Exception:  # a command frame that does not decode: no command this tick
                currents[:] = np.nan
            else:
                monitor.note_command(lt.tick, currents.copy())
            t_s = lt.time_s - t0
            if seen_events < len(monitor.events):
                health_view[:] = monitor.states
                for event in monitor.events[seen_events:]:
                    level = EventLevel.ERROR if event.new is HealthState.FAILED else EventLevel.INFO
                    publisher.events.post(event.tick, t_s, event.format(), level)
                seen_events = len(monitor.events)
            counts = controller_view.by_cause
            tick_pack(
                math.nan,
                fb.rudder_angle_rad,
                math.nan,
                math.nan,
                math.nan,
                math.nan,
                *(float(counts[c]) for c in FRAME_CAUSES),
            )
            buffer.push(lt.tick, t_s, row)
            if buffer.pending >= capacity // 2 or publisher.events.pending >= 512:
                publisher.publish_now()
    finally:
        publisher.close()
        buffer.unlink()
    return ReplaySummary(
        log.path,
        len(log.frames),
        len(ticks),
        log.span_s,
        everything.by_cause,
        everything.by_message,
        list(monitor.events),
        list(publisher.sinks.save_paths),
        log.error,
    )


# ---------------------------------------------------------------------------------------- the controller
class _CollectingBus(can.BusABC):
    """The offline controller's bus: keeps what it sends, stamped with the log's time of the tick."""

    def __init__(self) -> None:
        super().__init__(channel="replay")
        self.channel_info = "offline replay (no bus)"
        self.now_s = 0.0
        self.tick = -1
        self.sent: list[tuple[int, can.Message]] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        msg.timestamp = self.now_s
        msg.is_rx = False
        self.sent.append((self.tick, msg))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False


class _LogClock:
    """The controller's clock on a log: tick k is due at once, with the frames the log's tick k received."""

    reads_frames = False
    hand_over: Callable[[int], None] | None = None
    overruns = 0
    skipped_ticks = 0

    def __init__(self, node: ControllerNode, ticks: Sequence[LogTick], bus: _CollectingBus) -> None:
        self.node, self.ticks, self.bus = node, ticks, bus
        self._next = 0

    def start(self) -> None:
        pass

    def begin(self) -> None:
        self._next = 0

    def wait_next(self) -> TickTiming | None:
        if self._next >= len(self.ticks):
            self.node.summary.stop_reason = f"end of the log ({len(self.ticks)} ticks)"
            return None
        lt = self.ticks[self._next]
        self._next += 1
        node, fb = self.node, self.node.feedback
        fb.clear()
        for msg in lt.received:
            frame = node.rx.take(msg)
            if frame is not None:
                fb.accept(frame, float(msg.timestamp))
                if _is_reset_ack(frame):
                    node.rx.reset_receiver()
        self.bus.now_s, self.bus.tick = lt.time_s, lt.tick
        return TickTiming(lt.tick, lt.tick * node.config.control_period_s, 0.0, 0, 0.0)


@dataclass
class CommandComparison:
    """The replayed controller's commands against the log's, tick by tick.

    Attributes
    ----------
    ticks : int
        Ticks compared (both sent a current command).
    differing : list of (tick, per-channel difference [A])
        Ticks whose commands differ by more than half the signal's resolution (replayed - logged).
    max_abs_diff_A : ndarray
        Largest absolute difference per channel [A].
    resolution_A : float
        One step of the current signal on the wire [A].
    """

    ticks: int
    differing: list[tuple[int, NDArray[np.float64]]]
    max_abs_diff_A: NDArray[np.float64]
    resolution_A: float
    commands_path: Path | None = None
    log_error: LogReadError | None = None
    unmatched: int = 0
    """Commands one side sent that the other did not (a shorter run)."""

    @property
    def identical(self) -> bool:
        return not self.differing and self.unmatched == 0

    def format(self, listed: int = 20) -> str:
        lines = [
            f"controller replay: {self.ticks} ticks compared, {len(self.differing)} differ by more than the "
            f"codec's resolution ({self.resolution_A * 1e3:g} mA); max |difference| per channel "
            + ", ".join(f"{1e3 * d:.3f} mA" for d in self.max_abs_diff_A)
        ]
        if self.unmatched:
            lines.append(f"  commands without a counterpart on the other side: {self.unmatched}")
        lines += _at_most(
            self.differing,
            listed,
            lambda row: f"    tick {row[0]}: " + ", ".join(f"i{n + 1} {1e3 * d:+.3f} mA" for n, d in enumerate(row[1])),
        )
        if self.commands_path is not None:
            lines.append(f"  commands it would have sent: {self.commands_path}")
        if self.log_error is not None:
            lines.append(f"  log read up to an error: {self.log_error}")
        return "\n".join(lines)


def replay_controller(
    log: LogContents,
    law: ControlLaw,
    params: RigParameters,
    reference: Callable[[float], float],
    *,
    control_period_s: float = 1e-3,
    health: HealthSettings | None = None,
    commands_path: Path | None = None,
    codec: FrameCodec | None = None,
) -> CommandComparison:
    """Run the controller node offline on ``log``'s feedback and compare its commands with the log's.

    The node is the real one (:class:`~hil.runtime.controller_node.ControllerNode`: its tick, health
    monitor and law) on a clock that hands it each logged tick's received frames at once.

    Parameters
    ----------
    commands_path : Path, optional
        Write every frame the replayed controller sent here (any :mod:`hil.wire.buslog` format).
    """
    from hil.runtime.controller_node import ControllerConfig, ControllerNode
    from hil.runtime.health import HealthSettings

    codec = codec or FrameCodec()
    ticks = split_ticks(log.frames, codec, control_period_s)
    bus = _CollectingBus()
    config = ControllerConfig(
        control_period_s=control_period_s,
        lockstep=False,
        duration_s=None,
        stop_after_all_failed_s=None,
        spin_s=0.0,
        health=health or HealthSettings(),
    )
    node = ControllerNode(bus, law, params, reference, config, codec=FrameCodec(codec.database), log=lambda s: None)
    fd_command_id = codec.spec(CURRENT_COMMAND[True]).frame_id
    if any(lt.command.arbitration_id == fd_command_id for lt in ticks):
        node.use_fd()  # a log of the CAN FD layout: the replayed controller sends that layout's commands
    try:
        node.run_ticks(_LogClock(node, ticks, bus))
    finally:
        node.finish()
        bus.shutdown()
    command_ids = _command_ids(codec)
    resolution = codec.spec(node.tx.current_command).signal(CURRENT_SIGNALS[0]).resolution

    def currents(msg: can.Message) -> NDArray[np.float64]:
        return _command_currents(codec, msg)

    replayed = [msg for _, msg in bus.sent if msg.arbitration_id in command_ids]
    differing: list[tuple[int, NDArray[np.float64]]] = []
    max_abs = np.zeros(N_CHANNELS)
    n = min(len(replayed), len(ticks))
    for lt, mine in zip(ticks[:n], replayed[:n], strict=True):
        try:
            logged = currents(lt.command)
        except Exception:  # a logged command that does not decode: counted as differing by NaN
            logged = np.full(N_CHANNELS, np.nan)
        diff = currents(mine) - logged
        np.fmax(max_abs, np.abs(diff), out=max_abs)
        if not np.all(np.abs(diff) <= resolution / 2):
            differing.append((lt.tick, diff))
    if commands_path is not None:
        writer = open_writer(commands_path)
        try:
            for _, msg in bus.sent:
                writer.on_message_received(msg)
        finally:
            writer.stop()
    return CommandComparison(
        n, differing, max_abs, resolution, commands_path, log.error, abs(len(replayed) - len(ticks))
    )


# ---------------------------------------------------------------------------------------- onto a bus
@dataclass
class PlaySummary:
    sent: int
    failed: int
    span_s: float
    wall_s: float


def play(
    frames: Iterable[can.Message],
    bus: can.BusABC,
    *,
    speed: float = 1.0,
    skip_s: float = 60.0,
    stop: Callable[[], bool] | None = None,
) -> PlaySummary:
    """Send ``frames`` onto ``bus`` with their original spacing divided by ``speed`` (python-can's
    :class:`can.MessageSync`, as ``can.player`` plays a log); gaps longer than ``skip_s`` are cut short.

    A send the bus refuses is counted (``failed``), never raised.
    """
    if not speed > 0:
        raise ValueError(f"--speed must be > 0, got {speed}")
    frames = list(frames)
    if not frames:
        return PlaySummary(0, 0, 0.0, 0.0)
    t0 = float(frames[0].timestamp)

    def timed() -> Iterable[can.Message]:
        for msg in frames:
            # no channel: the frame goes to the bus it is played on, not to the log's interface
            yield copy_frame(msg, timestamp=t0 + (float(msg.timestamp) - t0) / speed)

    sent = failed = 0
    started = time.perf_counter()
    for msg in can.MessageSync(timed(), timestamps=True, skip=skip_s):
        if stop is not None and stop():
            break
        if msg.is_error_frame:
            continue  # an error frame is the bus's, not a frame to send
        try:
            bus.send(msg)
            sent += 1
        except can.CanError:
            failed += 1
    return PlaySummary(sent, failed, float(frames[-1].timestamp) - t0, time.perf_counter() - started)
