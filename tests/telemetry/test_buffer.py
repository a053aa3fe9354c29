"""TickBuffer and EventQueue: ordering, drop-oldest accounting, and lock-free consistency."""

from __future__ import annotations

import sys
import threading

import numpy as np
import pytest

from hil.telemetry import EventLevel, EventQueue, Series, TelemetrySchema, TickBuffer


def small_schema(source: str = "test") -> TelemetrySchema:
    return TelemetrySchema(
        source,
        [
            Series("a", "/test/ab", "", "a", "forces"),
            Series("b", "/test/ab", "", "b", "forces"),
            Series("c", "/test/c", "", "c", "spread"),
        ],
    )


def row_for(tick: int) -> np.ndarray:
    # Every column is derivable from the tick, so a torn row is detectable.
    return np.array([tick, 2.0 * tick, -float(tick)])


def test_drain_returns_rows_in_order_without_drops() -> None:
    buf = TickBuffer(small_schema(), capacity=64)
    for k in range(40):
        buf.push(k, k * 1e-3, row_for(k))
    out = buf.drain()
    assert out.dropped == 0
    np.testing.assert_array_equal(out.ticks, np.arange(40))
    np.testing.assert_allclose(out.times_s, np.arange(40) * 1e-3)
    np.testing.assert_array_equal(out.values, np.stack([row_for(k) for k in range(40)]))
    assert len(buf.drain()) == 0
    assert buf.pending == 0


def test_full_buffer_keeps_newest_and_counts_every_lost_row() -> None:
    cap = 8
    buf = TickBuffer(small_schema(), capacity=cap)
    for k in range(100):
        buf.push(k, k * 1e-3, row_for(k))
    out = buf.drain()
    kept = len(out)
    # One slot is reserved for the row being written, so cap - 1 rows survive.
    assert kept == cap - 1
    np.testing.assert_array_equal(out.ticks, np.arange(100 - kept, 100))
    assert out.dropped == 100 - kept
    assert out.dropped_total == 100 - kept
    for k in range(100, 103):
        buf.push(k, k * 1e-3, row_for(k))
    out2 = buf.drain()
    np.testing.assert_array_equal(out2.ticks, [100, 101, 102])
    assert out2.dropped == 0
    assert buf.dropped_total == 100 - kept


def test_max_rows_leaves_the_rest_for_the_next_drain() -> None:
    buf = TickBuffer(small_schema(), capacity=32)
    for k in range(20):
        buf.push(k, 0.0, row_for(k))
    first = buf.drain(max_rows=5)
    second = buf.drain()
    np.testing.assert_array_equal(np.concatenate([first.ticks, second.ticks]), np.arange(20))


def test_push_rejects_wrong_shape() -> None:
    buf = TickBuffer(small_schema(), capacity=8)
    with pytest.raises(ValueError, match="shape"):
        buf.push(0, 0.0, np.zeros(4))


def test_push_rejects_rows_it_cannot_copy_as_bytes() -> None:
    buf = TickBuffer(small_schema(), capacity=8)
    with pytest.raises(ValueError, match="float64"):
        buf.push(0, 0.0, np.zeros(3, dtype=np.float32))
    with pytest.raises(ValueError, match="contiguous"):
        buf.push(0, 0.0, np.zeros(6)[::2])


def test_one_row_object_pushed_every_tick_copies_its_current_values() -> None:
    """The tick reuses one row (its working memory): each push must copy what it holds then."""
    buf = TickBuffer(small_schema(), capacity=8)
    row = np.zeros(3)
    for k in range(5):
        row[:] = row_for(k)
        buf.push(k, k * 1e-3, row)
    np.testing.assert_array_equal(buf.drain().values, [row_for(k) for k in range(5)])
    buf.push(5, 5e-3, row_for(5))  # another object in between, then the first again
    row[:] = row_for(6)
    buf.push(6, 6e-3, row)
    np.testing.assert_array_equal(buf.drain().values, [row_for(5), row_for(6)])


def test_capacity_must_hold_at_least_two_rows() -> None:
    with pytest.raises(ValueError, match="capacity"):
        TickBuffer(small_schema(), capacity=1)


