"""Bus logs: every frame a node sends and receives, in the formats CAN tools read, and read back.

Writing (:class:`BusLogger`): the node's send and receive paths hand each frame to
:meth:`BusLogger.tx` / :meth:`BusLogger.rx`, one append to a bounded queue (no lock, no
syscall, no copy); a writer thread turns the queued frames into python-can messages with their
direction (``is_rx``) and timestamp and writes them with python-can's writer for the file's
suffix, as :class:`can.Logger` picks it (:data:`LOG_FORMATS`). A full queue drops the frame and
counts it (:attr:`BusLogger.dropped`): the loop never waits for the disk. The writer flushes
every ``flush_period_s``, so a node killed mid-run leaves a log that reads back to the last
flush (text formats and BLF; MF4 is written when the logger closes).

Timestamps: a received frame keeps its own (the kernel's receive stamp on SocketCAN, the
send time on the in-process bus); a sent frame is stamped with the wall clock when the
node sent it.

Reading (:func:`iter_log`): python-can's reader for the suffix, fed through a counting file
so a truncated, corrupted or non-log file raises one :class:`LogReadError` naming the file, the
line (text formats) or byte offset (BLF) and the reason, after every frame read before it.
"""

from __future__ import annotations

import copy
import importlib.util
import io
import math
import os
import re
import threading
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from hil.wire.raw_socketcan import FrameIO

DEFAULT_LOG_NAME = "bus.log"
"""A run folder's bus log when none is named: candump's format."""


@dataclass(frozen=True)
class LogFormat:
    """One log format python-can reads and writes, picked by the file's suffix."""

    suffix: str
    name: str
    binary: bool
    direction: bool
    """python-can's writer and reader keep each frame's direction (``is_rx``)."""
    fd: bool
    """python-can's writer keeps CAN FD frames."""
    needs: str | None = None
    """The package it needs beyond python-can (``asammdf`` for MF4)."""


LOG_FORMATS: dict[str, LogFormat] = {
    ".log": LogFormat(".log", "candump (SocketCAN can-utils)", binary=False, direction=True, fd=True),
    ".asc": LogFormat(".asc", "Vector ASCII", binary=False, direction=True, fd=True),
    ".blf": LogFormat(".blf", "Vector binary logging format", binary=True, direction=True, fd=True),
    ".trc": LogFormat(".trc", "PEAK trace", binary=False, direction=True, fd=False),
    ".csv": LogFormat(".csv", "python-can CSV", binary=False, direction=False, fd=False),
    ".mf4": LogFormat(".mf4", "ASAM MDF 4", binary=True, direction=True, fd=True, needs="asammdf"),
}
"""The formats a node writes and ``hil replay`` reads: python-can's, by suffix (:class:`can.Logger`).

python-can's CSV format has no direction column (every frame reads back as received) and neither
CSV nor TRC writes CAN FD frames."""


class BusLogError(ValueError):
    """A bus log that cannot be written or read (the message names the file and the reason)."""


class LogFormatError(BusLogError):
    """A log file name whose format is unknown, or whose format needs a package that is not installed."""


class LogReadError(BusLogError):
    """A log that stops being readable part-way: truncated, corrupted, or not a log of its suffix's format.

    Attributes
    ----------
    path : Path
    position : str
        Where: ``"line N"`` (text formats) or ``"byte offset N"`` (binary ones).
    reason : str
    frames_read : int
        Frames read (and yielded) before it.
    """

    def __init__(self, path: Path, position: str, reason: str, frames_read: int) -> None:
        self.path, self.position, self.reason, self.frames_read = path, position, reason, frames_read
        super().__init__(f"{path}: {position}: {reason} ({frames_read} frames read before it)")


def log_format(path: Path | str) -> LogFormat:
    """The :class:`LogFormat` of ``path`` by its suffix.

    Raises
    ------
    LogFormatError
        For an unknown suffix, or MF4 without asammdf.
    """
    path = Path(path)
    fmt = LOG_FORMATS.get(path.suffix.lower())
    if fmt is None:
        known = ", ".join(LOG_FORMATS)
        raise LogFormatError(f"{path}: unknown bus log format {path.suffix or '(no suffix)'!r}; known: {known}")
    if fmt.needs is not None and importlib.util.find_spec(fmt.needs) is None:
        raise LogFormatError(f"{path}: {fmt.name} logs need {fmt.needs} (pip install {fmt.needs})")
    return fmt


