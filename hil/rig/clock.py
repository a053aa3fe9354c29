"""Fixed-rate timing on absolute deadlines, and fixed-memory timing statistics.

Deadlines are ``t0 + k T`` (no drift: lateness never accumulates). The wait sleeps
until ``spin_s`` before the deadline and spins the rest, since ``time.sleep`` alone
wakes up to a scheduler quantum late. A tick that starts more than one period late
is an overrun: the missed deadlines are skipped (counted), never replayed in a burst.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil import jit

H_COUNT, H_TOTAL, H_MAX = range(3)
"""Entries of a histogram's ``stats`` row: samples, their sum [s], the largest [s]."""


class LatencyHistogram:
    """Streaming histogram of durations with 1 us bins up to ``max_us`` (fixed memory).

    Percentiles are exact to one bin; the maximum is exact. The bins and the three statistics are numpy
    rows, so :class:`LoopTiming` keeps its five histograms as rows of one block that the tick's compiled
    accounting (:func:`add_spans`) updates in one call.

    Parameters
    ----------
    max_us : int
        The last bin [us]; longer samples count in one overflow bin.
    bins, stats : ndarray, optional
        The (max_us + 2,) int64 bins and (3,) float64 statistics (``H_*``) to count into (rows of a block);
        default new zeroed arrays.
    """

    __slots__ = ("_bins", "_stats", "max_us")

    def __init__(
        self, max_us: int = 50_000, *, bins: NDArray[np.int64] | None = None, stats: NDArray[np.float64] | None = None
    ) -> None:
        self.max_us = max_us
        self._bins = np.zeros(max_us + 2, dtype=np.int64) if bins is None else bins
        self._stats = np.zeros(3) if stats is None else stats
        if self._bins.shape != (max_us + 2,) or self._stats.shape != (3,):
            raise ValueError(f"histogram rows of shape {self._bins.shape} and {self._stats.shape} for max_us {max_us}")

    @property
    def count(self) -> int:
        """Samples added."""
        return int(self._stats[H_COUNT])

    @property
    def total_s(self) -> float:
        """Their sum [s]."""
        return float(self._stats[H_TOTAL])

    @property
    def max_s(self) -> float:
        """The largest [s] (0 when empty)."""
        return float(self._stats[H_MAX])

    def add(self, seconds: float) -> None:
        us = int(seconds * 1e6)
        self._bins[us if 0 <= us <= self.max_us else (0 if us < 0 else self.max_us + 1)] += 1
        stats = self._stats
        stats[H_COUNT] += 1
        stats[H_TOTAL] += seconds
        if seconds > stats[H_MAX]:
            stats[H_MAX] = seconds

    def merge(self, other: LatencyHistogram) -> None:
        """Add ``other``'s samples (bin by bin; same range)."""
        if other.max_us != self.max_us:
            raise ValueError(f"histograms of different ranges ({self.max_us} and {other.max_us} us)")
        self._bins += other._bins
        self._stats[H_COUNT] += other._stats[H_COUNT]
        self._stats[H_TOTAL] += other._stats[H_TOTAL]
        self._stats[H_MAX] = max(self._stats[H_MAX], other._stats[H_MAX])

    def percentile_s(self, q: float) -> float:
        """The ``q``-th percentile (0..100) [s], to 1 us (NaN when empty)."""
        count = self.count
        if count == 0:
            return float("nan")
        rank = max(1, int(np.ceil(q / 100.0 * count)))
        index = int(np.searchsorted(np.cumsum(self._bins), rank))
        return min(index, self.max_us + 1) * 1e-6

    def summary_us(self) -> dict[str, float]:
        """``{"p50", "p99", "max", "mean"}`` in microseconds."""
        if self.count == 0:
            return {"p50": float("nan"), "p99": float("nan"), "max": float("nan"), "mean": float("nan")}
        return {
            "p50": self.percentile_s(50) * 1e6,
            "p99": self.percentile_s(99) * 1e6,
            "max": self.max_s * 1e6,
            "mean": self.total_s / self.count * 1e6,
        }


