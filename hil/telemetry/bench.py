"""Benchmarks of the telemetry path (print numbers; nothing here asserts).

Run::

    .venv/bin/python -m hil.telemetry.bench            # push/post cost, publisher cost, thread vs process
    .venv/bin/python -c "from hil.telemetry.bench import compare_modes; compare_modes()"
    .venv/bin/python -c "from hil.telemetry.bench import push_cost; push_cost()"
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from hil.telemetry.buffer import TickBuffer
from hil.telemetry.events import EventLevel, EventQueue
from hil.telemetry.publisher import TelemetryPublisher
from hil.telemetry.schema import controller_schema, plant_schema
from hil.telemetry.sinks import parse_rerun_spec


def _percentiles_us(samples_s: np.ndarray) -> str:
    us = samples_s * 1e6
    return (
        f"p50 {np.percentile(us, 50):.2f} us  p99 {np.percentile(us, 99):.2f} us  max {us.max():.1f} us  (n={us.size})"
    )


def push_cost(n: int = 100_000, capacity: int = 8192, *, paced: bool = False) -> dict[str, float]:
    """Time what one tick does for telemetry: fill a controller row and push it.

    Each sample covers writing 52 SI values into the preallocated row (a numpy
    assignment, as the tick does) plus :meth:`TickBuffer.push`. No consumer runs, so the
    ring wraps (the drop path costs the producer nothing).

    ``paced=True`` spins 1 ms before each push, as a 1 kHz loop does: on a shared
    machine the caches are then cold and every small operation costs several times more.

    Returns
    -------
    dict
        ``p50_us``, ``p99_us``, ``max_us``.
    """
    schema = controller_schema()
    buf = TickBuffer(schema, capacity)
    row = np.zeros(schema.n_fields)
    state = np.random.default_rng(0).standard_normal(schema.n_fields)
    samples = np.empty(n)
    clock = time.perf_counter
    for k in range(n):
        if paced:
            deadline = clock() + 1e-3
            while clock() < deadline:
                pass
        t0 = clock()
        row[:] = state
        buf.push(k, k * 1e-3, row)
        samples[k] = clock() - t0
    how = "paced 1 kHz" if paced else "back to back"
    print(f"push_cost ({how}; fill row + TickBuffer.push, {schema.n_fields} fields): {_percentiles_us(samples)}")
    us = samples * 1e6
    return {"p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99)), "max_us": float(us.max())}


def publish_cost(seconds: float = 2.0, rate_hz: float = 1000.0) -> dict[str, float]:
    """Cost of publishing both standard schemas to a file sink (no real-time loop).

    Pushes ``seconds * rate_hz`` rows into a controller and a plant buffer in
    40 ms batches and times :meth:`TelemetryPublisher.publish_now` per batch.
    """
    n = int(seconds * rate_hz)
    batch = int(0.04 * rate_hz)
    with tempfile.TemporaryDirectory() as tmp:
        bufs = [TickBuffer(controller_schema(), 8192), TickBuffer(plant_schema(), 8192)]
        # Thread mode: publish_now then times the Rerun work itself, not a round trip to the process.
        pub = TelemetryPublisher(bufs, parse_rerun_spec(f"save:{Path(tmp) / 'bench.rrd'}"), mode="thread")
        rows = [np.zeros(b.schema.n_fields) for b in bufs]
        cycle_s = []
        for k0 in range(0, n, batch):
            for k in range(k0, min(n, k0 + batch)):
                for b, r in zip(bufs, rows, strict=True):
                    r[:] = k
                    b.push(k, k / rate_hz, r)
            t0 = time.perf_counter()
            pub.publish_now()
            cycle_s.append(time.perf_counter() - t0)
        stats = pub.close()
        size = (Path(tmp) / "bench.rrd").stat().st_size
    arr = np.asarray(cycle_s)
    per_s = arr.sum() / seconds
    print(
        f"publish_cost: {len(arr)} cycles of {batch} rows x (52+21 series, 26 entities): "
        f"{_percentiles_us(arr)}; CPU share at {rate_hz:.0f} Hz: {100 * per_s:.1f}% of a core; "
        f"file {size / 1e6:.2f} MB for {seconds:.0f} s; rows sent {stats.rows_sent}"
    )
    return {"cycle_p50_ms": float(np.percentile(arr, 50) * 1e3), "core_share": float(per_s)}


def _summary_us(samples_s: np.ndarray) -> dict[str, float]:
    us = samples_s * 1e6
    return {"p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99)), "max": float(us.max())}


def _iterations_for(work_s: float) -> int:
    """Iterations of ``x += 1.0`` that take ``work_s`` here and now (best of a few tries)."""
    n = 20_000
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        x = 0.0
        for _ in range(n):
            x += 1.0
        best = min(best, time.perf_counter() - t0)
    return max(1, int(n * work_s / best))


def loop_interference(
    seconds: float = 3.0,
    *,
    mode: str = "process",
    yield_between_entities: bool = False,
    spin_s: float = 0.0002,
    work_s: float = 0.0003,
    event_every: int = 1,
    quiet: bool = False,
) -> dict[str, Any]:
    """Lateness and telemetry cost of a 1 kHz hybrid sleep/spin loop logging like ``hil run``.

    Two publishers (controller and plant schema, one each, as ``hil run`` co-schedules
    them) write save sinks. Each tick the loop sleeps until ``spin_s`` before its
    deadline, spins (holding the GIL), records how late it woke, runs a fixed amount of
    pure Python calibrated to ``work_s`` (standing in for the law and the plant step: a
    publisher thread that wants the GIL forces a switch every ``sys.getswitchinterval()``
    of it and then holds the GIL for a whole Rerun call), then does what the
    tick does for telemetry: fills and pushes a controller and a plant row and, every
    ``event_every`` ticks, posts an event. The publishers are up (and started) before the
    loop begins; closing them is outside the timed loop.

    Parameters
    ----------
    seconds : float
        Loop duration [s].
    mode : {"none", "thread", "process"}
        No publisher; the in-process thread (the old design); or the publisher processes.
    yield_between_entities : bool
        Thread mode: ``time.sleep(0)`` between entities.
    spin_s : float
        Spin before each deadline [s].
    work_s : float
        Pure-Python work per tick before the telemetry [s].
    event_every : int
        Ticks between event posts (1: every tick).
    quiet : bool
        Do not print.

    Returns
    -------
    dict
        ``late_us`` / ``work_us`` / ``telemetry_us`` / ``push_us`` / ``post_us`` /
        ``tick_us`` (wake to end of telemetry): p50, p99, max [us];
        ``overruns`` (ticks that ended after the next deadline; the missed deadlines are
        skipped, not replayed, and counted in ``skipped``), ``ticks``,
        ``rows_sent``, ``rows_dropped``, ``events_dropped``, ``publisher_pids``.
    """
    if mode not in ("none", "thread", "process"):
        raise ValueError(f"loop_interference mode must be none, thread or process, got {mode!r}")
    rate = 1000.0
    period = 1.0 / rate
    n = int(seconds * rate)
    with tempfile.TemporaryDirectory() as tmp:
        bufs = [TickBuffer(controller_schema(), 16384), TickBuffer(plant_schema(), 16384)]
        pubs: list[TelemetryPublisher] = []
        if mode != "none":
            pubs = [
                TelemetryPublisher(
                    [b],
                    parse_rerun_spec(f"save:{Path(tmp) / b.schema.source}.rrd"),
                    yield_between_entities=yield_between_entities,
                    mode=mode,  # type: ignore[arg-type]
                )
                for b in bufs
            ]
            for pub in pubs:
                pub.start()
        events = pubs[0].events if pubs else EventQueue(1024)
        work_iterations = _iterations_for(work_s)
        rows = [np.zeros(b.schema.n_fields) for b in bufs]
        state = [np.random.default_rng(i).standard_normal(b.schema.n_fields) for i, b in enumerate(bufs)]
        late = np.empty(n)
        work = np.empty(n)
        push = np.empty(n)
        post = np.empty(n)
        total = np.empty(n)
        tick = np.empty(n)
        overruns = 0
        skipped = 0
        clock = time.perf_counter
        t_start = clock() + 0.01
        slot = 0  # deadline index; a tick that ends past the next deadline skips the missed ones, as hil run does
        for k in range(n):
            deadline = t_start + slot * period
            remaining = deadline - clock() - spin_s
            if remaining > 0:
                time.sleep(remaining)
            while clock() < deadline:
                pass
            woke = clock()
            late[k] = woke - deadline
            x_sum = 0.0
            for _ in range(work_iterations):  # a fixed amount of Python work: GIL stalls lengthen it
                x_sum += 1.0
            now = clock()
            work[k] = now - woke
            for b, r, x in zip(bufs, rows, state, strict=True):
                r[:] = x
                b.push(k, k * period, r)
            t1 = clock()
            if k % event_every == 0:
                events.post(k, k * period, "channel 2 suspect: position residual 3.1 mm", EventLevel.INFO)
            t2 = clock()
            push[k] = t1 - now
            post[k] = t2 - t1
            total[k] = t2 - now
            tick[k] = t2 - woke
            slot += 1
            behind = int((t2 - t_start) / period) + 1 - slot
            if behind > 0:
                overruns += 1
                skipped += behind
                slot += behind
        stats = [p.close() for p in pubs]
        if not pubs:
            for b in bufs:
                b.drain()
    result: dict[str, Any] = {
        "mode": mode,
        "ticks": n,
        "late_us": _summary_us(late),
        "work_us": _summary_us(work),
        "telemetry_us": _summary_us(total),
        "tick_us": _summary_us(tick),
        "push_us": _summary_us(push),
        "post_us": _summary_us(post[::event_every]),
        "overruns": overruns,
        "skipped": skipped,
        "rows_sent": [s.rows_sent for s in stats],
        "rows_dropped": [s.rows_dropped for s in stats],
        "events_dropped": [s.events_dropped for s in stats],
        "publisher_pids": [s.publisher_pid for s in stats],
    }
    if not quiet:
        label = mode + (" (yield)" if yield_between_entities and mode == "thread" else "")
        print(
            f"loop_interference {label}, switchinterval {sys.getswitchinterval() * 1e3:.1f} ms: "
            f"lateness {_percentiles_us(late)}; work {_percentiles_us(work)}; 2 pushes + post "
            f"{_percentiles_us(total)}; overruns {overruns} ({skipped} periods skipped); "
            f"rows sent {result['rows_sent']}, dropped {result['rows_dropped']}"
        )
    return result


def compare_modes(seconds: float = 3.0, rounds: int = 2, switch_interval_s: float = 2e-4) -> dict[str, Any]:
    """In-process thread against publisher process (and no publisher), interleaved in one run.

    Runs :func:`loop_interference` for ``none``, ``thread`` and ``process`` in turn,
    ``rounds`` times, with ``sys.setswitchinterval(switch_interval_s)`` as the real-time
    commands set it, and prints the figures side by side with thread/process ratios. On
    a shared machine only ratios from the same run mean much.

    Returns
    -------
    dict
        Per mode, the per-round results of :func:`loop_interference`.
    """
    previous = sys.getswitchinterval()
    sys.setswitchinterval(switch_interval_s)
    modes = ("none", "thread", "process")
    results: dict[str, list[dict[str, Any]]] = {m: [] for m in modes}
    try:
        for _ in range(rounds):
            for m in modes:
                results[m].append(loop_interference(seconds, mode=m, quiet=True))
    finally:
        sys.setswitchinterval(previous)

    def med(mode: str, key: str, stat: str) -> float:
        return float(np.median([r[key][stat] for r in results[mode]]))

    print(
        f"compare_modes: 1 kHz loop, 0.3 ms of Python work then telemetry per tick, 2 publishers "
        f"(controller + plant save sinks), an event every tick, "
        f"{seconds:g} s x {rounds} rounds interleaved, switchinterval {switch_interval_s * 1e3:g} ms; "
        "medians over rounds [us]"
    )
    header = f"{'':28s}" + "".join(f"{m:>12s}" for m in modes) + f"{'thread/proc':>13s}"
    print(header)
    for key, name in (
        ("late_us", "wake lateness"),
        ("work_us", "tick work (0.3 ms alone)"),
        ("telemetry_us", "telemetry (2 push + post)"),
        ("tick_us", "tick (work + telemetry)"),
        ("push_us", "2 pushes"),
        ("post_us", "event post"),
    ):
        for stat in ("p50", "p99", "max"):
            vals = [med(m, key, stat) for m in modes]
            ratio = vals[1] / vals[2] if vals[2] > 0 else float("nan")
            print(f"{name + ' ' + stat:28s}" + "".join(f"{v:12.2f}" for v in vals) + f"{ratio:13.2f}")
    for key in ("overruns", "skipped"):
        vals = [float(np.median([r[key] for r in results[m]])) for m in modes]
        print(f"{key + ' (median)':28s}" + "".join(f"{v:12.0f}" for v in vals))
    for m in ("thread", "process"):
        print(
            f"  {m}: rows dropped {[r['rows_dropped'] for r in results[m]]}, "
            f"events dropped {[r['events_dropped'] for r in results[m]]}, publisher pids "
            f"{[r['publisher_pids'] for r in results[m]]} (this process {os.getpid()})"
        )
    return results


def _consume_queue(queue: Any, stop: Any) -> None:
    """Consumer process for :func:`event_post_cost`: empties a multiprocessing queue until told to stop."""
    import contextlib
    import queue as queue_module

    while not stop.is_set():
        with contextlib.suppress(queue_module.Empty):
            queue.get(timeout=0.05)


def event_post_cost(n: int = 3000, capacity: int = 1024) -> dict[str, dict[str, float]]:
    """Cost in a paced 1 kHz loop of posting one event: shared-memory ring vs ``multiprocessing.Queue``.

    Both have a consumer in another process (a publisher process with no sinks for the
    ring; a spawned process calling ``get`` for the queue). ``Queue.put_nowait`` only
    appends to a local deque: a feeder thread in *this* process then pickles and writes
    each item to the pipe, holding the GIL, which this figure does not show.

    Returns
    -------
    dict
        ``"ring"`` and ``"mp_queue"``: p50, p99, max [us].
    """
    import multiprocessing
    import queue as queue_module

    text = "channel 2 suspect: position residual 3.1 mm"
    clock = time.perf_counter

    def paced(post: Any) -> np.ndarray:
        samples = np.empty(n)
        for k in range(n):
            deadline = clock() + 1e-3
            while clock() < deadline:
                pass
            t0 = clock()
            post(k)
            samples[k] = clock() - t0
        return samples

    buf = TickBuffer(controller_schema(), 64)
    pub = TelemetryPublisher([buf], parse_rerun_spec("none")).start()
    ring = paced(lambda k: pub.events.post(k, k * 1e-3, text, EventLevel.INFO))
    ring_stats = pub.close()

    ctx = multiprocessing.get_context("spawn")
    q: Any = ctx.Queue(maxsize=capacity)
    stop = ctx.Event()
    consumer = ctx.Process(target=_consume_queue, args=(q, stop), daemon=True)
    consumer.start()
    full = 0

    def put(k: int) -> None:
        nonlocal full
        try:
            q.put_nowait((k, k * 1e-3, text, "INFO", time.time()))
        except queue_module.Full:
            full += 1

    mpq = paced(put)
    stop.set()
    consumer.join(timeout=10)
    q.close()
    q.join_thread()
    print(
        f"event_post_cost ring (shared memory, drop-oldest): {_percentiles_us(ring)}; "
        f"dropped {ring_stats.events_dropped}"
    )
    print(
        f"event_post_cost multiprocessing.Queue.put_nowait (bounded, drop-newest): {_percentiles_us(mpq)}; full {full}"
    )
    return {"ring": _summary_us(ring), "mp_queue": _summary_us(mpq)}


def main() -> int:
    push_cost()
    push_cost(5000, paced=True)
    event_post_cost()
    publish_cost()
    compare_modes()
    return 0


if __name__ == "__main__":
    # A thread doing real work next to the tick can hold the GIL for a whole switch interval.
    if "--switchinterval" in sys.argv:
        sys.setswitchinterval(float(sys.argv[sys.argv.index("--switchinterval") + 1]))
    sys.exit(main())
