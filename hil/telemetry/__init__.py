"""Telemetry: live dashboards and recordings of the whole loop (the only package that imports Rerun).

Nothing here runs inside the 1 kHz tick except :meth:`TickBuffer.push` and
:meth:`EventQueue.post` (about a microsecond each: a write into shared memory, no Rerun
call, no syscall). A :class:`TelemetryPublisher` process (``python -m
hil.telemetry.worker``, started by the publisher) maps the same shared memory, drains the
buffers every 20-50 ms and sends them with ``rr.send_columns``. Importing this package
does not import Rerun; only that process (or ``mode="thread"``, the old in-process
thread) and :func:`load_recording` do.

Typical use in a process (controller, plant emulator or simulation)::

    from hil.telemetry import (TickBuffer, TelemetryPublisher, controller_schema,
                               add_rerun_argument, EventLevel)

    add_rerun_argument(parser)                       # --rerun SPEC, --recording-id ID
    args = parser.parse_args()
    schema = controller_schema()
    buf = TickBuffer(schema, capacity=8192)
    col_f1 = schema.index("force_1")                 # look columns up once
    row = np.zeros(schema.n_fields)
    pub = TelemetryPublisher([buf], args.rerun, recording_id=args.recording_id,
                             default_save_path=run_dir / "controller.rrd").start()  # up, or 5 s passed
    ...                                              # in the tick:
    row[col_f1] = f1                                 # SI units
    buf.push(tick, t, row)
    pub.events.post(tick, t, "channel 2 failed", EventLevel.ERROR)
    ...
    stats = pub.close()                              # flushes everything, joins, unlinks

Public API
----------
Series, TelemetrySchema, controller_schema(), plant_schema(), FRAME_CAUSES, HEALTH_STATES
TickBuffer(schema, capacity).push(tick, time_s, values) / .drain() / .unlink()   (shared memory)
EventQueue(capacity, text_bytes).post(...) / .take_all(), EventLevel           (shared memory)
TelemetryPublisher(buffers, sinks, *, recording_id, default_save_path, period_s, ...,
                   mode="process"|"thread", worker_nice=10, start_timeout_s=120, warn=None)
    .start(wait=True), .ready, .failure, .rows_lost(), .close() -> PublisherStats, .events
        (never raise for a slow, failed or killed worker: counted, warned once)
    .wait_ready(), .worker_pid, .publish_now()   (explicit waits: raise TelemetryWorkerError)
TelemetryWorkerError
flush_on_sigterm(*publishers)
parse_rerun_spec(spec) -> RerunSinkSpec, add_rerun_argument(parser), new_recording_id()
build_blueprint(schemas=None)
load_recording(paths) -> Recording    (read a .rrd back)

See docs/dashboards.md for the views and how to open or watch a recording.
"""

from hil.telemetry.blueprint import VIEWS, build_blueprint
from hil.telemetry.buffer import Drained, TickBuffer
from hil.telemetry.events import Event, EventLevel, EventQueue
from hil.telemetry.publisher import TelemetryPublisher, TelemetryWorkerError, flush_on_sigterm
from hil.telemetry.readback import RecordedScalars, RecordedText, Recording, load_recording
from hil.telemetry.schema import (
    FRAME_CAUSES,
    HEALTH_STATES,
    SchemaError,
    Series,
    TelemetrySchema,
    controller_schema,
    plant_schema,
)
from hil.telemetry.sinks import (
    RerunSinkSpec,
    RerunSpecError,
    add_rerun_argument,
    new_recording_id,
    parse_rerun_spec,
    validate_recording_id,
)
from hil.telemetry.stream import APPLICATION_ID, SIM_TIME_TIMELINE, TICK_TIMELINE, WALL_TIME_TIMELINE, PublisherStats

__all__ = [
    "APPLICATION_ID",
    "FRAME_CAUSES",
    "HEALTH_STATES",
    "SIM_TIME_TIMELINE",
    "TICK_TIMELINE",
    "VIEWS",
    "WALL_TIME_TIMELINE",
    "Drained",
    "Event",
    "EventLevel",
    "EventQueue",
    "PublisherStats",
    "RecordedScalars",
    "RecordedText",
    "Recording",
    "RerunSinkSpec",
    "RerunSpecError",
    "SchemaError",
    "Series",
    "TelemetryPublisher",
    "TelemetrySchema",
    "TelemetryWorkerError",
    "TickBuffer",
    "add_rerun_argument",
    "build_blueprint",
    "controller_schema",
    "flush_on_sigterm",
    "load_recording",
    "new_recording_id",
    "parse_rerun_spec",
    "plant_schema",
    "validate_recording_id",
]