@jit.kernel
def add_spans(
    bins: Any, stats: Any, lateness_s: float, io_s: float, compute_s: float, telemetry_s: float, push_s: float
) -> None:
    """:meth:`LatencyHistogram.add` of one tick's five spans [s] into the rows of ``bins`` ((5, max_us + 2) int64)
    and ``stats`` ((5, 3) float64), in :class:`LoopTiming`'s order (lateness, I/O, compute, telemetry, push);
    a NaN span is not counted."""
    top = bins.shape[1] - 2
    for h in range(5):
        if h == 0:
            seconds = lateness_s
        elif h == 1:
            seconds = io_s
        elif h == 2:
            seconds = compute_s
        elif h == 3:
            seconds = telemetry_s
        else:
            seconds = push_s
        if seconds != seconds:
            continue
        us = int(seconds * 1e6)
        bins[h, us if 0 <= us <= top else (0 if us < 0 else top + 1)] += 1
        stats[h, H_COUNT] += 1
        stats[h, H_TOTAL] += seconds
        if seconds > stats[h, H_MAX]:
            stats[h, H_MAX] = seconds


@dataclass(slots=True)
class TickTiming:
    """Timing of one tick."""

    tick: int
    deadline_s: float
    lateness_s: float
    skipped: int
    waited_s: float = 0.0
    """Lockstep: how long the clock waited for the peer's step or answer [s] (0 in realtime)."""


def phased_deadline(event_s: float, phase_s: float, period_s: float, now_s: float) -> float:
    """The first deadline ``phase_s`` after an event of a periodic peer (``event_s + phase_s + m period_s``,
    the smallest one after ``now_s``), all on one clock [s]: so a node ticks a fixed time after its peer
    sends (the controller after the actuators' feedback: the command latency is that phase plus its
    compute, not a random share of a period)."""
    if not period_s > 0:
        raise ValueError(f"period must be > 0 s, got {period_s}")
    first = event_s + phase_s
    if first <= now_s:
        first += (int((now_s - first) / period_s) + 1) * period_s
    return first


class FixedRateClock:
    """Wake up once per ``period_s`` on absolute deadlines.

    Parameters
    ----------
    period_s : float
        Tick period [s].
    spin_s : float
        How long before each deadline to stop sleeping and spin [s].
    """

    def __init__(self, period_s: float, *, spin_s: float = 200e-6) -> None:
        if not period_s > 0:
            raise ValueError(f"period must be > 0 s, got {period_s}")
        self.period_s = period_s
        self.spin_s = spin_s
        self.tick = -1
        self.overruns = 0
        self.skipped_ticks = 0
        self._t0: float | None = None

    def start(self, t0_s: float | None = None) -> None:
        """Tick 0 is due at ``t0_s`` (default: now)."""
        self._t0 = time.perf_counter() if t0_s is None else t0_s
        self.tick = -1

    def wait_next(self) -> TickTiming:
        """Block until the next deadline; skip deadlines already more than one period past."""
        if self._t0 is None:
            self.start()
        assert self._t0 is not None
        self.tick += 1
        deadline = self._t0 + self.tick * self.period_s
        now = time.perf_counter()
        skipped = 0
        if now - deadline > self.period_s:
            # Overrun: jump to the latest deadline that has passed instead of bursting through the backlog.
            skipped = int((now - deadline) / self.period_s)
            self.tick += skipped
            self.overruns += 1
            self.skipped_ticks += skipped
            deadline = self._t0 + self.tick * self.period_s
        else:
            remaining = deadline - now - self.spin_s
            if remaining > 0:
                time.sleep(remaining)
            while time.perf_counter() < deadline:
                pass
            now = time.perf_counter()
        return TickTiming(self.tick, deadline, now - deadline, skipped)


