"""``hil monitor``: a passive bus tap that decodes, counts, plots and records every frame.

Like ``cantools monitor``, but graphical and recorded: every frame on the bus goes
through the codec's classifying receive path (:meth:`~hil.wire.codec.FrameCodec.decode_message`,
DBC + E2E), every classification is counted (``ok``, ``bad_crc``, ``unknown_id``...),
and the decoded signals stream to Rerun through :mod:`hil.telemetry`:

* one entity per DBC message, ``/bus/msg/<Message>`` (a message whose signals have
  different units gets one entity per unit, ``/bus/msg/<Message>/<unit>``), one line per
  signal, each row holding the latest accepted value of every signal;
* ``/bus/frames/monitor``: cumulative frame counts by classification;
* ``/bus/load/monitor``: bus load [%] measured from the frames' worst-case lengths
  (:func:`hil.wire.busload.classic_frame_bits`) over a sliding 1 s window.

Time lines: ``tick`` = frame index (0 for the first frame seen), ``sim_time`` = frame
timestamp relative to the first frame. ``--log FILE`` also writes every frame to a bus log
in the format of its suffix (:mod:`hil.wire.buslog`: candump ``.log``, ``.asc``, ``.blf``,
``.trc``, ``.csv``, ``.mf4``), off the receive loop, that ``hil replay``, ``cantools decode``
(candump) and :class:`can.LogReader` read back.

The core, :func:`monitor_bus`, takes an open bus so tests can drive it over
python-can's in-process ``virtual`` bus.
"""

from __future__ import annotations

import argparse
import math
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

import numpy as np

from hil.cli.common import add_decoder_arguments, fail, make_run_dir, write_json
from hil.telemetry.schema import FRAME_CAUSES, RAD_TO_DEG, Series, TelemetrySchema
from hil.wire.busload import classic_frame_bits, fd_frame_bits
from hil.wire.codec import FrameCodec, RxResult, RxStatus

if TYPE_CHECKING:
    import can

    from hil.telemetry.buffer import TickBuffer

SOURCE = "monitor"
"""Telemetry source name of the monitor (``/events/monitor``, ``/telemetry/monitor/dropped``)."""

MESSAGE_ENTITY_ROOT = "/bus/msg"
FRAMES_ENTITY = "/bus/frames/monitor"
LOAD_ENTITY = "/bus/load/monitor"
DEFAULT_BITRATE = 1_000_000
"""Nominal bitrate assumed for the bus-load figure when ``-b`` is not given [bit/s] (the rig's)."""
LOAD_WINDOW_S = 1.0
MAX_UNKNOWN_IDS = 64
"""Distinct unknown identifiers remembered for the summary (the count of frames is always exact)."""

#: DBC unit -> (display unit, display scale, entity-path part); other units are shown as they are.
_DISPLAY_UNITS: dict[str, tuple[str, float, str]] = {
    "m": ("mm", 1e3, "mm"),
    "Pa": ("bar", 1e-5, "bar"),
    "A": ("mA", 1e3, "mA"),
    "rad": ("deg", RAD_TO_DEG, "deg"),
    "rad/s": ("deg/s", RAD_TO_DEG, "deg_per_s"),
    "": ("", 1.0, "state"),
}


class MonitorArgumentError(ValueError):
    """A ``hil monitor`` option that cannot be used (bad log file name, duration...)."""


def _slug(text: str) -> str:
    out = "".join(ch if ch.isalnum() or ch in "_.-" else "_" for ch in text.replace("/", "_per_"))
    return out or "state"


def _display(unit: str) -> tuple[str, float, str]:
    return _DISPLAY_UNITS.get(unit, (unit, 1.0, _slug(unit)))


def signal_series_name(message: str, signal_name: str) -> str:
    """Series name of one DBC signal in :func:`bus_schema`, e.g. ``"fbforce_force1"``."""
    return f"{message}_{signal_name}".lower()