def open_writer(path: Path | str, *, channel: str = "can0") -> can.io.generic.MessageWriter:
    """python-can's writer for ``path``'s format (the folder is created).

    Raises
    ------
    LogFormatError
        See :func:`log_format`.
    BusLogError
        If the file cannot be created.
    """
    path = Path(path)
    fmt = log_format(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        if fmt.suffix == ".log":
            return can.io.CanutilsLogWriter(path, channel=channel)
        return can.Logger(path)  # python-can's factory picks the writer by suffix
    except OSError as exc:
        raise BusLogError(f"{path}: cannot write the bus log: {exc.strerror or exc}") from exc


@dataclass(frozen=True)
class BusLogStats:
    """What a :class:`BusLogger` did."""

    path: Path
    written: int
    dropped: int
    """Frames the full queue refused (the loop did not wait), or left unwritten after a write error."""
    error: str | None = None

    def format(self) -> str:
        text = f"bus log {self.path}: {self.written} frames"
        if self.dropped:
            text += f", {self.dropped} dropped (queue full or write failed)"
        if self.error:
            text += f"; write error: {self.error}"
        return text


_INTERFACE_NAME = re.compile(r"^[a-z]*can\d{1,3}$|^\d{1,3}$")


def log_channel(channel: object, default: str) -> str | int:
    """The channel a log records for a frame: the interface's (``can0``, ``vcan0``, ``1``), else ``default``.

    The formats number channels (ASC, BLF, TRC take the digits at the end of the name): the in-process
    bus's ``hil-run-<pid>`` would become channel <pid>, past BLF's 16 bits.
    """
    if isinstance(channel, int) and 0 <= channel < 1000:
        return channel
    if isinstance(channel, str) and _INTERFACE_NAME.match(channel):
        return channel
    return default


def copy_frame(
    msg: can.Message, *, timestamp: float, channel: str | int | None = None, is_rx: bool = True
) -> can.Message:
    """``msg`` with another timestamp [s], channel and direction (the frame itself, flags and data, unchanged)."""
    frame = copy.copy(msg)  # python-can's copy: every field of the frame
    frame.timestamp, frame.channel, frame.is_rx = timestamp, channel, is_rx
    return frame


class BusLogger:
    """A node's bus log, written off the tick (see the module docstring).

    Parameters
    ----------
    path : Path
        The log file; its suffix picks the format (:data:`LOG_FORMATS`).
    capacity : int
        Frames the queue holds; beyond it frames are dropped and counted (at 1 kHz and 6 frames a
        tick the default holds about 10 s of traffic).
    flush_period_s : float
        How often the writer thread writes the queued frames and flushes the file [s].
    channel : str
        Channel name written for frames that carry none.

    Raises
    ------
    LogFormatError, BusLogError
        See :func:`open_writer`.
    """

    def __init__(
        self, path: Path | str, *, capacity: int = 65536, flush_period_s: float = 0.1, channel: str = "can0"
    ) -> None:
        if capacity < 1:
            raise ValueError(f"bus log queue capacity must be >= 1, got {capacity}")
        if not flush_period_s > 0:
            raise ValueError(f"bus log flush period must be > 0 s, got {flush_period_s}")
        self.path = Path(path)
        self.format = log_format(self.path)
        self._writer = open_writer(self.path, channel=channel)
        self.channel = channel
        self.capacity = int(capacity)
        self.flush_period_s = float(flush_period_s)
        self.dropped = 0
        """Frames refused by the full queue (written by the node's thread only)."""
        self.written = 0
        self.error: str | None = None
        self._unwritten = 0  # frames taken off the queue after a write error
        self._queue: deque[tuple[can.Message, bool, float]] = deque()
        self._stop = threading.Event()
        self._closed: BusLogStats | None = None
        self._thread = threading.Thread(target=self._run, name=f"bus-log {self.path.name}", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ the node's side: one append
    def tx(self, msg: can.Message) -> None:
        """A frame the node sent (stamped now). Never blocks."""
        queue = self._queue
        if len(queue) < self.capacity:
            queue.append((msg, False, time.time()))
        else:
            self.dropped += 1

    def rx(self, msg: can.Message) -> None:
        """A frame the node received (its own timestamp). Never blocks."""
        queue = self._queue
        if len(queue) < self.capacity:
            queue.append((msg, True, msg.timestamp))
        else:
            self.dropped += 1

    def on_message_received(self, msg: can.Message) -> None:
        """A frame a tap saw, with the direction the bus gave it (python-can's listener interface)."""
        queue = self._queue
        if len(queue) < self.capacity:
            queue.append((msg, bool(msg.is_rx), msg.timestamp))
        else:
            self.dropped += 1

    # ------------------------------------------------------------------ the writer thread
    def _run(self) -> None:
        while not self._stop.wait(self.flush_period_s):
            self._write_queued()
        self._write_queued()

    def _write_queued(self) -> None:
        queue, writer, default = self._queue, self._writer, self.channel
        channels: dict[object, str | int] = {}
        n = 0
        while queue:
            msg, is_rx, stamp = queue.popleft()
            if self.error is not None:
                self._unwritten += 1
                continue
            try:
                channel = channels.get(msg.channel)
                if channel is None:
                    channel = channels[msg.channel] = log_channel(msg.channel, default)
                stamp = stamp if math.isfinite(stamp) else 0.0
                writer.on_message_received(copy_frame(msg, timestamp=stamp, channel=channel, is_rx=is_rx))
            except Exception as exc:  # disk full, a closed file, a writer's own error: count the rest, never raise
                self.error = f"{type(exc).__name__}: {exc}"
                self._unwritten += 1
                continue
            n += 1
        self.written += n
        if n and self.error is None:
            self._flush()

    def _flush(self) -> None:
        writer: Any = self._writer
        try:
            # BLF buffers frames into compressed containers; writing the open container now is what
            # makes a killed node's BLF readable up to here (python-can's only way to do it).
            container = getattr(writer, "_flush", None)
            if callable(container) and self.format.suffix == ".blf":
                container()
            file = getattr(writer, "file", None)
            if file is not None and not file.closed:
                file.flush()
        except (OSError, ValueError) as exc:
            self.error = f"{type(exc).__name__}: {exc}"

    def close(self) -> BusLogStats:
        """Write what is queued, close the file and return the counts (idempotent)."""
        if self._closed is not None:
            return self._closed
        self._stop.set()
        self._thread.join()
        try:
            self._writer.stop()
        except (OSError, ValueError) as exc:
            self.error = self.error or f"{type(exc).__name__}: {exc}"
        self._closed = BusLogStats(self.path, self.written, self.dropped + self._unwritten, self.error)
        return self._closed


class _CountingLines:
    """A text file for python-can's readers that counts the lines handed out (for the error's line number)."""

    def __init__(self, raw: io.BufferedReader, path: Path) -> None:
        self._raw, self.path = raw, path
        self.line = 0
        self.closed = False

    def __iter__(self) -> _CountingLines:
        return self

    def __next__(self) -> str:
        raw = self._raw.readline()
        if not raw:
            raise StopIteration
        self.line += 1
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise _BadInputError(f"not text (byte 0x{raw[exc.start]:02X} at column {exc.start + 1})") from None

    def readline(self) -> str:
        try:
            return next(self)
        except StopIteration:
            return ""

    def close(self) -> None:
        self.closed = True
        self._raw.close()


class _CountingBytes:
    """A binary file for python-can's readers that remembers where each read began and any short read."""

    def __init__(self, raw: io.BufferedReader) -> None:
        self._raw = raw
        self.offset = 0  # where the last read began
        self.position = 0
        self.short_read_at: int | None = None
        self.closed = False

    def read(self, n: int = -1) -> bytes:
        self.offset = self.position
        data = self._raw.read(n)
        self.position += len(data)
        if n is not None and n > 0 and 0 < len(data) < n and self.short_read_at is None:
            self.short_read_at = self.offset
        return data

    def seek(self, offset: int, whence: int = 0) -> int:
        self.position = self._raw.seek(offset, whence)
        return self.position

    def tell(self) -> int:
        return self.position

    def close(self) -> None:
        self.closed = True
        self._raw.close()


class _BadInputError(Exception):
    """Raised inside a counting file; turned into a LogReadError with the position."""


_ASC_TRIGGER = re.compile(r"^begin\s+triggerblock\s+\w+\s+(.*?\d\d:\d\d:\d\d)\.(\d{1,3})(\s.*)$", re.IGNORECASE)


def asc_start_time(path: Path) -> float | None:
    """The time of an ASC log's first frame [s since the epoch], from its ``Begin Triggerblock`` line.

    python-can writes that line's milliseconds without leading zeros (``12:00:01.51`` for 51 ms) and
    reads them as a fraction (510 ms): its absolute stamps were up to 0.9 s off. Here fewer than three
    digits are milliseconds, as python-can wrote them (CANoe always writes three). None: no such line.
    """
    with open(path, "rb") as file:
        for _, raw in zip(range(64), file, strict=False):
            match = _ASC_TRIGGER.match(raw.decode("utf-8", "replace").strip())
            if match:
                head, millis, tail = match.groups()
                text = f"{head}.{int(millis):03d}{tail}"
                try:
                    return float(can.io.ASCReader._datetime_to_timestamp(text))
                except ValueError:
                    return None
    return None


class _ShiftedASC:
    """python-can's ASC reader on relative stamps, shifted to the first frame's time."""

    def __init__(self, file: Any, start_s: float) -> None:
        self._reader = can.io.ASCReader(file, relative_timestamp=True)
        self._start_s = start_s

    def __iter__(self) -> Iterator[can.Message]:
        for msg in self._reader:
            msg.timestamp += self._start_s
            yield msg

    def stop(self) -> None:
        self._reader.stop()


def _reader(fmt: LogFormat, path: Path, file: Any) -> Any:
    if fmt.suffix == ".log":
        return can.io.CanutilsLogReader(file)
    if fmt.suffix == ".asc":
        start = asc_start_time(path)
        if start is not None:
            return _ShiftedASC(file, start)
        return can.io.ASCReader(file, relative_timestamp=False)  # the header's date: absolute stamps
    if fmt.suffix == ".blf":
        return can.io.BLFReader(file)
    if fmt.suffix == ".trc":
        return can.io.TRCReader(file)
    if fmt.suffix == ".csv":
        return can.io.CSVReader(file)
    return can.io.MF4Reader(path)


def iter_log(path: Path | str) -> Iterator[can.Message]:
    """The frames of a bus log, in file order (python-can's reader for the suffix).

    Raises
    ------
    LogFormatError
        Before any frame, for an unknown suffix (or MF4 without asammdf).
    LogReadError
        After the frames read before it: a file that cannot be opened, is truncated, corrupted,
        or is not a log of its suffix's format (file, line or byte offset, reason).
    """
    path = Path(path)
    fmt = log_format(path)
    read = 0
    try:
        raw = open(path, "rb")  # noqa: SIM115 - closed by the reader's stop() below
    except OSError as exc:
        raise LogReadError(path, "byte offset 0", f"cannot open: {exc.strerror or exc}", 0) from exc
    counted: _CountingLines | _CountingBytes = _CountingBytes(raw) if fmt.binary else _CountingLines(raw, path)

    def where() -> str:
        if isinstance(counted, _CountingLines):
            return f"line {counted.line}"
        return f"byte offset {counted.offset}"

    reader: Any = None
    try:
        reader = _reader(fmt, path, counted if fmt.suffix != ".mf4" else None)
        for msg in reader:
            read += 1
            yield msg
    except _BadInputError as exc:
        raise LogReadError(path, where(), str(exc), read) from None
    except Exception as exc:  # whatever python-can's reader raised on a record it could not parse
        raise LogReadError(path, where(), f"not a {fmt.name} record: {type(exc).__name__}: {exc}", read) from None
    finally:
        if reader is not None:
            reader.stop()
        else:
            counted.close()
    if isinstance(counted, _CountingBytes):
        size = os.path.getsize(path)
        if counted.short_read_at is not None:
            raise LogReadError(
                path,
                f"byte offset {counted.short_read_at}",
                f"truncated {fmt.name}: the file ends inside a record ({size} bytes)",
                read,
            )
        if read == 0 and size > 0 and fmt.suffix == ".blf" and counted.position < size:
            raise LogReadError(path, f"byte offset {counted.position}", f"no frame could be read ({size} bytes)", 0)


class LoggedIO:
    """A node's :class:`~hil.wire.raw_socketcan.FrameIO` whose sends and receptions also go to a :class:`BusLogger`."""

    __slots__ = ("_poll", "_rx", "_send", "_tx", "inner")

    def __init__(self, inner: FrameIO, logger: BusLogger) -> None:
        self.inner = inner
        self._send, self._poll = inner.send, inner.poll
        self._tx, self._rx = logger.tx, logger.rx

    def send(self, msg: can.Message) -> None:
        self._send(msg)  # a failed send raises before it is logged: the log holds what went out
        self._tx(msg)

    def poll(self) -> can.Message | None:
        msg = self._poll()
        if msg is not None:
            self._rx(msg)
        return msg


class LoggedBus:
    """A python-can bus whose ``recv`` and ``send`` also log (for the waits that read the bus itself:
    start-up, lockstep); everything else is the bus's own (attribute access is passed through)."""

    def __init__(self, bus: can.BusABC, logger: BusLogger) -> None:
        self.inner: can.BusABC = bus
        self._logger = logger

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = self.inner.recv(timeout)
        if msg is not None:
            self._logger.rx(msg)
        return msg

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)
        self._logger.tx(msg)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)
