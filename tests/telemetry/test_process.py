"""The publisher runs in its own process: pids, shared memory across processes, parent crashes."""

from __future__ import annotations

import gc
import multiprocessing
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from hil.telemetry import (
    EventLevel,
    Series,
    TelemetryPublisher,
    TelemetrySchema,
    TickBuffer,
    controller_schema,
    load_recording,
    parse_rerun_spec,
)

REPO = Path(__file__).resolve().parents[2]
SHM = Path("/dev/shm")

pytestmark = pytest.mark.skipif(not SHM.is_dir(), reason="needs POSIX shared memory under /dev/shm (Linux)")


def gone(pid: int, created: float) -> bool:
    """True when process ``pid`` (started at ``created``) has exited (a zombie counts as exited)."""
    try:
        proc = psutil.Process(pid)
        return bool(proc.create_time() != created or proc.status() == psutil.STATUS_ZOMBIE)
    except psutil.NoSuchProcess:
        return True


def wait_until(condition: object, limit_s: float = 30.0) -> bool:
    """Poll ``condition()`` until true or ``limit_s`` passed (a bound on hanging, not a timing claim)."""
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        if condition():  # type: ignore[operator]
            return True
        time.sleep(0.05)
    return bool(condition())  # type: ignore[operator]


def small_schema() -> TelemetrySchema:
    return TelemetrySchema("xp", [Series("a", "/xp/ab", "", "a", "forces"), Series("b", "/xp/ab", "", "b", "forces")])


def test_publisher_runs_in_another_process_and_cleans_up(tmp_path: Path) -> None:
    buf = TickBuffer(controller_schema(), 256)
    path = tmp_path / "pid.rrd"
    pub = TelemetryPublisher([buf], parse_rerun_spec(f"save:{path}")).start()
    worker = pub.worker_pid
    assert worker is not None and worker != os.getpid()
    created = psutil.Process(worker).create_time()
    assert psutil.Process(worker).ppid() == os.getpid()
    segments = [SHM / buf.shm_name, SHM / pub.events.shm_name]
    assert all(p.exists() for p in segments)
    row = np.zeros(buf.schema.n_fields)
    for k in range(100):
        row[:] = k
        buf.push(k, k * 1e-3, row)
    pub.events.post(42, 0.042, "from the real-time process", EventLevel.INFO)
    stats = pub.close()
    # The Rerun calls ran in the worker, which has exited; the segments are gone.
    assert stats.publisher_pid == worker
    assert stats.rows_sent == {"controller": 100}
    assert gone(worker, created)
    assert not any(p.exists() for p in segments)
    rec = load_recording(path)
    np.testing.assert_array_equal(rec.scalars["/force/controller"].ticks, np.arange(100))
    assert [(t.tick, t.text) for t in rec.texts] == [(42, "from the real-time process")]


def test_thread_mode_publishes_from_this_process(tmp_path: Path) -> None:
    buf = TickBuffer(controller_schema(), 256)
    pub = TelemetryPublisher([buf], parse_rerun_spec(f"save:{tmp_path / 't.rrd'}"), mode="thread").start()
    for k in range(10):
        buf.push(k, k * 1e-3, np.full(buf.schema.n_fields, float(k)))
    stats = pub.close()
    assert pub.worker_pid is None
    assert stats.publisher_pid == os.getpid()
    assert stats.rows_sent == {"controller": 10}


def test_unknown_mode_is_rejected() -> None:
    with pytest.raises(ValueError, match="mode"):
        TelemetryPublisher([TickBuffer(small_schema(), 8)], mode="fork")  # type: ignore[arg-type]


def test_a_buffer_without_publisher_unlinks_its_segment_when_collected() -> None:
    buf = TickBuffer(small_schema(), 8)
    segment = SHM / buf.shm_name
    assert segment.exists()
    del buf
    gc.collect()
    assert not segment.exists()


