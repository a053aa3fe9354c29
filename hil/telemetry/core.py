"""The Rerun side of the publisher: drains tick buffers and events into one ``rr.RecordingStream``.

:class:`PublisherCore` owns the recording, its sinks, the blueprint and the optional web
viewer. It runs in the publisher process (:mod:`hil.telemetry.worker`), or in a thread of
the caller's process when :class:`~hil.telemetry.publisher.TelemetryPublisher` is built
with ``mode="thread"``. Only this module, :mod:`hil.telemetry.blueprint` and
:mod:`hil.telemetry.readback` import Rerun.

Each cycle drains each :class:`~hil.telemetry.buffer.TickBuffer` and sends one
``rr.send_columns`` per entity (series sharing an entity path go as one multi-instance
``Scalars`` column) on the time lines ``tick`` (sequence), ``sim_time`` (duration) and
``wall_time`` (timestamp). Rows lost to a full buffer are published as
``/telemetry/<source>/dropped`` (cumulative) and as a WARN event. Events go to
``/events/<source>`` as ``TextLog`` rows at their own tick and time.
"""

from __future__ import annotations

import logging
import os
import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr

from hil.telemetry.blueprint import build_blueprint
from hil.telemetry.buffer import Drained, TickBuffer
from hil.telemetry.events import Event, EventLevel, EventQueue
from hil.telemetry.schema import EntityGroup, TelemetrySchema
from hil.telemetry.sinks import DEFAULT_VIEWER_URL, SERVE_GRPC_PORT, RerunSinkSpec
from hil.telemetry.stream import (
    SIM_TIME_TIMELINE,
    TICK_TIMELINE,
    WALL_TIME_TIMELINE,
    PublisherStats,
)

_log = logging.getLogger(__name__)
_SCALARS = rr.Scalars.descriptor_scalars()


@dataclass
class _Source:
    buffer: TickBuffer
    scales: list[np.ndarray]
    last_tick: int = 0
    last_time_s: float = 0.0
    last_wall_s: float = 0.0
    sent: int = 0
    reported_dropped: int = 0


def _time_columns(ticks: np.ndarray, times_s: np.ndarray, wall_s: np.ndarray, wall: bool) -> list[rr.TimeColumn]:
    # Round to whole nanoseconds ourselves: Rerun truncates, which turns 7 ms into 6.999999 ms.
    sim_ns = np.round(times_s * 1e9).astype(np.int64).astype("timedelta64[ns]")
    cols = [
        rr.TimeColumn(TICK_TIMELINE, sequence=ticks.astype(np.int64)),
        rr.TimeColumn(SIM_TIME_TIMELINE, duration=sim_ns),
    ]
    if wall:
        wall_ns = np.round(wall_s * 1e9).astype(np.int64).astype("datetime64[ns]")
        cols.append(rr.TimeColumn(WALL_TIME_TIMELINE, timestamp=wall_ns))
    return cols


def _rerun_cli_binary() -> str:
    """Path of the packaged ``rerun`` executable (not its Python wrapper, which would outlive a terminate)."""
    import rerun_cli

    return str(Path(rerun_cli.__file__).parent / "rerun")


