"""Bounded, preallocated ring buffer between the real-time tick and the publisher thread.

One producer (the tick) calls :meth:`TickBuffer.push`; one consumer (the publisher)
calls :meth:`TickBuffer.drain`. No lock: the producer writes the row into slot
``written % capacity`` and only then advances ``written`` (a single int store, atomic
under the GIL). The consumer copies the slots it has not read yet and re-reads
``written`` after copying; any row the producer may have overwritten meanwhile is
discarded and counted as dropped. So the producer never waits, a slow consumer loses
the oldest rows, and every lost row is counted.

This module does not import Rerun.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from hil.telemetry.schema import TelemetrySchema

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class Drained:
    """Rows taken out of a :class:`TickBuffer` by one :meth:`TickBuffer.drain`.

    Attributes
    ----------
    ticks : ndarray of int64, shape (n,)
        Tick numbers.
    times_s : ndarray of float64, shape (n,)
        Simulation / loop time of each row [s].
    wall_s : ndarray of float64, shape (n,)
        Wall-clock time when the row was pushed [s since the Unix epoch].
    values : ndarray of float64, shape (n, n_fields)
        The rows, SI, columns as in the schema.
    dropped : int
        Rows lost (overwritten before this drain could copy them) since the previous drain.
    dropped_total : int
        Rows lost since the buffer was created.
    """

    ticks: IntArray
    times_s: FloatArray
    wall_s: FloatArray
    values: FloatArray
    dropped: int
    dropped_total: int

    def __len__(self) -> int:
        return int(self.ticks.shape[0])


class TickBuffer:
    """Fixed-capacity ring of tick rows for one schema.

    Parameters
    ----------
    schema : TelemetrySchema
        Defines the row width (``schema.n_fields``) and the source name.
    capacity : int
        Rows kept before the oldest are overwritten. At 1 kHz and a 40 ms publisher
        period, 40 rows are needed; the default 8192 (8 s) absorbs long viewer stalls.

    Raises
    ------
    ValueError
        If ``capacity`` < 2.
    """

    def __init__(self, schema: TelemetrySchema, capacity: int = 8192) -> None:
        if capacity < 2:
            raise ValueError(f"TickBuffer capacity must be >= 2, got {capacity}")
        self.schema = schema
        self.capacity = int(capacity)
        self._values: FloatArray = np.zeros((self.capacity, schema.n_fields), dtype=np.float64)
        self._ticks: IntArray = np.zeros(self.capacity, dtype=np.int64)
        self._times: FloatArray = np.zeros(self.capacity, dtype=np.float64)
        self._wall: FloatArray = np.zeros(self.capacity, dtype=np.float64)
        self._row_shape = (schema.n_fields,)
        # Rows ever pushed (producer-owned) and rows ever consumed or dropped (consumer-owned).
        self._written = 0
        self._read = 0
        self._dropped_total = 0

    # -- producer side -------------------------------------------------------------------

    def push(self, tick: int, time_s: float, values: FloatArray) -> None:
        """Append one row; never blocks; overwrites the oldest row when full.

        Parameters
        ----------
        tick : int
            Tick number (monotonic within a run).
        time_s : float
            Loop / simulation time of the tick [s].
        values : ndarray of float64, shape (n_fields,)
            The row, SI, columns as in the schema. Copied.

        Raises
        ------
        ValueError
            If ``values`` has the wrong shape.
        """
        if values.shape != self._row_shape:
            raise ValueError(
                f"TickBuffer[{self.schema.source}].push: values shape {values.shape}, expected {self._row_shape}"
            )
        i = self._written
        slot = i % self.capacity
        self._values[slot] = values
        self._ticks[slot] = tick
        self._times[slot] = time_s
        self._wall[slot] = time.time()
        # Publish the row only after it is complete.
        self._written = i + 1

    # -- consumer side -------------------------------------------------------------------

    @property
    def pushed(self) -> int:
        """Rows pushed since creation."""
        return self._written

    @property
    def dropped_total(self) -> int:
        """Rows lost since creation (as counted by the drains so far)."""
        return self._dropped_total

    @property
    def pending(self) -> int:
        """Rows pushed but not yet drained or dropped (may exceed capacity before a drain)."""
        return self._written - self._read

    def drain(self, max_rows: int | None = None) -> Drained:
        """Copy out the rows not yet read, oldest first.

        Parameters
        ----------
        max_rows : int, optional
            Take at most this many (the oldest); the rest stay for the next drain.

        Returns
        -------
        Drained
            The copied rows and the drop counts.
        """
        cap = self.capacity
        start = self._read
        end = self._written
        dropped = 0
        # The row being written right now occupies slot ``end % cap``: it held row end-cap.
        if end - start > cap - 1:
            dropped += end - start - (cap - 1)
            start = end - (cap - 1)
        if max_rows is not None and end - start > max_rows:
            end = start + max_rows
        idx = np.arange(start, end, dtype=np.int64) % cap
        ticks = self._ticks[idx]
        times = self._times[idx]
        wall = self._wall[idx]
        values = self._values[idx]
        # Anything the producer reached while we copied is suspect: drop it.
        now = self._written
        oldest_safe = now - (cap - 1)
        if oldest_safe > start:
            lost = min(oldest_safe, end) - start
            dropped += lost
            ticks, times, wall, values = ticks[lost:], times[lost:], wall[lost:], values[lost:]
            start += lost
        self._read = end
        self._dropped_total += dropped
        return Drained(ticks, times, wall, values, dropped, self._dropped_total)

    def __repr__(self) -> str:
        return (
            f"TickBuffer({self.schema.source!r}, capacity={self.capacity}, pushed={self._written}, "
            f"dropped={self._dropped_total})"
        )
