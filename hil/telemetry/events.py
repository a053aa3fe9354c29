"""Discrete events (fault injected, channel failed / recovered, mode change...) for the text log.

The queue is a shared-memory ring of fixed-size text slots (see :mod:`hil.telemetry.shm`),
so events reach the publisher process without a pipe, a feeder thread or pickling in the
real-time process. Like :class:`~hil.telemetry.buffer.TickBuffer` it is bounded, never
blocks the producer, keeps the newest events and counts every one it loses. Producers in
the real-time process share a local lock (uncontended in the tick, ~0.1 us); one consumer
(the publisher) takes events out with :meth:`EventQueue.take_all`. The publisher logs
them as Rerun ``TextLog`` rows at their own tick and time.

This module does not import Rerun.
"""

from __future__ import annotations

import enum
import threading
import time
from dataclasses import dataclass

from hil.telemetry.shm import ArraySpec, SharedArrays


class EventLevel(enum.Enum):
    """Severity of an event (the names are Rerun's text-log levels)."""

    TRACE = "TRACE"
    DEBUG = "DEBUG"
    INFO = "INFO"
    WARN = "WARN"
    ERROR = "ERROR"
    CRITICAL = "CRITICAL"


@dataclass(frozen=True)
class Event:
    """One event.

    Attributes
    ----------
    tick : int
        Tick at which it happened.
    time_s : float
        Loop / simulation time [s].
    text : str
        Human-readable message, e.g. ``"channel 2 failed: position residual 3.1 mm"``.
    level : EventLevel
        Severity.
    wall_s : float
        Wall-clock time when it was posted [s since the Unix epoch].
    """

    tick: int
    time_s: float
    text: str
    level: EventLevel
    wall_s: float


_LEVELS: tuple[EventLevel, ...] = tuple(EventLevel)
_LEVEL_CODE: dict[EventLevel, int] = {level: i for i, level in enumerate(_LEVELS)}
_ELLIPSIS = b"..."

# Header words (int64), as in TickBuffer: producer's word and consumer's words on separate cache lines.
_POSTED = 0
_READ = 8
_DROPPED = 9
_HEADER_WORDS = 16


def _fit(text: str, max_bytes: int) -> bytes:
    """UTF-8 bytes of ``text``, cut on a character boundary and marked with ``...`` if too long."""
    data = text.encode("utf-8")
    if len(data) <= max_bytes:
        return data
    return data[: max_bytes - len(_ELLIPSIS)].decode("utf-8", "ignore").encode("utf-8") + _ELLIPSIS


