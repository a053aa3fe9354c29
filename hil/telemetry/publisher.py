"""The non-real-time publisher thread: drains tick buffers and events into Rerun.

Every ``period_s`` (default 40 ms) it drains each :class:`~hil.telemetry.buffer.TickBuffer`
and sends one ``rr.send_columns`` per entity (series sharing an entity path go as one
multi-instance ``Scalars`` column) on the time lines ``tick`` (sequence), ``sim_time``
(duration) and ``wall_time`` (timestamp). Rows lost to a full buffer are published as
``/telemetry/<source>/dropped`` (cumulative) and as a WARN event. Events go to
``/events/<source>`` as ``TextLog`` rows at their own tick and time.

Rerun's cost is per entity and call (about 40-80 us each with 0.41, nearly independent
of the row count), so the publisher yields the GIL between entities to let the
real-time thread in quickly.
"""

from __future__ import annotations

import atexit
import logging
import signal
import subprocess
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType

import numpy as np
import rerun as rr

from hil.telemetry.blueprint import build_blueprint
from hil.telemetry.buffer import Drained, TickBuffer
from hil.telemetry.events import Event, EventLevel, EventQueue
from hil.telemetry.schema import EntityGroup, TelemetrySchema
from hil.telemetry.sinks import (
    DEFAULT_VIEWER_URL,
    SERVE_GRPC_PORT,
    RerunSinkSpec,
    new_recording_id,
)

APPLICATION_ID = "rudder-hil"
TICK_TIMELINE = "tick"
SIM_TIME_TIMELINE = "sim_time"
WALL_TIME_TIMELINE = "wall_time"

_log = logging.getLogger(__name__)
_SCALARS = rr.Scalars.descriptor_scalars()


@dataclass
class PublisherStats:
    """Counts kept by a :class:`TelemetryPublisher` (read them after :meth:`~TelemetryPublisher.close`).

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
        Cycles that raised (logged, then the publisher carries on).
    """

    rows_sent: dict[str, int] = field(default_factory=dict)
    rows_dropped: dict[str, int] = field(default_factory=dict)
    events_sent: int = 0
    events_dropped: int = 0
    cycles: int = 0
    send_time_s: float = 0.0
    errors: int = 0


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


