"""The telemetry publisher: drains tick buffers and events into Rerun, by default from its own process.

The real-time process only writes rows into shared-memory :class:`~hil.telemetry.buffer.TickBuffer`
rings and events into a shared-memory :class:`~hil.telemetry.events.EventQueue`. A
publisher process (:mod:`hil.telemetry.worker`, started with the ``spawn`` method) attaches
to them and does all the Rerun work (:class:`~hil.telemetry.core.PublisherCore`): every
``period_s`` (default 40 ms) it drains the buffers and sends one ``rr.send_columns`` per
entity. Rerun's calls hold the GIL for 40-150 us each and a cycle costs ~5 ms of CPU; in
its own process that no longer delays the tick. ``mode="thread"`` keeps the old
in-process thread (for comparison and tests).

This module does not import Rerun (the real-time process never loads it in process mode).
"""

from __future__ import annotations

import atexit
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from multiprocessing.connection import Connection
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, Literal

from hil.telemetry.buffer import TickBuffer
from hil.telemetry.events import EventQueue
from hil.telemetry.schema import TelemetrySchema
from hil.telemetry.sinks import RerunSinkSpec, new_recording_id
from hil.telemetry.stream import APPLICATION_ID, PublisherStats

if TYPE_CHECKING:
    from hil.telemetry.core import PublisherCore

#: Longest wait for the publisher process to start (import Rerun, open its sinks) [s].
WORKER_START_TIMEOUT_S = 120.0

_log = logging.getLogger(__name__)

PublisherMode = Literal["process", "thread"]


class TelemetryWorkerError(RuntimeError):
    """The publisher process failed to start, died, or did not answer."""