def bus_schema(codec: FrameCodec) -> TelemetrySchema:
    """The monitor's telemetry schema: every signal of every message of ``codec``'s DBC.

    Columns (push SI values as decoded; display unit in brackets):

    - ``<message>_<signal>`` (lower case) for every application signal of every message
      (E2E CRC and counter excluded), on ``/bus/msg/<Message>``; m -> [mm], Pa -> [bar],
      A -> [mA], rad -> [deg], rad/s -> [deg/s], other units unchanged. A message with
      several units gets one entity per unit, ``/bus/msg/<Message>/<unit>``
      (``state`` for unit-less signals).
    - ``frames_<cause>`` for each of :data:`~hil.telemetry.schema.FRAME_CAUSES`
      (cumulative counts) on ``/bus/frames/monitor``.
    - ``bus_load`` [%] (fraction 0..1 in) on ``/bus/load/monitor``.
    """
    series: list[Series] = []
    for spec in sorted(codec.specs.values(), key=lambda s: s.frame_id):
        units = {_display(sig.unit)[0] for sig in spec.signals}
        for sig in spec.signals:
            unit, scale, part = _display(sig.unit)
            path = f"{MESSAGE_ENTITY_ROOT}/{spec.name}" + (f"/{part}" if len(units) > 1 else "")
            series.append(
                Series(
                    signal_series_name(spec.name, sig.name),
                    path,
                    unit,
                    sig.name,
                    "bus_messages",
                    scale=scale,
                    labels={"source": SOURCE, "message": spec.name, "signal": sig.name, "dbc_unit": sig.unit},
                )
            )
    series += [
        Series(f"frames_{cause}", FRAMES_ENTITY, "", cause, "frames", labels={"source": SOURCE, "cause": cause})
        for cause in FRAME_CAUSES
    ]
    series.append(Series("bus_load", LOAD_ENTITY, "%", "bus load", "bus_load", scale=100.0, labels={"source": SOURCE}))
    return TelemetrySchema(SOURCE, series)


def frame_time_s(msg: can.Message, bitrate: int, data_bitrate: int | None = None) -> float:
    """Worst-case time ``msg`` occupies the bus [s] (0 for error frames). Never raises.

    Classic frames (and remote frames, which carry no data) use
    :func:`~hil.wire.busload.classic_frame_bits`; CAN FD frames
    :func:`~hil.wire.busload.fd_frame_bits` with the data phase at ``data_bitrate``
    when bit-rate switching is on.
    """
    if msg.is_error_frame:
        return 0.0
    n = 0 if msg.is_remote_frame else len(msg.data)
    extended = bool(msg.is_extended_id)
    try:
        if msg.is_fd or n > 8:
            nominal, data = fd_frame_bits(min(n, 64), extended=extended)
            fast = data_bitrate if (msg.bitrate_switch and data_bitrate) else bitrate
            return nominal / bitrate + data / fast
        return classic_frame_bits(n, extended=extended) / bitrate
    except ValueError:  # pragma: no cover - lengths are clamped above
        return 0.0


