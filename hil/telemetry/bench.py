"""Benchmarks of the telemetry path (print numbers; nothing here asserts).

Run::

    .venv/bin/python -m hil.telemetry.bench            # push cost + publisher cost + loop interference
    .venv/bin/python -c "from hil.telemetry.bench import push_cost; push_cost()"
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hil.telemetry.buffer import TickBuffer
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
        pub = TelemetryPublisher(bufs, parse_rerun_spec(f"save:{Path(tmp) / 'bench.rrd'}"))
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


def loop_interference(
    seconds: float = 3.0, *, publisher: bool = True, yield_between_entities: bool = False, spin_s: float = 0.0002
) -> dict[str, float]:
    """Lateness of a 1 kHz hybrid sleep/spin loop that pushes both schemas, with or without publisher.

    The loop sleeps until ``spin_s`` before each deadline, then spins (holding the GIL),
    pushes a controller and a plant row, and records how late it woke. Compare
    ``publisher=False`` (the loop alone) with the publisher running in the same process.
    """
    rate = 1000.0
    n = int(seconds * rate)
    with tempfile.TemporaryDirectory() as tmp:
        bufs = [TickBuffer(controller_schema(), 8192), TickBuffer(plant_schema(), 8192)]
        pub = TelemetryPublisher(
            bufs,
            parse_rerun_spec(f"save:{Path(tmp) / 'bench.rrd'}"),
            yield_between_entities=yield_between_entities,
        )
        if publisher:
            pub.start()
        rows = [np.zeros(b.schema.n_fields) for b in bufs]
        late = np.empty(n)
        push = np.empty(n)
        t_start = time.perf_counter() + 0.01
        for k in range(n):
            deadline = t_start + k / rate
            remaining = deadline - time.perf_counter() - spin_s
            if remaining > 0:
                time.sleep(remaining)
            while time.perf_counter() < deadline:
                pass
            now = time.perf_counter()
            late[k] = now - deadline
            for b, r in zip(bufs, rows, strict=True):
                r[:] = k
                b.push(k, k / rate, r)
            push[k] = time.perf_counter() - now
        stats = pub.close()
    label = "with publisher" if publisher else "no publisher"
    if publisher:
        label += " (yield)" if yield_between_entities else " (no yield)"
    print(
        f"loop_interference {label}, switchinterval {sys.getswitchinterval() * 1e3:.1f} ms: "
        f"lateness {_percentiles_us(late)}; 2 pushes {_percentiles_us(push)}; "
        f"cycles {stats.cycles}, rows sent {stats.rows_sent}, dropped {stats.rows_dropped}"
    )
    return {
        "late_p50_us": float(np.percentile(late, 50) * 1e6),
        "late_p99_us": float(np.percentile(late, 99) * 1e6),
        "late_max_us": float(late.max() * 1e6),
    }


def main() -> int:
    push_cost()
    push_cost(5000, paced=True)
    publish_cost()
    loop_interference(publisher=False)
    loop_interference(publisher=True, yield_between_entities=True)
    loop_interference(publisher=True, yield_between_entities=False)
    return 0


if __name__ == "__main__":
    # A thread doing real work next to the tick can hold the GIL for a whole switch interval.
    if "--switchinterval" in sys.argv:
        sys.setswitchinterval(float(sys.argv[sys.argv.index("--switchinterval") + 1]))
    sys.exit(main())