class TelemetryPublisher:
    """Drains tick buffers and events into one Rerun recording from a background thread.

    Parameters
    ----------
    buffers : sequence of TickBuffer
        One per schema this process logs (sources must differ).
    sinks : RerunSinkSpec
        Where to send (from :func:`~hil.telemetry.sinks.parse_rerun_spec`).
    recording_id : str, optional
        Shared by every process of a run so one viewer merges them. Default: a new UUID.
    default_save_path : Path, optional
        The run's default ``.rrd`` (see :meth:`RerunSinkSpec.resolve`).
    period_s : float
        Drain period [s]; 0.02-0.05 keeps the live view smooth at a few % of a core.
    event_capacity : int
        Size of :attr:`events`.
    event_source : str, optional
        Source name for events posted to :attr:`events` (default: the first buffer's).
    blueprint_schemas : sequence of TelemetrySchema, optional
        Schemas the blueprint lays out (default: both standard schemas).
    wall_time : bool
        Also log the ``wall_time`` time line.
    yield_between_entities : bool
        Release the GIL (``time.sleep(0)``) after each entity so a waiting real-time
        thread gets it within one entity's send (~50 us) rather than after the whole
        cycle. Against a thread that spins holding the GIL this makes each yield cost
        up to ``sys.getswitchinterval()``, and ``sleep(0)`` itself costs 0.1 ms on a
        loaded machine, so it is off by default; prefer a short
        ``sys.setswitchinterval`` in the real-time process (see
        ``hil.telemetry.bench.loop_interference``).
    application_id : str
        Rerun application id (``"rudder-hil"``).

    Raises
    ------
    ValueError
        If no buffer is given or two buffers share a source.
    """

    def __init__(
        self,
        buffers: Sequence[TickBuffer],
        sinks: RerunSinkSpec | None = None,
        *,
        recording_id: str | None = None,
        default_save_path: Path | None = None,
        period_s: float = 0.04,
        event_capacity: int = 1024,
        event_source: str | None = None,
        blueprint_schemas: Sequence[TelemetrySchema] | None = None,
        wall_time: bool = True,
        yield_between_entities: bool = False,
        application_id: str = APPLICATION_ID,
    ) -> None:
        if not buffers:
            raise ValueError("TelemetryPublisher needs at least one TickBuffer")
        sources = [b.schema.source for b in buffers]
        if len(set(sources)) != len(sources):
            raise ValueError(f"TelemetryPublisher: buffers share a source: {sources}")
        if not period_s > 0.0:
            raise ValueError(f"TelemetryPublisher period_s must be > 0, got {period_s}")
        self.period_s = float(period_s)
        self.wall_time = wall_time
        self.yield_between_entities = yield_between_entities
        self.sinks = (sinks or RerunSinkSpec()).resolve(default_save_path)
        self.recording_id = recording_id or new_recording_id()
        self.events = EventQueue(event_capacity)
        self.event_source = event_source or sources[0]
        self.stats = PublisherStats(rows_sent=dict.fromkeys(sources, 0), rows_dropped=dict.fromkeys(sources, 0))
        self._sources = [_Source(b, [np.asarray(g.scales, dtype=np.float64) for g in b.schema.groups]) for b in buffers]
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._cycle_lock = threading.Lock()
        self._closed = False
        self._web_viewer: subprocess.Popen[bytes] | None = None
        enabled = not self.sinks.is_empty
        self.recording = rr.RecordingStream(application_id, recording_id=self.recording_id, default_enabled=enabled)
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

    def start(self) -> TelemetryPublisher:
        """Start the background thread (daemon; :meth:`close` runs at interpreter exit)."""
        if self._closed:
            raise RuntimeError("TelemetryPublisher.start after close")
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="telemetry-publisher", daemon=True)
            self._thread.start()
            atexit.register(self.close)
        return self

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self.publish_now()

    def publish_now(self) -> int:
        """Run one drain-and-send cycle now (the thread calls this every ``period_s``).

        Returns
        -------
        int
            Tick rows sent in this cycle.
        """
        with self._cycle_lock:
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

    def _publish_source(self, src: _Source, rows: Drained) -> int:
        schema = src.buffer.schema
        n = len(rows)
        if n:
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
        block = rows.values[:, group.columns] * scales
        n, k = block.shape
        # A ComponentColumn built directly skips Scalars.columns' validation (~20 us a call).
        column = rr.ComponentColumn(
            _SCALARS, rr.components.ScalarBatch(block.ravel()), lengths=np.full(n, k, dtype=np.int32)
        )
        self.recording.send_columns(group.entity_path, indexes=indexes, columns=[column])

    def _send_drop_counter(self, src: _Source, dropped_total: int) -> None:
        indexes = _time_columns(
            np.array([src.last_tick]), np.array([src.last_time_s]), np.array([src.last_wall_s]), self.wall_time
        )
        self.recording.send_columns(
            src.buffer.schema.drop_entity_path,
            indexes=indexes,
            columns=rr.Scalars.columns(scalars=np.array([float(dropped_total)])),
        )
        src.reported_dropped = dropped_total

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
        self.stats.events_sent += len(events)

    # -- shutting down ---------------------------------------------------------------------

    def close(self, timeout_s: float = 10.0) -> PublisherStats:
        """Stop the thread, send everything still buffered, flush and close the sinks.

        Idempotent. Nothing pushed before ``close`` is lost unless it had already been
        overwritten (then it is counted in ``stats.rows_dropped``).

        Parameters
        ----------
        timeout_s : float
            Longest wait for the sinks to flush [s].

        Returns
        -------
        PublisherStats
        """
        if self._closed:
            return self.stats
        self._closed = True
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=timeout_s)
        # Drain until empty: a producer may still be finishing its last tick.
        for _ in range(1000):
            self.publish_now()
            if all(s.buffer.pending == 0 for s in self._sources):
                break
        for src in self._sources:
            # Always leave a final drop-counter value, even when it is 0.
            if src.sent or src.buffer.dropped_total:
                self._send_drop_counter(src, src.buffer.dropped_total)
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
        atexit.unregister(self.close)
        return self.stats

    def __enter__(self) -> TelemetryPublisher:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def flush_on_sigterm(*publishers: TelemetryPublisher) -> None:
    """Install a SIGTERM handler that closes (flushes) ``publishers`` then exits with 143.

    A previously installed Python handler is called after the flush instead of exiting.
    Call from the main thread.
    """
    previous = signal.getsignal(signal.SIGTERM)

    def _handler(signum: int, frame: FrameType | None) -> None:
        for pub in publishers:
            pub.close()
        if callable(previous):
            previous(signum, frame)
        else:
            raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, _handler)