class TelemetryPublisher:
    """Drains tick buffers and events into one Rerun recording, off the real-time path.

    Construction starts the publisher process (or, in thread mode, builds the recording
    here); :meth:`start` waits for it to be up and begins the periodic cycles;
    :meth:`close` drains everything, flushes, stops the process and unlinks the shared
    memory. Several publishers start faster in parallel: construct them all, then start.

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
        Thread mode only: release the GIL (``time.sleep(0)``) after each entity so a
        waiting real-time thread gets it within one entity's send (~50 us). Against a
        thread that spins holding the GIL each yield costs up to
        ``sys.getswitchinterval()``, so it is off by default.
    application_id : str
        Rerun application id (``"rudder-hil"``).
    mode : {"process", "thread"}
        ``"process"`` (default): Rerun runs in a separate publisher process.
        ``"thread"``: in a daemon thread of this process, as before (tests, comparisons).
    worker_nice : int
        Process mode: niceness added to the publisher process (default 10), so a
        saturated machine gives the CPU to the real-time process first. The buffers
        absorb the publisher's delays (16384 rows = 16 s at 1 kHz in the CLI).

    Raises
    ------
    ValueError
        If no buffer is given, two buffers share a source, or ``mode`` is unknown.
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
        mode: PublisherMode = "process",
        worker_nice: int = 10,
    ) -> None:
        if not buffers:
            raise ValueError("TelemetryPublisher needs at least one TickBuffer")
        sources = [b.schema.source for b in buffers]
        if len(set(sources)) != len(sources):
            raise ValueError(f"TelemetryPublisher: buffers share a source: {sources}")
        if not period_s > 0.0:
            raise ValueError(f"TelemetryPublisher period_s must be > 0, got {period_s}")
        if mode not in ("process", "thread"):
            raise ValueError(f"TelemetryPublisher mode must be 'process' or 'thread', got {mode!r}")
        self.mode: PublisherMode = mode
        self.period_s = float(period_s)
        self.buffers = tuple(buffers)
        self.sinks = (sinks or RerunSinkSpec()).resolve(default_save_path)
        self.recording_id = recording_id or new_recording_id()
        self.events = EventQueue(event_capacity)
        self.event_source = event_source or sources[0]
        self.stats = PublisherStats(
            rows_sent=dict.fromkeys(sources, 0), rows_dropped=dict.fromkeys(sources, 0), publisher_pid=os.getpid()
        )
        self._closed = False
        self._started = False
        # Serialises requests to the worker and close(); never held while joining the thread.
        self._lock = threading.RLock()
        # Thread mode: one cycle at a time (the thread's or publish_now's).
        self._cycle_lock = threading.Lock()
        self._core: PublisherCore | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        # Process mode.
        self._process: subprocess.Popen[bytes] | None = None
        self._conn: Connection | None = None
        self._worker_pid: int | None = None
        self._worker_failure: str | None = None
        schemas = tuple(blueprint_schemas) if blueprint_schemas is not None else None
        if mode == "thread":
            from hil.telemetry.core import PublisherCore

            self._core = PublisherCore(
                self.buffers,
                self.events,
                self.sinks,
                recording_id=self.recording_id,
                event_source=self.event_source,
                blueprint_schemas=schemas,
                wall_time=wall_time,
                yield_between_entities=yield_between_entities,
                application_id=application_id,
            )
        else:
            self._spawn_worker(schemas, wall_time, yield_between_entities, application_id, worker_nice)
        atexit.register(self.close)

    # -- the publisher process -------------------------------------------------------------

    def _spawn_worker(
        self,
        schemas: tuple[TelemetrySchema, ...] | None,
        wall_time: bool,
        yield_between_entities: bool,
        application_id: str,
        nice: int,
    ) -> None:
        from hil.telemetry.worker import WorkerConfig

        config = WorkerConfig(
            buffers=self.buffers,
            events=self.events,
            sinks=self.sinks,
            recording_id=self.recording_id,
            event_source=self.event_source,
            blueprint_schemas=schemas,
            wall_time=wall_time,
            yield_between_entities=yield_between_entities,
            application_id=application_id,
            period_s=self.period_s,
            parent_pid=os.getpid(),
            nice=nice,
        )
        # A fresh interpreter (as multiprocessing's "spawn") that inherits none of this
        # process's threads or locks, and never re-runs this process's main script.
        ours, theirs = socket.socketpair()
        package_root = str(Path(__file__).resolve().parents[2])
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (package_root, env.get("PYTHONPATH", "")) if p)
        try:
            process = subprocess.Popen(
                [sys.executable, "-m", "hil.telemetry.worker", "--fd", str(theirs.fileno())],
                pass_fds=(theirs.fileno(),),
                stdin=subprocess.DEVNULL,
                env=env,
            )
        finally:
            theirs.close()
        conn = Connection(ours.detach())
        self._process, self._conn = process, conn
        conn.send(config)

    def _receive(self, kind: str, timeout_s: float) -> Any:
        """Wait for the worker's next ``kind`` message; ``ready`` on the way is noted."""
        conn, process = self._conn, self._process
        assert conn is not None and process is not None
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TelemetryWorkerError(f"telemetry worker pid {process.pid}: no {kind!r} within {timeout_s:g} s")
            # A message, or EOF when the worker exits.
            if not conn.poll(min(remaining, 1.0)):
                if process.poll() is not None:
                    raise TelemetryWorkerError(
                        f"telemetry worker pid {process.pid} exited with status {process.returncode} before {kind!r}"
                    )
                continue
            try:
                message = conn.recv()
            except EOFError:
                raise TelemetryWorkerError(f"telemetry worker pid {process.pid} closed its pipe") from None
            if message[0] == "ready":
                self._worker_pid = int(message[1])
                if kind == "ready":
                    return message[1]
            elif message[0] == "failed":
                self._worker_failure = str(message[1])
                raise TelemetryWorkerError(f"telemetry worker failed to start:\n{message[1]}")
            elif message[0] == kind:
                return message[1]

    def _request(self, message: tuple[object, ...]) -> None:
        assert self._conn is not None
        if self._worker_failure is not None:
            raise TelemetryWorkerError(f"telemetry worker failed to start:\n{self._worker_failure}")
        try:
            self._conn.send(message)
        except (BrokenPipeError, OSError) as exc:
            raise TelemetryWorkerError(f"telemetry worker gone: {exc}") from exc

    @property
    def worker_pid(self) -> int | None:
        """Pid of the publisher process as it reported itself (waits until it is up); None in thread mode.

        Raises
        ------
        TelemetryWorkerError
            If the process failed to start.
        """
        if self.mode == "thread":
            return None
        with self._lock:
            if self._worker_pid is None:
                self._receive("ready", WORKER_START_TIMEOUT_S)
        return self._worker_pid

    def wait_ready(self, timeout_s: float = WORKER_START_TIMEOUT_S) -> TelemetryPublisher:
        """Block until the publisher process has attached and opened its sinks (no-op in thread mode).

        Raises
        ------
        TelemetryWorkerError
            If it failed to start or did not within ``timeout_s``.
        """
        if self.mode == "process":
            with self._lock:
                if self._worker_pid is None:
                    self._receive("ready", timeout_s)
        return self

    # -- running ---------------------------------------------------------------------------

    def start(self, *, wait: bool = True) -> TelemetryPublisher:
        """Begin the periodic cycles.

        Parameters
        ----------
        wait : bool
            Process mode: return only once the publisher process is up (its start-up,
            importing Rerun and opening the sinks, takes 1-2 s of CPU that would
            otherwise compete with the first seconds of the real-time loop). ``False``
            returns at once (then :meth:`wait_ready` before the loop).

        Raises
        ------
        TelemetryWorkerError
            If the publisher process failed to start.
        """
        if self._closed:
            raise RuntimeError("TelemetryPublisher.start after close")
        with self._lock:
            if not self._started:
                self._started = True
                if self.mode == "thread":
                    self._thread = threading.Thread(target=self._run_thread, name="telemetry-publisher", daemon=True)
                    self._thread.start()
                else:
                    self._request(("start",))
        if wait:
            self.wait_ready()
        return self

    def _run_thread(self) -> None:
        assert self._core is not None
        while not self._stop.wait(self.period_s):
            with self._cycle_lock:
                self._core.publish_now()

    def publish_now(self) -> int:
        """Run one drain-and-send cycle now and wait for it (the publisher also runs them every ``period_s``).

        Returns
        -------
        int
            Tick rows sent in this cycle.

        Raises
        ------
        TelemetryWorkerError
            In process mode, if the publisher process is not running.
        """
        if self._core is not None:
            with self._cycle_lock:
                return self._core.publish_now()
        with self._lock:
            self._request(("publish",))
            return int(self._receive("published", WORKER_START_TIMEOUT_S))

    # -- shutting down ---------------------------------------------------------------------

    def close(self, timeout_s: float = 10.0) -> PublisherStats:
        """Stop publishing, send everything still buffered, flush and close the sinks.

        In process mode also waits for the publisher process to exit and unlinks the
        shared memory. Idempotent. Nothing pushed before ``close`` is lost unless it had
        already been overwritten (then it is counted in ``stats.rows_dropped``).

        Parameters
        ----------
        timeout_s : float
            Longest wait for the sinks to flush [s].

        Returns
        -------
        PublisherStats
        """
        with self._lock:
            if self._closed:
                return self.stats
            self._closed = True
        if self._core is not None:
            self._stop.set()
            if self._thread is not None and self._thread is not threading.current_thread():
                self._thread.join(timeout=timeout_s)
            with self._cycle_lock:
                self.stats = self._core.close(timeout_s)
        else:
            with self._lock:
                self._close_worker(timeout_s)
        for buf in self.buffers:
            buf.unlink()
        self.events.unlink()
        atexit.unregister(self.close)
        return self.stats

    def _close_worker(self, timeout_s: float) -> None:
        process, conn = self._process, self._conn
        assert process is not None and conn is not None
        try:
            self._request(("close", timeout_s))
            # The worker may still be starting: allow for that, then for the drain and flush.
            self.stats = self._receive("closed", WORKER_START_TIMEOUT_S + timeout_s)
        except TelemetryWorkerError:
            self.stats.errors += 1
            _log.exception("telemetry: publisher process did not close cleanly")
        try:
            process.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            process.terminate()
            try:
                process.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        conn.close()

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
