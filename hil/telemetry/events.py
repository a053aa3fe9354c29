"""Discrete events (fault injected, channel failed / recovered, mode change...) for the text log.

Events are rare, so a short lock is fine here; the queue is bounded and counts what it
had to drop. The publisher logs them as Rerun ``TextLog`` rows at their own tick and time.

This module does not import Rerun.
"""

from __future__ import annotations

import enum
import threading
import time
from collections import deque
from dataclasses import dataclass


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


class EventQueue:
    """Bounded multi-producer, single-consumer queue of :class:`Event`.

    Parameters
    ----------
    capacity : int
        Events kept; when full the oldest is discarded and counted in :attr:`dropped_total`.
    """

    def __init__(self, capacity: int = 1024) -> None:
        if capacity < 1:
            raise ValueError(f"EventQueue capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self._events: deque[Event] = deque()
        self._lock = threading.Lock()
        self._posted = 0
        self._dropped_total = 0

    def post(self, tick: int, time_s: float, text: str, level: EventLevel = EventLevel.INFO) -> None:
        """Queue an event (a few microseconds; safe from any thread, including the tick)."""
        event = Event(int(tick), float(time_s), str(text), level, time.time())
        with self._lock:
            if len(self._events) >= self.capacity:
                self._events.popleft()
                self._dropped_total += 1
            self._events.append(event)
            self._posted += 1

    def take_all(self) -> list[Event]:
        """Remove and return every queued event, oldest first."""
        with self._lock:
            events = list(self._events)
            self._events.clear()
        return events

    @property
    def posted(self) -> int:
        """Events posted since creation."""
        return self._posted

    @property
    def dropped_total(self) -> int:
        """Events discarded because the queue was full."""
        return self._dropped_total
