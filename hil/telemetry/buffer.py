"""Bounded, preallocated ring buffer in shared memory between the real-time tick and the publisher.

One producer (the tick, in the real-time process) calls :meth:`TickBuffer.push`; one
consumer (the publisher, normally in its own process) calls :meth:`TickBuffer.drain`.
Rows, ticks, times and the write index all live in one ``multiprocessing.shared_memory``
segment (see :mod:`hil.telemetry.shm`); pickling a buffer (as ``multiprocessing`` does
when it starts the publisher process) attaches the other process to the same segment.

No lock: the producer writes the row into slot ``written % capacity`` and only then
stores the new ``written`` (one aligned 8-byte store). The consumer copies the slots it
has not read yet and re-reads ``written`` after copying; any row the producer may have
overwritten meanwhile is discarded and counted as dropped. So the producer never waits,
a slow consumer loses the oldest rows, and every lost row is counted. The consumer's
read index and drop count are in the segment too, so both processes can read them.

This module does not import Rerun.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from hil.arrays import FloatArray, IntArray
from hil.telemetry.schema import TelemetrySchema
from hil.telemetry.shm import ArraySpec, SharedArrays

# Header words (int64): the producer's word and the consumer's words sit on different cache lines.
_WRITTEN = 0
_READ = 8
_DROPPED = 9
_HEADER_WORDS = 16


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
        The segment holds ``capacity * (n_fields + 3) * 8`` bytes.

    Raises
    ------
    ValueError
        If ``capacity`` < 2.
    """

    def __init__(self, schema: TelemetrySchema, capacity: int = 8192, *, _attach: SharedArrays | None = None) -> None:
        if capacity < 2:
            raise ValueError(f"TickBuffer capacity must be >= 2, got {capacity}")
        self.schema = schema
        self.capacity = int(capacity)
        self._row_shape = (schema.n_fields,)
        shared = _attach or SharedArrays.create(
            f"hil_tb_{schema.source}",
            {
                "header": ("<i8", (_HEADER_WORDS,)),
                "ticks": ("<i8", (self.capacity,)),
                "times": ("<f8", (self.capacity,)),
                "wall": ("<f8", (self.capacity,)),
                "values": ("<f8", (self.capacity, schema.n_fields)),
            },
        )
        self._shared = shared
        a = shared.arrays
        self._header: IntArray = a["header"]  # type: ignore[assignment]
        self._ticks: IntArray = a["ticks"]  # type: ignore[assignment]
        self._times: FloatArray = a["times"]  # type: ignore[assignment]
        self._wall: FloatArray = a["wall"]  # type: ignore[assignment]
        self._values: FloatArray = a["values"]  # type: ignore[assignment]
        # memoryview stores cost ~30 ns against ~100 ns for a numpy scalar store: the tick uses these.
        self._header_mv = shared.memoryview_of("header", "q")
        self._ticks_mv = shared.memoryview_of("ticks", "q")
        self._times_mv = shared.memoryview_of("times", "d")
        self._wall_mv = shared.memoryview_of("wall", "d")
        # A row goes in as one memoryview byte copy (~0.3 us; numpy's row assignment ~1 us).
        self._values_bytes = shared.memoryview_of("values", "B")
        self._row_bytes = 8 * schema.n_fields
        self._last_row: FloatArray | None = None
        self._last_bytes: Any = None
        # Producer-local copy of the write index (the producer is the only writer).
        self._written = int(self._header[_WRITTEN])

    @classmethod
    def _attach_to(cls, name: str, specs: dict[str, ArraySpec], schema: TelemetrySchema, capacity: int) -> TickBuffer:
        return cls(schema, capacity, _attach=SharedArrays.attach(name, specs))

    def __reduce__(self) -> tuple[object, ...]:
        # Pickled into the publisher process: attach there to the same segment.
        return (TickBuffer._attach_to, (self._shared.name, self._shared.specs, self.schema, self.capacity))

    @property
    def shm_name(self) -> str:
        """Name of the shared-memory segment (``/dev/shm/<name>`` on Linux until unlinked)."""
        return self._shared.name

    def unlink(self) -> None:
        """Remove the segment's name (mappings stay valid; pushes still work). Idempotent."""
        self._shared.unlink()

    # -- producer side -------------------------------------------------------------------

    def push(self, tick: int, time_s: float, values: FloatArray) -> None:
        """Append one row; never blocks; overwrites the oldest row when full.

        Parameters
        ----------
        tick : int
            Tick number (monotonic within a run).
        time_s : float
            Loop / simulation time of the tick [s].
        values : ndarray of float64, shape (n_fields,), C-contiguous
            The row, SI, columns as in the schema. Copied.

        Raises
        ------
        ValueError
            If ``values`` has the wrong shape or dtype, or is not contiguous.
        """
        if values is not self._last_row:  # a tick pushes the same row object every time: check it once
            if values.shape != self._row_shape or values.dtype != np.float64 or not values.flags.c_contiguous:
                raise ValueError(
                    f"TickBuffer[{self.schema.source}].push: values {values.dtype} {values.shape}, expected a "
                    f"contiguous float64 row of shape {self._row_shape}"
                )
            # The exported buffer also keeps numpy from resizing the row in place behind our back.
            self._last_row, self._last_bytes = values, values.data.cast("B")
        i = self._written
        slot = i % self.capacity
        n = self._row_bytes
        self._values_bytes[slot * n : slot * n + n] = self._last_bytes
        self._ticks_mv[slot] = tick
        self._times_mv[slot] = time_s
        self._wall_mv[slot] = time.time()
        # Publish the row only after it is complete.
        self._written = i + 1
        self._header_mv[_WRITTEN] = i + 1

    # -- consumer side -------------------------------------------------------------------

    @property
    def pushed(self) -> int:
        """Rows pushed since creation (readable from either process)."""
        return int(self._header_mv[_WRITTEN])

    @property
    def dropped_total(self) -> int:
        """Rows lost since creation (as counted by the drains so far, in whichever process)."""
        return int(self._header_mv[_DROPPED])

    @property
    def pending(self) -> int:
        """Rows pushed but not yet drained or dropped (may exceed capacity before a drain)."""
        return int(self._header_mv[_WRITTEN]) - int(self._header_mv[_READ])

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
        hdr = self._header_mv
        start = int(hdr[_READ])
        end = int(hdr[_WRITTEN])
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
        now = int(hdr[_WRITTEN])
        oldest_safe = now - (cap - 1)
        if oldest_safe > start:
            lost = min(oldest_safe, end) - start
            dropped += lost
            ticks, times, wall, values = ticks[lost:], times[lost:], wall[lost:], values[lost:]
            start += lost
        dropped_total = int(hdr[_DROPPED]) + dropped
        hdr[_DROPPED] = dropped_total
        hdr[_READ] = end
        return Drained(ticks, times, wall, values, dropped, dropped_total)

    def __repr__(self) -> str:
        return (
            f"TickBuffer({self.schema.source!r}, capacity={self.capacity}, pushed={self.pushed}, "
            f"dropped={self.dropped_total}, shm={self.shm_name!r})"
        )