class PublisherCore:
    """Drain-and-send cycles into one Rerun recording (no thread or process of its own).

    Parameters
    ----------
    buffers : sequence of TickBuffer
        Consumer side of the buffers (sources differ; checked by the caller).
    events : EventQueue
        Consumer side of the event queue.
    sinks : RerunSinkSpec
        Resolved spec (:meth:`RerunSinkSpec.resolve` already applied).
    recording_id : str
    event_source : str
        Source name of :attr:`events` (``/events/<event_source>``).
    blueprint_schemas : sequence of TelemetrySchema, optional
        Schemas the blueprint lays out (default: both standard schemas).
    wall_time : bool
        Also log the ``wall_time`` time line.
    yield_between_entities : bool
        ``time.sleep(0)`` after each entity (only useful in thread mode; see
        :class:`~hil.telemetry.publisher.TelemetryPublisher`).
    application_id : str
    """

    def __init__(
        self,
        buffers: Sequence[TickBuffer],
        events: EventQueue,
        sinks: RerunSinkSpec,
        *,
        recording_id: str,
        event_source: str,
        blueprint_schemas: Sequence[TelemetrySchema] | None,
        wall_time: bool,
        yield_between_entities: bool,
        application_id: str,
    ) -> None:
        self.sinks = sinks
        self.events = events
        self.event_source = event_source
        self.wall_time = wall_time
        self.yield_between_entities = yield_between_entities
        sources = [b.schema.source for b in buffers]
        self.stats = PublisherStats(
            rows_sent=dict.fromkeys(sources, 0), rows_dropped=dict.fromkeys(sources, 0), publisher_pid=os.getpid()
        )
        self._sources = [_Source(b, [np.asarray(g.scales, dtype=np.float64) for g in b.schema.groups]) for b in buffers]
        self._web_viewer: subprocess.Popen[bytes] | None = None
        self._closed = False
        enabled = not sinks.is_empty
        # A disabled stream warns on every kind of call: drain and count, but send nothing.
        self._enabled = enabled
        self.recording = rr.RecordingStream(application_id, recording_id=recording_id, default_enabled=enabled)
        if enabled:
            self._attach_sinks()
            self.recording.send_blueprint(build_blueprint(blueprint_schemas), make_active=True, make_default=True)
            self._send_static()

    # -- set-up ----------------------------------------------------------------------------

    def _attach_sinks(self) -> None:
        spec = self.sinks
        sinks: list[rr.FileSink | rr.GrpcSink | rr.GrpcServerSink] = []
        for path in spec.save_paths:
            path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(path))
        urls = list(spec.connect_urls)
        if spec.spawn:
            # Reuses a viewer already listening on 9876 (e.g. started by the other process of the run).
            self.recording.spawn(port=9876, connect=False, memory_limit=spec.spawn_memory_limit)
            if DEFAULT_VIEWER_URL not in urls:
                urls.append(DEFAULT_VIEWER_URL)
        sinks.extend(rr.GrpcSink(url) for url in urls)
        server: rr.GrpcServerSink | None = None
        if spec.serve:
            server = rr.GrpcServerSink(bind_ip="127.0.0.1", port=SERVE_GRPC_PORT)
            sinks.append(server)
        self.recording.set_sinks(*sinks)
        if server is not None:
            # rr.serve_web_viewer binds 0.0.0.0; the CLI's --bind keeps the web viewer on loopback.
            self._web_viewer = subprocess.Popen(
                [
                    _rerun_cli_binary(),
                    "--serve-web",
                    "--bind",
                    "127.0.0.1",
                    "--web-viewer-port",
                    str(spec.serve_web_port),
                    server.uri,
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            _log.info("web viewer on http://127.0.0.1:%d (gRPC %s)", spec.serve_web_port, server.uri)

    def _send_static(self) -> None:
        rec = self.recording
        for src in self._sources:
            schema = src.buffer.schema
            for group in schema.groups:
                names = [f"{s.label} ({schema.source})" for s in group.series]
                rec.log(group.entity_path, rr.SeriesLines(names=names), static=True)
            rec.log(schema.drop_entity_path, rr.SeriesLines(names=[f"dropped ({schema.source})"]), static=True)

    # -- running ---------------------------------------------------------------------------

    def publish_now(self) -> int:
        """Run one drain-and-send cycle.

        Returns
        -------
        int
            Tick rows sent in this cycle.
        """
        t0 = time.perf_counter()
        sent = 0
        try:
            for src in self._sources:
                sent += self._publish_source(src, src.buffer.drain())
            self._publish_events()
        except Exception:
            # Telemetry must never take the loop down: count, log, carry on.
            self.stats.errors += 1
            _log.exception("telemetry publish cycle failed")
        self.stats.cycles += 1
        self.stats.send_time_s += time.perf_counter() - t0
        return sent

    @property
    def pending(self) -> int:
        """Rows and events pushed but not yet drained."""
        return sum(s.buffer.pending for s in self._sources) + self.events.pending

    def _publish_source(self, src: _Source, rows: Drained) -> int:
        schema = src.buffer.schema
        n = len(rows)
        if n:
            if schema.derive is not None:
                schema.derive(schema, rows.values)  # norms, spreads, means: here, not in the tick
            indexes = _time_columns(rows.ticks, rows.times_s, rows.wall_s, self.wall_time)
            for group, scales in zip(schema.groups, src.scales, strict=True):
                self._send_group(group, scales, rows, indexes)
                if self.yield_between_entities:
                    time.sleep(0)  # let the real-time thread take the GIL between entities
            src.last_tick = int(rows.ticks[-1])
            src.last_time_s = float(rows.times_s[-1])
            src.last_wall_s = float(rows.wall_s[-1])
            src.sent += n
            self.stats.rows_sent[schema.source] = src.sent
        self.stats.rows_dropped[schema.source] = rows.dropped_total
        if n or rows.dropped:
            self._send_drop_counter(src, rows.dropped_total)
        if rows.dropped:
            self._send_events(
                schema.event_entity_path,
                [
                    Event(
                        src.last_tick,
                        src.last_time_s,
                        f"telemetry: {rows.dropped} {schema.source} rows dropped (buffer of "
                        f"{src.buffer.capacity} full, publisher too slow); {rows.dropped_total} in total",
                        EventLevel.WARN,
                        time.time(),
                    )
                ],
            )
        return n

    def _send_group(self, group: EntityGroup, scales: np.ndarray, rows: Drained, indexes: list[rr.TimeColumn]) -> None:
        if not self._enabled:
            return
        block = rows.values[:, group.columns] * scales
        n, k = block.shape
        # A ComponentColumn built directly skips Scalars.columns' validation (~20 us a call).
        column = rr.ComponentColumn(
            _SCALARS, rr.components.ScalarBatch(block.ravel()), lengths=np.full(n, k, dtype=np.int32)
        )
        self.recording.send_columns(group.entity_path, indexes=indexes, columns=[column])

    def _send_drop_counter(self, src: _Source, dropped_total: int) -> None:
        src.reported_dropped = dropped_total
        if not self._enabled:
            return
        indexes = _time_columns(
            np.array([src.last_tick]), np.array([src.last_time_s]), np.array([src.last_wall_s]), self.wall_time
        )
        self.recording.send_columns(
            src.buffer.schema.drop_entity_path,
            indexes=indexes,
            columns=rr.Scalars.columns(scalars=np.array([float(dropped_total)])),
        )

    def _publish_events(self) -> None:
        events = self.events.take_all()
        lost = self.events.dropped_total - self.stats.events_dropped
        if lost:
            self.stats.events_dropped = self.events.dropped_total
            last = events[0] if events else None
            events.insert(
                0,
                Event(
                    last.tick if last else 0,
                    last.time_s if last else 0.0,
                    f"telemetry: {lost} events dropped (event queue of {self.events.capacity} full)",
                    EventLevel.WARN,
                    time.time(),
                ),
            )
        if events:
            self._send_events(f"/events/{self.event_source}", events)

    def _send_events(self, entity_path: str, events: list[Event]) -> None:
        self.stats.events_sent += len(events)
        if not self._enabled:
            return
        indexes = _time_columns(
            np.array([e.tick for e in events], dtype=np.int64),
            np.array([e.time_s for e in events], dtype=np.float64),
            np.array([e.wall_s for e in events], dtype=np.float64),
            self.wall_time,
        )
        self.recording.send_columns(
            entity_path,
            indexes=indexes,
            columns=rr.TextLog.columns(text=[e.text for e in events], level=[e.level.value for e in events]),
        )

    # -- shutting down ---------------------------------------------------------------------

    def close(self, timeout_s: float = 10.0) -> PublisherStats:
        """Send everything still buffered, flush and close the sinks. Idempotent.

        Parameters
        ----------
        timeout_s : float
            Longest wait for the sinks to flush [s].
        """
        if self._closed:
            return self.stats
        self._closed = True
        # Drain until empty: a producer may still be finishing its last tick.
        for _ in range(1000):
            self.publish_now()
            if self.pending == 0:
                break
        for src in self._sources:
            # Always leave a final drop-counter value, even when it is 0.
            if src.sent or src.buffer.dropped_total:
                self._send_drop_counter(src, src.buffer.dropped_total)
        if self._enabled:
            try:
                self.recording.flush(timeout_sec=timeout_s)
            except Exception:
                self.stats.errors += 1
                _log.exception("telemetry flush failed")
            self.recording.disconnect()
        if self._web_viewer is not None:
            self._web_viewer.terminate()
            try:
                self._web_viewer.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self._web_viewer.kill()
        return self.stats