class EventQueue:
    """Bounded queue of :class:`Event` in shared memory: producers in one process, one consumer anywhere.

    Parameters
    ----------
    capacity : int
        Events kept; when full the oldest is overwritten and counted in :attr:`dropped_total`.
    text_bytes : int
        Size of a text slot [bytes of UTF-8]; longer texts are cut and end in ``...``.

    Raises
    ------
    ValueError
        If ``capacity`` < 1 or ``text_bytes`` < 16.
    """

    def __init__(self, capacity: int = 1024, text_bytes: int = 256, *, _attach: SharedArrays | None = None) -> None:
        if capacity < 1:
            raise ValueError(f"EventQueue capacity must be >= 1, got {capacity}")
        if text_bytes < 16:
            raise ValueError(f"EventQueue text_bytes must be >= 16, got {text_bytes}")
        self.capacity = int(capacity)
        self.text_bytes = int(text_bytes)
        # One more slot than kept: the slot being written is never read.
        self._slots = self.capacity + 1
        n = self._slots
        shared = _attach or SharedArrays.create(
            "hil_ev",
            {
                "header": ("<i8", (_HEADER_WORDS,)),
                "ticks": ("<i8", (n,)),
                "times": ("<f8", (n,)),
                "wall": ("<f8", (n,)),
                "levels": ("<i4", (n,)),
                "lengths": ("<i4", (n,)),
                "text": ("u1", (n, self.text_bytes)),
            },
        )
        self._shared = shared
        self._header = shared.memoryview_of("header", "q")
        self._ticks = shared.memoryview_of("ticks", "q")
        self._times = shared.memoryview_of("times", "d")
        self._wall = shared.memoryview_of("wall", "d")
        self._levels = shared.memoryview_of("levels", "i")
        self._lengths = shared.memoryview_of("lengths", "i")
        self._text = shared.memoryview_of("text", "B")
        self._lock = threading.Lock()
        self._posted = int(self._header[_POSTED])

    @classmethod
    def _attach_to(cls, name: str, specs: dict[str, ArraySpec], capacity: int, text_bytes: int) -> EventQueue:
        return cls(capacity, text_bytes, _attach=SharedArrays.attach(name, specs))

    def __reduce__(self) -> tuple[object, ...]:
        # Pickled into the publisher process: attach there to the same segment.
        return (EventQueue._attach_to, (self._shared.name, self._shared.specs, self.capacity, self.text_bytes))

    @property
    def shm_name(self) -> str:
        """Name of the shared-memory segment."""
        return self._shared.name

    def unlink(self) -> None:
        """Remove the segment's name (mappings stay valid). Idempotent."""
        self._shared.unlink()

    def post(self, tick: int, time_s: float, text: str, level: EventLevel = EventLevel.INFO) -> None:
        """Queue an event (about a microsecond; never blocks on the consumer; safe from any thread of this process).

        Parameters
        ----------
        tick, time_s, level : int, float, EventLevel
            As the :class:`Event` attributes of those names (tick, loop time [s], severity).
        text : str
            The message (cut to :attr:`text_bytes` bytes of UTF-8).
        """
        data = _fit(str(text), self.text_bytes)
        code = _LEVEL_CODE[level]
        wall = time.time()
        with self._lock:
            i = self._posted
            slot = i % self._slots
            offset = slot * self.text_bytes
            self._text[offset : offset + len(data)] = data
            self._lengths[slot] = len(data)
            self._levels[slot] = code
            self._ticks[slot] = int(tick)
            self._times[slot] = float(time_s)
            self._wall[slot] = wall
            self._posted = i + 1
            # Publish the event only after its slot is complete.
            self._header[_POSTED] = i + 1

    def take_all(self) -> list[Event]:
        """Remove and return every queued event, oldest first (one consumer at a time)."""
        hdr, n, width = self._header, self._slots, self.text_bytes
        start = int(hdr[_READ])
        end = int(hdr[_POSTED])
        dropped = 0
        if end - start > n - 1:
            dropped += end - start - (n - 1)
            start = end - (n - 1)
        raw = []
        for i in range(start, end):
            slot = i % n
            length = min(max(int(self._lengths[slot]), 0), width)
            offset = slot * width
            raw.append(
                (
                    int(self._ticks[slot]),
                    float(self._times[slot]),
                    bytes(self._text[offset : offset + length]),
                    int(self._levels[slot]),
                    float(self._wall[slot]),
                )
            )
        # Slots the producer reached while we copied are suspect: drop them.
        oldest_safe = int(hdr[_POSTED]) - (n - 1)
        if oldest_safe > start:
            lost = min(oldest_safe, end) - start
            dropped += lost
            raw = raw[lost:]
        hdr[_DROPPED] = int(hdr[_DROPPED]) + dropped
        hdr[_READ] = end
        levels = _LEVELS
        return [
            Event(
                tick,
                t,
                data.decode("utf-8", "replace"),
                levels[code] if 0 <= code < len(levels) else EventLevel.INFO,
                w,
            )
            for tick, t, data, code, w in raw
        ]

    @property
    def posted(self) -> int:
        """Events posted since creation (readable from either process)."""
        return int(self._header[_POSTED])

    @property
    def dropped_total(self) -> int:
        """Events overwritten before the consumer took them (counted by :meth:`take_all`)."""
        return int(self._header[_DROPPED])

    @property
    def pending(self) -> int:
        """Events posted but not yet taken or dropped."""
        return int(self._header[_POSTED]) - int(self._header[_READ])
