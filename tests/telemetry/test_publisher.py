"""TelemetryPublisher end to end: write a real .rrd with a save sink and read it back with Rerun's API."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from hil.telemetry import (
    FRAME_CAUSES,
    EventLevel,
    Series,
    TelemetryPublisher,
    TelemetrySchema,
    TelemetryWorkerError,
    TickBuffer,
    controller_schema,
    load_recording,
    parse_rerun_spec,
    plant_schema,
)
from hil.telemetry.publisher import PublisherMode

REPO = Path(__file__).resolve().parents[2]


def controller_row(schema: TelemetrySchema, tick: int) -> np.ndarray:
    # Column j at tick k holds k + j/1000: any mix-up of rows, columns or scales shows.
    return tick + np.arange(schema.n_fields) / 1000.0


def run_producer(bufs: list[TickBuffer], n: int, rate_hz: float) -> None:
    """Push n rows into each buffer from a thread, paced at rate_hz (sleep to each deadline)."""

    def produce() -> None:
        t0 = time.perf_counter()
        for k in range(n):
            for buf in bufs:
                buf.push(k, k / rate_hz, controller_row(buf.schema, k))
            delay = t0 + (k + 1) / rate_hz - time.perf_counter()
            if delay > 0:
                time.sleep(delay)

    thread = threading.Thread(target=produce)
    thread.start()
    thread.join()


@pytest.mark.parametrize("mode", ["process", "thread"])
def test_two_seconds_at_1khz_arrive_complete(tmp_path: Path, mode: PublisherMode) -> None:
    ctrl, plant = controller_schema(), plant_schema()
    bufs = [TickBuffer(ctrl, 8192), TickBuffer(plant, 8192)]
    path = tmp_path / "x.rrd"
    pub = TelemetryPublisher(bufs, parse_rerun_spec(f"save:{path}"), recording_id="test-roundtrip", mode=mode).start()
    pub.events.post(500, 0.5, "fault injected: channel 2 valve bias", EventLevel.WARN)
    pub.events.post(1500, 1.5, "channel 2 failed", EventLevel.ERROR)
    run_producer(bufs, 2000, 1000.0)
    stats = pub.close()

    assert stats.rows_sent == {"controller": 2000, "plant": 2000}
    assert stats.rows_dropped == {"controller": 0, "plant": 0}
    rec = load_recording(path)
    assert rec.application_id == "rudder-hil"
    assert rec.recording_id == "test-roundtrip"
    assert rec.has_blueprint
    expected_paths = {g.entity_path for s in (ctrl, plant) for g in s.groups}
    assert expected_paths <= set(rec.scalars)
    for schema in (ctrl, plant):
        for group in schema.groups:
            got = rec.scalars[group.entity_path]
            assert got.timelines == {"tick", "sim_time", "wall_time"}, group.entity_path
            np.testing.assert_array_equal(got.ticks, np.arange(2000))
            np.testing.assert_allclose(got.sim_time_s, np.arange(2000) * 1e-3, rtol=0, atol=1e-9)
            assert got.values.shape == (2000, len(group.columns))
        # Every series comes back in SI once its display scale is undone; the derived ones
        # (norms, spreads: computed by the publisher) as the schema's derivation gives them.
        expected = np.array([controller_row(schema, k) for k in range(2000)])
        if schema.derive is not None:
            schema.derive(schema, expected)
        for j, series in enumerate(schema.series):
            ticks, si = rec.series(schema, series.name)
            np.testing.assert_allclose(si, expected[ticks, j], rtol=1e-12, err_msg=series.name)
            if series.name not in schema.derived:
                np.testing.assert_allclose(si, ticks + j / 1000.0, rtol=1e-12, err_msg=series.name)
        dropped = rec.scalars[schema.drop_entity_path]
        assert dropped.values[-1, 0] == 0.0
    # Units are applied: rudder angle is pushed in rad, shown in degrees.
    angle = rec.scalars["/rudder/angle/controller"]
    np.testing.assert_allclose(angle.values[10, 0], 10.0 * 180.0 / math.pi)
    assert [(t.tick, t.level, t.text) for t in rec.texts] == [
        (500, "WARN", "fault injected: channel 2 valve bias"),
        (1500, "ERROR", "channel 2 failed"),
    ]
    assert {t.entity_path for t in rec.texts} == {"/events/controller"}
    # Legend names are stored once, statically.
    assert "/force/controller" in rec.static_entities
    assert len(rec.scalars["/bus/frames/controller"].values[0]) == len(FRAME_CAUSES)


def test_forced_drops_are_counted_published_and_announced(tmp_path: Path) -> None:
    schema = TelemetrySchema("ctl", [Series("x", "/x", "", "x", "forces"), Series("y", "/y", "", "y", "spread")])
    cap = 16
    buf = TickBuffer(schema, capacity=cap)
    path = tmp_path / "drops.rrd"
    # Not started: the consumer is paused while the producer overruns the ring.
    pub = TelemetryPublisher([buf], parse_rerun_spec(f"save:{path}"), blueprint_schemas=[schema])
    for k in range(100):
        buf.push(k, k * 1e-3, np.array([k, -k], dtype=float))
    pub.publish_now()
    for k in range(100, 110):
        buf.push(k, k * 1e-3, np.array([k, -k], dtype=float))
    pub.publish_now()
    for k in range(110, 200):
        buf.push(k, k * 1e-3, np.array([k, -k], dtype=float))
    stats = pub.close()

    rec = load_recording(path)
    got = rec.scalars["/x"]
    recorded = len(got.ticks)
    lost = 200 - recorded
    assert lost > 0
    assert stats.rows_dropped["ctl"] == lost
    assert stats.rows_sent["ctl"] == recorded
    np.testing.assert_array_equal(got.values[:, 0], got.ticks)
    np.testing.assert_array_equal(rec.scalars["/y"].values[:, 0], -got.ticks)
    # The newest rows of each overrun survive; the ones in between were consumed in time.
    kept_first = set(range(100 - (cap - 1), 100))
    kept_second = set(range(100, 110))
    kept_last = set(range(200 - (cap - 1), 200))
    assert set(got.ticks.tolist()) == kept_first | kept_second | kept_last
    drop_counter = rec.scalars["/telemetry/ctl/dropped"]
    assert drop_counter.values[-1, 0] == lost
    assert np.all(np.diff(drop_counter.values[:, 0]) >= 0)
    warnings = [t for t in rec.texts if t.level == "WARN" and "rows dropped" in t.text]
    assert sum(int(t.text.split()[1]) for t in warnings) == lost


def test_event_queue_overflow_is_reported(tmp_path: Path) -> None:
    schema = TelemetrySchema("ev", [Series("x", "/x", "", "x", "forces")])
    buf = TickBuffer(schema, capacity=64)
    path = tmp_path / "events.rrd"
    pub = TelemetryPublisher([buf], parse_rerun_spec(f"save:{path}"), event_capacity=4, blueprint_schemas=[schema])
    for k in range(10):
        pub.events.post(k, k * 1e-3, f"mode change {k}", EventLevel.INFO)
    stats = pub.close()
    rec = load_recording(path)
    texts = [t.text for t in rec.texts]
    assert [t for t in texts if t.startswith("mode change")] == [f"mode change {k}" for k in range(6, 10)]
    warnings = [t for t in rec.texts if "events dropped" in t.text]
    assert len(warnings) == 1
    assert warnings[0].level == "WARN"
    assert warnings[0].text.startswith("telemetry: 6 events dropped")
    assert stats.events_dropped == 6


def test_controller_and_plant_share_one_recording(tmp_path: Path) -> None:
    """Two publishers (as in two processes) with one recording id merge into one recording."""
    ctrl_path, plant_path = tmp_path / "controller.rrd", tmp_path / "plant.rrd"
    ctrl_buf, plant_buf = TickBuffer(controller_schema(), 256), TickBuffer(plant_schema(), 256)
    ctrl = TelemetryPublisher([ctrl_buf], parse_rerun_spec("save"), recording_id="run-42", default_save_path=ctrl_path)
    plant = TelemetryPublisher(
        [plant_buf], parse_rerun_spec("save"), recording_id="run-42", default_save_path=plant_path
    )
    for k in range(50):
        ctrl_buf.push(k, k * 1e-3, controller_row(ctrl_buf.schema, k))
        plant_buf.push(k, k * 1e-3, controller_row(plant_buf.schema, k))
    ctrl.close()
    plant.close()
    rec = load_recording([ctrl_path, plant_path])
    assert rec.recording_id == "run-42"
    assert len(rec.scalars["/rudder/angle/controller"].ticks) == 50
    assert len(rec.scalars["/rudder/angle/plant"].ticks) == 50


def test_disabled_spec_writes_nothing_but_still_drains(tmp_path: Path) -> None:
    buf = TickBuffer(controller_schema(), 64)
    pub = TelemetryPublisher([buf], parse_rerun_spec("none"), default_save_path=tmp_path / "never.rrd")
    for k in range(10):
        buf.push(k, 0.0, controller_row(buf.schema, k))
    stats = pub.close()
    assert stats.rows_sent["controller"] == 10
    assert list(tmp_path.iterdir()) == []


def test_a_publisher_process_that_cannot_open_its_sink_is_reported(tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    buf = TickBuffer(controller_schema(), 64)
    warnings: list[str] = []
    pub = TelemetryPublisher([buf], parse_rerun_spec(f"save:{blocker / 'x.rrd'}"), warn=warnings.append)
    # start() does not raise (the loop would start regardless); the explicit wait does.
    pub.start()
    with pytest.raises(TelemetryWorkerError, match="failed to start"):
        pub.wait_ready()
    for k in range(10):
        buf.push(k, 0.0, controller_row(buf.schema, k))
    stats = pub.close()
    assert stats.errors >= 1
    assert "failed to start" in stats.failure
    assert stats.rows_sent == {"controller": 0} and stats.rows_dropped == {"controller": 10}
    # Once for the failure; on a loaded host the worker may also have been slow to start (said apart).
    assert [w for w in warnings if "not up after" not in w] == [w for w in warnings if "failed to start" in w]
    assert sum("failed to start" in w for w in warnings) == 1, warnings
    assert not (Path("/dev/shm") / buf.shm_name).exists()


def test_publisher_rejects_duplicate_sources() -> None:
    with pytest.raises(ValueError, match="share a source"):
        TelemetryPublisher([TickBuffer(controller_schema(), 8), TickBuffer(controller_schema(), 8)])


_SIGTERM_CHILD = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from hil.telemetry import TelemetryPublisher, TickBuffer, controller_schema, flush_on_sigterm, parse_rerun_spec
    buf = TickBuffer(controller_schema(), 4096)
    # A long period: nothing is published before the signal, so only the flush can save the rows.
    pub = TelemetryPublisher([buf], parse_rerun_spec("save:" + sys.argv[1]), period_s=60.0).start()
    flush_on_sigterm(pub)
    row = np.zeros(buf.schema.n_fields)
    for k in range(1234):
        row[:] = k
        buf.push(k, k * 1e-3, row)
    print("ready", flush=True)
    while True:
        time.sleep(0.1)
    """
)


def test_sigterm_flushes_what_is_buffered(tmp_path: Path) -> None:
    path = tmp_path / "term.rrd"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    child = subprocess.Popen(
        [sys.executable, "-c", _SIGTERM_CHILD, str(path)], stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "ready"
        child.send_signal(signal.SIGTERM)
        assert child.wait(timeout=60) == 128 + signal.SIGTERM
    finally:
        if child.poll() is None:
            child.kill()
    rec = load_recording(path)
    np.testing.assert_array_equal(rec.scalars["/force/controller"].ticks, np.arange(1234))
