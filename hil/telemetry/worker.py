"""The publisher process: attaches to the shared buffers and runs :class:`~hil.telemetry.core.PublisherCore`.

Started by :class:`~hil.telemetry.publisher.TelemetryPublisher` as
``python -m hil.telemetry.worker --fd N``: a fresh interpreter that shares no threads,
locks or GIL with the real-time process, and (unlike ``multiprocessing``'s ``spawn``)
never re-runs the parent's main script. ``N`` is its end of a socket pair wrapped in a
``multiprocessing.connection.Connection``. The first message is the pickled
:class:`WorkerConfig`; unpickling it maps the buffers and the event queue.

Protocol (parent -> worker / worker -> parent)::

    WorkerConfig            first message
    ("start",)              begin periodic cycles every period_s
    ("publish",)            one cycle now          -> ("published", rows)
    ("close", timeout_s)    drain, flush, exit     -> ("closed", PublisherStats)
                                                   <- ("ready", pid) once set up
                                                   <- ("failed", text) if set-up raised

If the parent disappears (pipe EOF, or re-parented) the worker drains what the buffers
hold, flushes the sinks and exits. SIGINT is ignored (Ctrl-C reaches the whole process
group; the parent decides when to close); SIGTERM drains, flushes and exits.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import sys
import time
import traceback
from dataclasses import dataclass
from multiprocessing.connection import Connection
from types import FrameType
from typing import TYPE_CHECKING

from hil.telemetry.buffer import TickBuffer
from hil.telemetry.events import EventQueue
from hil.telemetry.schema import TelemetrySchema
from hil.telemetry.sinks import RerunSinkSpec

if TYPE_CHECKING:
    from hil.telemetry.core import PublisherCore

_log = logging.getLogger(__name__)

#: Longest the worker sleeps between checks that its parent is still there [s].
PARENT_CHECK_S = 0.25


@dataclass(frozen=True)
class WorkerConfig:
    """Everything the publisher process needs (pickled to it by ``multiprocessing``).

    Attributes
    ----------
    buffers : tuple of TickBuffer
        Attached to the parent's segments when unpickled.
    events : EventQueue
        Likewise.
    sinks : RerunSinkSpec
        Resolved.
    recording_id, event_source, application_id : str
    blueprint_schemas : tuple of TelemetrySchema, optional
    wall_time, yield_between_entities : bool
    period_s : float
        Cycle period once started [s].
    parent_pid : int
        The real-time process.
    nice : int
        Added to the worker's nice value, so that on a busy machine the scheduler
        prefers the real-time process (0: unchanged).
    """

    buffers: tuple[TickBuffer, ...]
    events: EventQueue
    sinks: RerunSinkSpec
    recording_id: str
    event_source: str
    blueprint_schemas: tuple[TelemetrySchema, ...] | None
    wall_time: bool
    yield_between_entities: bool
    application_id: str
    period_s: float
    parent_pid: int
    nice: int = 10

    def make_core(self) -> PublisherCore:
        """The core that publishes these buffers and events (in the worker, or in the publisher's thread)."""
        from hil.telemetry.core import PublisherCore

        return PublisherCore(
            self.buffers,
            self.events,
            self.sinks,
            recording_id=self.recording_id,
            event_source=self.event_source,
            blueprint_schemas=self.blueprint_schemas,
            wall_time=self.wall_time,
            yield_between_entities=self.yield_between_entities,
            application_id=self.application_id,
        )


def run_worker(config: WorkerConfig, conn: Connection) -> None:
    """Serve one publisher until it is closed, its parent disappears, or SIGTERM."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    terminated = False

    def on_term(signum: int, frame: FrameType | None) -> None:
        nonlocal terminated
        terminated = True

    signal.signal(signal.SIGTERM, on_term)
    if config.nice:
        with contextlib.suppress(OSError):
            os.nice(config.nice)
    try:
        core = config.make_core()
    except Exception:
        _send(conn, ("failed", traceback.format_exc()))
        return
    _send(conn, ("ready", os.getpid()))
    periodic = False
    next_cycle = 0.0
    clock = time.monotonic

    def parent_gone() -> bool:
        return os.getppid() != config.parent_pid

    while not terminated and not parent_gone():
        wait = min(next_cycle - clock(), PARENT_CHECK_S) if periodic else PARENT_CHECK_S
        try:
            has_message = conn.poll(max(wait, 0.0))
            message = conn.recv() if has_message else None
        except (EOFError, OSError):
            break  # the parent's end is closed: it is gone
        if message is None:
            if periodic and clock() >= next_cycle:
                next_cycle = clock() + config.period_s
                core.publish_now()
            continue
        kind = message[0]
        if kind == "start":
            periodic = True
            next_cycle = clock() + config.period_s
        elif kind == "publish":
            _send(conn, ("published", core.publish_now()))
        elif kind == "close":
            stats = core.close(float(message[1]))
            _send(conn, ("closed", stats))
            return
        else:
            _log.error("telemetry worker: unknown request %r", kind)
    # Parent gone or SIGTERM: keep what was pushed so far.
    core.close()
    _send(conn, ("closed", core.stats))


def _send(conn: Connection, message: tuple[object, ...]) -> None:
    with contextlib.suppress(EOFError, OSError):  # the parent is gone; nobody to tell
        conn.send(message)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m hil.telemetry.worker --fd N`` (started by TelemetryPublisher only)."""
    parser = argparse.ArgumentParser(prog="python -m hil.telemetry.worker", description=__doc__)
    parser.add_argument("--fd", type=int, required=True, help="inherited socket to the parent")
    args = parser.parse_args(argv)
    # Ctrl-C reaches the whole process group; the parent decides when to close.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    conn = Connection(args.fd)
    try:
        config = conn.recv()
    except EOFError:
        return 1  # parent gone before it sent the configuration
    except Exception:
        _send(conn, ("failed", traceback.format_exc()))
        return 1
    if not isinstance(config, WorkerConfig):
        _send(conn, ("failed", f"expected a WorkerConfig, got {type(config).__name__}"))
        return 1
    run_worker(config, conn)
    return 0


if __name__ == "__main__":
    # Run the imported module, not this __main__ copy: the pickled WorkerConfig names hil.telemetry.worker.
    from hil.telemetry.worker import main as _main

    sys.exit(_main())