@dataclass
class MonitorSummary:
    """What the monitor saw.

    Attributes
    ----------
    frames : int
        Frames received (every classification).
    by_cause : dict of str to int
        Frames per classification (:class:`~hil.wire.codec.RxStatus` value), every cause listed.
    by_message : dict of str to dict of str to int
        Per DBC message: frames per classification (only causes seen).
    unknown_ids : dict of int to int
        Frames per unknown identifier (the first :data:`MAX_UNKNOWN_IDS` distinct ones).
    first_timestamp_s, last_timestamp_s : float
        Bus timestamps of the first and last frame [s] (NaN before the first).
    peak_load : float
        Highest 1 s sliding-window bus load seen (fraction 0..1).
    bits_time_s : float
        Total worst-case wire time of all frames [s].
    bitrate : int
        Bitrate the load figures assume [bit/s].
    stop_reason : str
    """

    frames: int = 0
    by_cause: dict[str, int] = field(default_factory=lambda: dict.fromkeys(FRAME_CAUSES, 0))
    by_message: dict[str, dict[str, int]] = field(default_factory=dict)
    unknown_ids: dict[int, int] = field(default_factory=dict)
    first_timestamp_s: float = math.nan
    last_timestamp_s: float = math.nan
    peak_load: float = 0.0
    bits_time_s: float = 0.0
    bitrate: int = DEFAULT_BITRATE
    stop_reason: str = ""

    @property
    def span_s(self) -> float:
        """Time between the first and the last frame [s] (0 with fewer than two frames)."""
        span = self.last_timestamp_s - self.first_timestamp_s
        return span if math.isfinite(span) and span > 0 else 0.0

    @property
    def mean_load(self) -> float:
        """Wire time of all frames over the time they span, at least :data:`LOAD_WINDOW_S` (fraction)."""
        return self.bits_time_s / max(self.span_s, LOAD_WINDOW_S)

    @property
    def rejected(self) -> dict[str, int]:
        """Frames per classification other than ``ok`` / ``skipped``, only causes seen."""
        return {k: v for k, v in self.by_cause.items() if k not in ("ok", "skipped") and v}

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (identifiers as ``0x...`` strings)."""
        return {
            "frames": self.frames,
            "by_cause": dict(self.by_cause),
            "by_message": {k: dict(v) for k, v in self.by_message.items()},
            "unknown_ids": {f"0x{k:X}": v for k, v in self.unknown_ids.items()},
            "span_s": self.span_s,
            "mean_load": self.mean_load,
            "peak_load": self.peak_load,
            "bitrate": self.bitrate,
            "stop_reason": self.stop_reason,
        }

    def format(self) -> str:
        """Human-readable end-of-run report: frames per message, rejected frames by cause, load."""
        span = self.span_s
        rate = f", {self.frames / span:.0f} frames/s" if span else ""
        lines = [f"hil monitor: {self.frames} frames in {span:.3f} s{rate} ({self.stop_reason or 'stopped'})"]
        if self.by_message:
            width = max(len(name) for name in self.by_message)
            lines.append(f"  {'message':<{width}}  {'frames':>8}  {'accepted':>8}  rejected")
            for name, causes in sorted(self.by_message.items()):
                total = sum(causes.values())
                accepted = causes.get("ok", 0) + causes.get("skipped", 0)
                bad = {k: v for k, v in causes.items() if k not in ("ok", "skipped")}
                lines.append(f"  {name:<{width}}  {total:>8}  {accepted:>8}  {sum(bad.values())} {bad or ''}".rstrip())
        rejected = self.rejected
        lines.append(f"  rejected: {sum(rejected.values())} {rejected or ''}".rstrip())
        if self.by_cause.get("skipped"):
            lines.append(f"  accepted after lost frames (skipped): {self.by_cause['skipped']}")
        if self.unknown_ids:
            ids = ", ".join(f"0x{k:X} x{v}" for k, v in sorted(self.unknown_ids.items()))
            lines.append(f"  unknown ids: {ids}")
        lines.append(
            f"  bus load ({self.bitrate} bit/s, worst-case stuffing): mean {100 * self.mean_load:.1f}%, "
            f"peak {100 * self.peak_load:.1f}% over {LOAD_WINDOW_S:g} s"
        )
        return "\n".join(lines)


class BusMonitor:
    """Classifies, counts and plots frames one at a time (no bus access: see :func:`monitor_bus`).

    Parameters
    ----------
    codec : FrameCodec, optional
        Receive path (default: the rig's DBC). Its :attr:`~FrameCodec.counts` are used as-is.
    telemetry : TickBuffer, optional
        Rows of :func:`bus_schema` (built from the same codec), one per frame.
    bitrate : int
        Nominal bitrate for the load figure [bit/s].
    data_bitrate : int, optional
        CAN FD data-phase bitrate [bit/s].
    window_s : float
        Sliding window of the load figure [s].
    """

    def __init__(
        self,
        codec: FrameCodec | None = None,
        *,
        telemetry: TickBuffer | None = None,
        bitrate: int = DEFAULT_BITRATE,
        data_bitrate: int | None = None,
        window_s: float = LOAD_WINDOW_S,
    ) -> None:
        if bitrate <= 0:
            raise ValueError(f"bitrate must be > 0 bit/s, got {bitrate}")
        if not window_s > 0:
            raise ValueError(f"load window must be > 0 s, got {window_s}")
        self.codec = codec or FrameCodec()
        self.telemetry = telemetry
        self.bitrate = int(bitrate)
        self.data_bitrate = data_bitrate
        self.window_s = float(window_s)
        self.summary = MonitorSummary(bitrate=self.bitrate)
        self._window: deque[tuple[float, float]] = deque()
        self._window_sum_s = 0.0
        self._now_s = -math.inf
        self._row: np.ndarray | None = None
        self._signal_columns: dict[str, list[tuple[str, int]]] = {}
        if telemetry is not None:
            schema = telemetry.schema
            self._row = np.full(schema.n_fields, math.nan)
            for spec in self.codec.specs.values():
                self._signal_columns[spec.name] = [
                    (sig.name, schema.index(signal_series_name(spec.name, sig.name))) for sig in spec.signals
                ]
            self._cause_column = {status: schema.index(f"frames_{status.value}") for status in RxStatus}
            for status, col in self._cause_column.items():
                self._row[col] = self.codec.counts[status]
            self._load_column = schema.index("bus_load")
        self._wire_time: dict[tuple[int, bool, bool, bool, bool, bool], float] = {}

    @property
    def load(self) -> float:
        """Bus load over the last ``window_s`` of bus time (fraction 0..1)."""
        return self._window_sum_s / self.window_s

    def observe(self, msg: can.Message) -> RxResult:
        """Classify one frame, update the counts and the load, push one telemetry row. Never raises.

        Returns
        -------
        RxResult
            The codec's verdict (values in SI when accepted).
        """
        result = self.codec.decode_message(msg)
        try:
            self._account(msg, result)
        except Exception as exc:  # a tap must survive any frame; say what happened in the counts
            self.summary.by_cause["decode_error"] = self.summary.by_cause.get("decode_error", 0) + 1
            result = RxResult(RxStatus.DECODE_ERROR, result.name, detail=f"monitor: {type(exc).__name__}: {exc}")
        return result

    def _account(self, msg: can.Message, result: RxResult) -> None:
        s = self.summary
        index = s.frames
        s.frames += 1
        cause = result.status.value
        s.by_cause[cause] = s.by_cause.get(cause, 0) + 1
        if result.name is not None:
            per = s.by_message.setdefault(result.name, {})
            per[cause] = per.get(cause, 0) + 1
        elif result.status is RxStatus.UNKNOWN_ID:
            frame_id = int(msg.arbitration_id)
            if frame_id in s.unknown_ids or len(s.unknown_ids) < MAX_UNKNOWN_IDS:
                s.unknown_ids[frame_id] = s.unknown_ids.get(frame_id, 0) + 1
        stamp = float(msg.timestamp) if msg.timestamp is not None and math.isfinite(msg.timestamp) else 0.0
        if index == 0:
            s.first_timestamp_s = stamp
        s.last_timestamp_s = stamp
        shape = (
            len(msg.data),
            bool(msg.is_extended_id),
            bool(msg.is_fd),
            bool(msg.bitrate_switch),
            bool(msg.is_remote_frame),
            bool(msg.is_error_frame),
        )
        wire_s = self._wire_time.get(shape)
        if wire_s is None:
            wire_s = self._wire_time[shape] = frame_time_s(msg, self.bitrate, self.data_bitrate)
        s.bits_time_s += wire_s
        # Bus time only moves forward: a late timestamp does not rewind the window.
        self._now_s = max(self._now_s, stamp)
        self._window.append((stamp, wire_s))
        self._window_sum_s += wire_s
        horizon = self._now_s - self.window_s
        while self._window and self._window[0][0] <= horizon:
            self._window_sum_s -= self._window.popleft()[1]
        if not self._window:
            self._window_sum_s = 0.0  # no drift from float sums
        s.peak_load = max(s.peak_load, self.load)
        if self.telemetry is not None and self._row is not None:
            row = self._row
            if result.values is not None and result.name is not None:
                values = result.values
                for sig_name, col in self._signal_columns.get(result.name, ()):
                    row[col] = values.get(sig_name, math.nan)
            # Only this frame's cause changed (the codec counts every frame it is given).
            row[self._cause_column[result.status]] = self.codec.counts[result.status]
            row[self._load_column] = self.load
            self.telemetry.push(index, stamp - s.first_timestamp_s, row)


def open_candump_log(path: Path) -> Any:
    """A candump-format (``candump -L``) writer for ``path`` (python-can's :class:`~can.io.CanutilsLogWriter`).

    Raises
    ------
    MonitorArgumentError
        If the name does not end in ``.log`` (python-can picks the format from the suffix).
    """
    from can.io import CanutilsLogWriter

    if path.suffix.lower() != ".log":
        raise MonitorArgumentError(f"--log {str(path)!r}: a candump log file name must end in .log")
    path.parent.mkdir(parents=True, exist_ok=True)
    return CanutilsLogWriter(path, channel="can0")


def monitor_bus(
    bus: can.BusABC,
    monitor: BusMonitor,
    *,
    duration_s: float | None = None,
    max_frames: int | None = None,
    log_writer: Any | None = None,
    stop: threading.Event | None = None,
    poll_s: float = 0.05,
    on_frame: Callable[[can.Message, RxResult], None] | None = None,
) -> MonitorSummary:
    """Receive and observe frames until the duration, the frame count or ``stop`` ends it.

    Parameters
    ----------
    bus : can.BusABC
        Open bus (not shut down here).
    monitor : BusMonitor
        Classifies, counts and plots each frame.
    duration_s : float, optional
        Stop after this much wall time [s].
    max_frames : int, optional
        Stop after this many frames.
    log_writer : python-can writer, optional
        Gets every frame (e.g. :func:`open_candump_log`); not stopped here.
    stop : threading.Event, optional
        Set it (e.g. from a signal handler) to end the loop within ``poll_s``.
    poll_s : float
        Longest blocking receive [s].
    on_frame : callable, optional
        Called with each frame and its verdict (e.g. a live printer).

    Returns
    -------
    MonitorSummary
        The monitor's summary, with ``stop_reason`` set.
    """
    stop = stop or threading.Event()
    deadline = None if duration_s is None else time.monotonic() + duration_s
    summary = monitor.summary
    while True:
        if stop.is_set():
            summary.stop_reason = "stopped on request"
            break
        if max_frames is not None and summary.frames >= max_frames:
            summary.stop_reason = f"{max_frames} frames received"
            break
        timeout = poll_s
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0:
                summary.stop_reason = f"duration {duration_s:g} s reached"
                break
            timeout = min(poll_s, left)
        msg = bus.recv(timeout)
        if msg is None:
            continue
        result = monitor.observe(msg)
        if log_writer is not None:
            log_writer.on_message_received(msg)
        if on_frame is not None:
            on_frame(msg, result)
    return summary


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "monitor",
        help="passive bus tap: decode, count, plot (Rerun) and record every frame",
        description="Decode every frame on the bus with the rig's DBC (E2E checked), count every "
        "classification, stream the signals to Rerun and optionally write a candump log.",
    )
    parser.add_argument("--duration", type=float, default=None, help="stop after this long [s] (default: until Ctrl-C)")
    parser.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    parser.add_argument(
        "--log",
        type=Path,
        default=None,
        metavar="FILE",
        help="also write every frame to this bus log, the format by the suffix (.log candump, .asc, .blf, .trc, "
        ".csv, .mf4 with asammdf); `hil replay` reads it back",
    )
    add_decoder_arguments(parser, "the end-of-run summary")
    parser.set_defaults(func=run)


def _check_args(args: argparse.Namespace) -> None:
    if args.duration is not None and not args.duration > 0:
        raise MonitorArgumentError(f"--duration must be > 0 s, got {args.duration}")
    if args.max_frames is not None and args.max_frames < 1:
        raise MonitorArgumentError(f"--max-frames must be >= 1, got {args.max_frames}")


def install_stop_signals(
    stop: threading.Event, signals: Iterable[signal.Signals] = (signal.SIGINT, signal.SIGTERM)
) -> Callable[[], None]:
    """Make SIGINT/SIGTERM set ``stop`` (the loop then ends, flushes and prints its summary).

    Returns
    -------
    callable
        Restores the previous handlers (so a second Ctrl-C during the final flush interrupts it).
    """

    def handler(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, handler) for sig in signals}

    def restore() -> None:
        for sig, old in previous.items():
            signal.signal(sig, old)

    return restore


def run(args: argparse.Namespace) -> int:
    from hil.telemetry import TelemetryPublisher, TickBuffer, new_recording_id
    from hil.wire.bus import BusUnavailableError, open_bus

    try:
        _check_args(args)
        codec = FrameCodec(args.dbc)
    except (MonitorArgumentError, OSError, ValueError) as exc:
        return fail("hil monitor", exc)
    from hil.wire.buslog import BusLogError, BusLogger

    try:
        log_writer = BusLogger(args.log) if args.log is not None else None
    except BusLogError as exc:
        return fail("hil monitor", exc)
    try:
        bus = open_bus(args, default_interface="virtual", default_channel="rudder-hil")
    except BusUnavailableError as exc:
        if log_writer is not None:
            log_writer.close()
        return fail("hil monitor", exc)
    run_dir = make_run_dir(args, "monitor")
    schema = bus_schema(codec)
    buffer = TickBuffer(schema, capacity=65536)
    publisher = TelemetryPublisher(
        [buffer],
        args.rerun,
        recording_id=args.recording_id or new_recording_id(),
        default_save_path=run_dir / "monitor.rrd",
        blueprint_schemas=[schema],
    ).start()
    bitrate = int(getattr(args, "bitrate", None) or DEFAULT_BITRATE)
    monitor = BusMonitor(codec, telemetry=buffer, bitrate=bitrate, data_bitrate=getattr(args, "data_bitrate", None))
    stop = threading.Event()
    restore_signals = install_stop_signals(stop)
    where = ", ".join(str(p) for p in publisher.sinks.save_paths) or "no file"
    print(
        f"hil monitor: listening on {bus.channel_info}; recording to {where}"
        + (f"; bus log {args.log}" if args.log else "")
        + " (Ctrl-C to stop)",
        flush=True,
    )
    try:
        summary = monitor_bus(
            bus, monitor, duration_s=args.duration, max_frames=args.max_frames, log_writer=log_writer, stop=stop
        )
    finally:
        restore_signals()
        stats = publisher.close()
        log_stats = log_writer.close() if log_writer is not None else None
        bus.shutdown()
    print(summary.format(), flush=True)
    if log_stats is not None:
        print("  " + log_stats.format(), flush=True)
    print(f"  telemetry: rows sent {stats.rows_sent[SOURCE]}, dropped {stats.rows_dropped[SOURCE]}", flush=True)
    if args.summary_json:
        write_json(args.summary_json, summary.to_dict())
    return 0