def produce_rows(buf: TickBuffer, n: int) -> None:
    """Child-process producer: every column derivable from the tick, so torn rows show."""
    row = np.zeros(2)
    for k in range(n):
        row[0], row[1] = k, -2.0 * k
        buf.push(k, k * 1e-3, row)


def test_rows_cross_processes_whole_and_every_loss_is_counted() -> None:
    """A producer in another process against a small ring: rows read here are whole, losses counted."""
    n = 60_000
    buf = TickBuffer(small_schema(), capacity=16)
    producer = multiprocessing.get_context("spawn").Process(target=produce_rows, args=(buf, n))
    producer.start()
    chunks = []
    try:
        while producer.is_alive() or buf.pending:
            chunks.append(buf.drain())
    finally:
        producer.join(timeout=60)
    assert producer.exitcode == 0
    chunks.append(buf.drain())
    ticks = np.concatenate([c.ticks for c in chunks])
    values = np.concatenate([c.values for c in chunks])
    times = np.concatenate([c.times_s for c in chunks])
    assert buf.pushed == n
    assert np.all(np.diff(ticks) > 0), "ticks must come out strictly increasing, each once"
    np.testing.assert_array_equal(values[:, 0], ticks)
    np.testing.assert_array_equal(values[:, 1], -2.0 * ticks)
    np.testing.assert_allclose(times, ticks * 1e-3)
    assert len(ticks) + buf.dropped_total == n
    assert ticks[-1] == n - 1


_KILLED_PARENT = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from hil.telemetry import EventLevel, TelemetryPublisher, TickBuffer, controller_schema, parse_rerun_spec
    buf = TickBuffer(controller_schema(), 4096)
    # A long period: only publish_now and the worker's own flush send anything.
    pub = TelemetryPublisher([buf], parse_rerun_spec("save:" + sys.argv[1]), period_s=60.0).start()
    row = np.zeros(buf.schema.n_fields)
    for k in range(1234):
        if k == 600:
            first = pub.publish_now()
            pub.events.post(k, k * 1e-3, "about to be killed", EventLevel.WARN)
        row[:] = k
        buf.push(k, k * 1e-3, row)
    rerun_loaded = any(m == "rerun" or m.startswith("rerun.") for m in sys.modules)
    print(pub.worker_pid, first, int(rerun_loaded), buf.shm_name, pub.events.shm_name, flush=True)
    while True:
        time.sleep(0.1)
    """
)


@pytest.mark.slow
def test_sigkilled_parent_leaves_a_readable_recording_and_no_orphan(tmp_path: Path) -> None:
    path = tmp_path / "killed.rrd"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    child = subprocess.Popen(
        [sys.executable, "-c", _KILLED_PARENT, str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        assert child.stdout is not None
        line = child.stdout.readline().split()
        assert len(line) == 5, line
        worker, first, rerun_loaded = int(line[0]), int(line[1]), int(line[2])
        segments = [SHM / line[3], SHM / line[4]]
        assert worker != child.pid
        assert psutil.Process(worker).ppid() == child.pid
        created = psutil.Process(worker).create_time()
        assert first == 600
        assert rerun_loaded == 0, "the real-time process must not load Rerun"
        child.kill()
        assert child.wait(timeout=30) == -9
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert wait_until(lambda: gone(worker, created)), f"publisher process {worker} still running after its parent died"
    # The parent's resource tracker removes the names once the parent is gone.
    assert wait_until(lambda: not any(p.exists() for p in segments)), segments
    rec = load_recording(path)
    # Everything pushed before the kill: the first 600 by publish_now, the rest by the worker's own flush.
    for entity in ("/force/controller", "/rudder/angle/controller", "/loop/timing"):
        np.testing.assert_array_equal(rec.scalars[entity].ticks, np.arange(1234), err_msg=entity)
    np.testing.assert_allclose(rec.scalars["/force/controller"].values[:, 0], np.arange(1234.0))
    assert [(t.tick, t.level, t.text) for t in rec.texts] == [(600, "WARN", "about to be killed")]
    assert rec.has_blueprint