@dataclass
class LoopTiming:
    """Per-tick timing statistics of a node's loop."""

    lateness: LatencyHistogram
    compute: LatencyHistogram
    io: LatencyHistogram
    telemetry: LatencyHistogram
    telemetry_push: LatencyHistogram = field(default_factory=LatencyHistogram)
    """The hand-over alone (``TickBuffer.push``), inside ``telemetry`` (which also gathers the row)."""
    ticks: int = 0
    overruns: int = 0
    skipped_ticks: int = 0
    _block: tuple[NDArray[np.int64], NDArray[np.float64]] | None = field(default=None, repr=False, compare=False)
    """The bins and statistics of the five histograms as rows of two arrays (:meth:`new`), for :func:`add_spans`."""

    @classmethod
    def new(cls, max_us: int = 50_000) -> LoopTiming:
        bins = np.zeros((5, max_us + 2), dtype=np.int64)
        stats = np.zeros((5, 3))
        # The order of add_spans: lateness, I/O, compute, telemetry, push.
        lateness, io, compute, telemetry, push = (
            LatencyHistogram(max_us, bins=bins[h], stats=stats[h]) for h in range(5)
        )
        return cls(lateness, compute, io, telemetry, push, _block=(bins, stats))

    def add_tick(self, lateness_s: float, io_s: float, compute_s: float, telemetry_s: float, push_s: float) -> None:
        """Count one tick and its spans [s] (``push_s`` NaN: no telemetry push): :meth:`LatencyHistogram.add`
        of each, in one compiled call (:func:`add_spans`) when the histograms are the rows of :meth:`new`'s
        block (in Python they were the clock's whole cost in a profile: about 15k instructions a tick)."""
        self.ticks += 1
        block = self._block
        if block is None:
            for h, seconds in (
                (self.lateness, lateness_s),
                (self.io, io_s),
                (self.compute, compute_s),
                (self.telemetry, telemetry_s),
                (self.telemetry_push, push_s),
            ):
                if seconds == seconds:
                    h.add(seconds)
            return
        if not _ADD_SPANS:  # the one signature every block has
            _ADD_SPANS.append(_entry_point(add_spans, (*block, 0.0, 0.0, 0.0, 0.0, 0.0)))
        _ADD_SPANS[0](block[0], block[1], lateness_s, io_s, compute_s, telemetry_s, push_s)

    def summary(self) -> dict[str, object]:
        return {
            "ticks": self.ticks,
            "overruns": self.overruns,
            "skipped_ticks": self.skipped_ticks,
            "overrun_pct": 100.0 * self.overruns / self.ticks if self.ticks else 0.0,
            "wake_lateness_us": self.lateness.summary_us(),
            "compute_us": self.compute.summary_us(),
            "io_us": self.io.summary_us(),
            "telemetry_us": self.telemetry.summary_us(),
            "telemetry_push_us": self.telemetry_push.summary_us(),
        }

    def format(self) -> str:
        def row(name: str, h: LatencyHistogram) -> str:
            s = h.summary_us()
            return f"  {name:<14} p50 {s['p50']:8.1f} us  p99 {s['p99']:8.1f} us  max {s['max']:8.1f} us"

        pct = 100.0 * self.overruns / self.ticks if self.ticks else 0.0
        rows = [
            f"  ticks {self.ticks}, overruns {self.overruns} ({pct:.3f}%), skipped ticks {self.skipped_ticks}",
            row("wake lateness", self.lateness),
            row("compute", self.compute),
            row("I/O", self.io),
        ]
        # A node that hands no telemetry over (the emulator's rows are part of its compute) prints no NaN rows.
        rows += [
            row(name, h)
            for name, h in (("telemetry", self.telemetry), ("  of it: push", self.telemetry_push))
            if h.count
        ]
        return "\n".join(rows)


_ADD_SPANS: list[Callable[..., None]] = []
""":func:`add_spans`' entry point for a block of :meth:`LoopTiming.new` (once resolved; a module global, so a
summary that holds a LoopTiming still pickles)."""


def _entry_point(kernel: Any, args: tuple[Any, ...]) -> Callable[..., Any]:
    """The compiled ``kernel``'s entry point for the types of ``args`` (compiled, or loaded from the cache, now):
    a caller that passes the same arrays every tick skips the dispatcher's per-argument type check. The plain
    function under ``NUMBA_DISABLE_JIT``."""
    if not hasattr(kernel, "compile"):
        plain: Callable[..., Any] = kernel
        return plain
    import numba

    typeof: Any = numba.typeof
    entry: Callable[..., Any] = kernel.compile(tuple(typeof(a) for a in args))
    return entry


@jit.register_warm_up(__name__)
def _warm_up() -> None:
    """Compile the tick's accounting for the block :meth:`LoopTiming.new` makes."""
    timing = LoopTiming.new(max_us=10)
    timing.add_tick(0.0, 0.0, 0.0, 0.0, math.nan)
