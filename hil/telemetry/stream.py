"""What both ends of the publisher share: the Rerun stream's names and the publisher's counts.

:mod:`hil.telemetry.publisher` (caller side, no Rerun) and :mod:`hil.telemetry.core` (Rerun
side, in the publisher process or a thread) both use these; keeping them here lets the two
depend on this module instead of on each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field

APPLICATION_ID = "rudder-hil"
TICK_TIMELINE = "tick"
SIM_TIME_TIMELINE = "sim_time"
WALL_TIME_TIMELINE = "wall_time"


@dataclass
class PublisherStats:
    """Counts kept by a publisher (read them after :meth:`~hil.telemetry.publisher.TelemetryPublisher.close`).

    Attributes
    ----------
    rows_sent : dict of str to int
        Tick rows sent, per source.
    rows_dropped : dict of str to int
        Tick rows lost to a full buffer, per source.
    events_sent : int
        Events sent as text-log rows (including the publisher's own drop warnings).
    events_dropped : int
        Events lost to a full event queue.
    cycles : int
        Drain-and-send cycles run.
    send_time_s : float
        Wall time spent inside drain-and-send cycles [s].
    errors : int
        Cycles that raised (logged, then the publisher carries on), plus a failed start,
        flush or shutdown of the publisher process.
    publisher_pid : int
        Process that ran the Rerun calls (differs from the caller's in process mode; 0 if
        it never came up).
    failure : str
        Why the publisher process stopped publishing before it was closed (never ready,
        failed to start, killed), or empty. Then ``rows_sent`` are the rows it drained
        before (its sink's unflushed tail may be lost too) and ``rows_dropped`` every
        other row pushed.
    """

    rows_sent: dict[str, int] = field(default_factory=dict)
    rows_dropped: dict[str, int] = field(default_factory=dict)
    events_sent: int = 0
    events_dropped: int = 0
    cycles: int = 0
    send_time_s: float = 0.0
    errors: int = 0
    publisher_pid: int = 0
    failure: str = ""