def test_concurrent_producer_and_consumer_never_yield_torn_rows() -> None:
    """A free-running producer against a small ring: every row read is whole, none is lost uncounted."""
    n = 120_000
    buf = TickBuffer(small_schema(), capacity=16)
    done = threading.Event()
    # Switch threads as often as CPython allows, so the producer lands inside drain().
    previous = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)

    def produce() -> None:
        row = np.zeros(3)
        for k in range(n):
            row[0], row[1], row[2] = k, 2.0 * k, -float(k)
            buf.push(k, k * 1e-3, row)
        done.set()

    producer = threading.Thread(target=produce)
    try:
        producer.start()
        chunks = []
        while not done.is_set():
            chunks.append(buf.drain())
        producer.join()
    finally:
        sys.setswitchinterval(previous)
    chunks.append(buf.drain())
    ticks = np.concatenate([c.ticks for c in chunks])
    values = np.concatenate([c.values for c in chunks])
    times = np.concatenate([c.times_s for c in chunks])
    assert np.all(np.diff(ticks) > 0), "ticks must come out strictly increasing, each once"
    np.testing.assert_array_equal(values[:, 0], ticks)
    np.testing.assert_array_equal(values[:, 1], 2.0 * ticks)
    np.testing.assert_array_equal(values[:, 2], -ticks.astype(float))
    np.testing.assert_allclose(times, ticks * 1e-3)
    assert len(ticks) + buf.dropped_total == n


def test_event_queue_drops_oldest_and_counts() -> None:
    q = EventQueue(capacity=3)
    for k in range(5):
        q.post(k, k * 0.1, f"event {k}", EventLevel.WARN if k % 2 else EventLevel.INFO)
    events = q.take_all()
    assert [e.tick for e in events] == [2, 3, 4]
    assert [e.level for e in events] == [EventLevel.INFO, EventLevel.WARN, EventLevel.INFO]
    assert q.dropped_total == 2
    assert q.posted == 5
    assert q.take_all() == []


def test_event_text_is_cut_to_its_slot_on_a_character_boundary() -> None:
    q = EventQueue(capacity=4, text_bytes=32)
    q.post(1, 0.001, "short")
    q.post(2, 0.002, "Δ" * 40)  # 80 bytes of UTF-8: cut, never mid-character
    q.post(3, 0.003, "after")
    short, long_, after = q.take_all()
    assert short.text == "short"
    assert long_.text == "Δ" * 14 + "..."
    assert len(long_.text.encode()) <= 32
    assert (after.tick, after.time_s, after.text) == (3, 0.003, "after")


def test_event_queue_keeps_exactly_capacity_across_wraps() -> None:
    q = EventQueue(capacity=5)
    taken = []
    for k in range(23):
        q.post(k, k * 1e-3, f"e{k}", EventLevel.ERROR)
        if k % 7 == 6:
            taken += q.take_all()
    taken += q.take_all()
    # Drained at k = 6, 13, 20 and at the end: 7 posted each time, 5 kept, 2 dropped.
    assert [e.tick for e in taken] == [2, 3, 4, 5, 6, 9, 10, 11, 12, 13, 16, 17, 18, 19, 20, 21, 22]
    assert [e.text for e in taken] == [f"e{e.tick}" for e in taken]
    assert all(e.level is EventLevel.ERROR for e in taken)
    assert q.dropped_total == 6
    assert q.posted == 23


def test_a_dropped_segment_leaves_no_descriptor_holding_its_memory() -> None:
    """Unlinked and unreferenced, a segment is gone: no open descriptor keeps its memory (a test session
    once held hundreds of them, 18 GB of shared memory, until the machine ran out)."""
    import gc
    import os
    from pathlib import Path

    from hil.telemetry.shm import SharedArrays

    def open_segments(prefix: str) -> list[str]:
        fds = Path("/proc/self/fd")
        return [t for t in (os.readlink(fds / f) for f in os.listdir(fds) if (fds / f).exists()) if prefix in t]

    prefix = f"hil_leaktest_{os.getpid()}"
    shared = SharedArrays.create(prefix, {"values": ("<f8", (1024, 8))})
    view = shared.arrays["values"]
    view[:] = 1.0  # views outlive close() attempts: the case that leaked
    shared.unlink()
    assert len(open_segments(prefix)) <= 1, "one descriptor at most: the mapping's own, while it is used"
    del shared, view
    gc.collect()
    assert open_segments(prefix) == []
