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
import contextlib
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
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
    from hil.telemetry.worker import WorkerConfig

#: How long the publisher process gets from its spawn to be up (import Rerun, open its sinks) [s]:
#: past it the publisher is reported late (once), and :meth:`TelemetryPublisher.close` stops it.
#: The loop never waits for it that long (see :data:`START_WAIT_S`).
WORKER_START_TIMEOUT_S = 120.0

#: Longest :meth:`TelemetryPublisher.start` waits before the loop starts without the publisher [s].
#: On the host the process is up in 1-2 s; in the VM it has taken more than 120 s.
START_WAIT_S = 5.0

#: Period of the watcher thread's checks (worker alive, rows lost) [s].
_WATCH_S = 0.5

_log = logging.getLogger(__name__)

PublisherMode = Literal["process", "thread"]


class TelemetryWorkerError(RuntimeError):
    """The publisher process failed to start, died, or did not answer (raised by the explicit
    waits :meth:`TelemetryPublisher.wait_ready`, :attr:`~TelemetryPublisher.worker_pid` and
    :meth:`~TelemetryPublisher.publish_now`; never by ``start`` or ``close``)."""


def _exit_text(status: int | None) -> str:
    if status is None:
        return "closed its pipe"
    if status < 0:
        try:
            name = signal.Signals(-status).name
        except ValueError:
            name = f"signal {-status}"
        return f"killed by {name}"
    return f"exited with status {status}"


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
    start_timeout_s : float
        Process mode: how long the publisher process gets from its spawn to be up
        (:data:`WORKER_START_TIMEOUT_S`). The loop does not wait for it (see :meth:`start`).
    warn : callable, optional
        Told, once per cause, why recordings are being lost (a publisher late to start,
        failed, killed, or too slow). Default: this module's logger.

    Telemetry is the lossy path: a publisher process that is slow to start, fails, dies or
    falls behind costs recordings, counted in :attr:`stats` (``rows_dropped``,
    ``failure``) and warned once, never the real-time loop. In process mode a daemon
    watcher thread (it waits in ``select``, off the GIL) reads the worker's pipe.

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
        start_timeout_s: float = WORKER_START_TIMEOUT_S,
        warn: Callable[[str], None] | None = None,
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
        self.start_timeout_s = float(start_timeout_s)
        self.warn: Callable[[str], None] = warn or _log.warning
        self._warned: set[str] = set()
        self._cond = threading.Condition()  # the watcher's news: ready, replies, gone
        self._replies: dict[str, list[Any]] = {}
        self._gone: str | None = None
        self._closing = False
        self._watcher: threading.Thread | None = None
        self._spawned_at = time.monotonic()
        schemas = tuple(blueprint_schemas) if blueprint_schemas is not None else None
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
            nice=worker_nice,
        )
        if mode == "thread":
            self._core = config.make_core()
        else:
            self._spawn_worker(config)
        atexit.register(self.close)

    # -- the publisher process -------------------------------------------------------------

    def _spawn_worker(self, config: WorkerConfig) -> None:
        # A fresh interpreter (as multiprocessing's "spawn") that inherits none of this
        # process's threads or locks, and never re-runs this process's main script.
        ours, theirs = socket.socketpair()
        package_root = str(Path(__file__).resolve().parents[2])
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (package_root, env.get("PYTHONPATH", "")) if p)
        self._spawned_at = time.monotonic()
        try:
            process = subprocess.Popen(
                [sys.executable, "-m", "hil.telemetry.worker", "--fd", str(theirs.fileno())],
                pass_fds=(theirs.fileno(),),
                stdin=subprocess.DEVNULL,
                env=env,
            )
        except OSError as exc:  # no process, no recording: the loop runs without it
            ours.close()
            self._worker_gone(f"could not start the publisher process ({exc})")
            return
        finally:
            theirs.close()
        conn = Connection(ours.detach())
        self._process, self._conn = process, conn
        try:
            conn.send(config)
        except OSError as exc:
            self._worker_gone(f"publisher process pid {process.pid} took no configuration ({exc})")
            return
        # The only reader of the worker's pipe: notes 'ready', replies, failure and death, and warns.
        self._watcher = threading.Thread(target=self._watch, name="telemetry-watcher", daemon=True)
        self._watcher.start()

    def _warn(self, key: str, text: str) -> None:
        """Say ``text`` once per ``key`` (a cause of lost recordings is reported once, not every cycle)."""
        if key in self._warned:
            return
        self._warned.add(key)
        self.warn(f"telemetry: {text}")

    def _worker_gone(self, reason: str) -> None:
        """The publisher process will publish nothing more (failed, died, or never started)."""
        with self._cond:
            if self._gone is None:
                self._gone = reason
            self._cond.notify_all()
        if not self._closing:
            self._warn("gone", f"{reason}; the loop runs on, unpublished rows are lost (counted in the summary)")

    def _watch(self) -> None:
        conn, process = self._conn, self._process
        assert conn is not None and process is not None
        while True:
            try:
                has_message = conn.poll(_WATCH_S)
                message = conn.recv() if has_message else None
            except (EOFError, OSError):
                message = None
                has_message = True  # EOF: the worker has exited (or closed its end)
            if message is None:
                if has_message or process.poll() is not None:
                    try:
                        status = process.wait(timeout=5.0)
                    except subprocess.TimeoutExpired:
                        status = None
                    self._worker_gone(f"publisher process pid {process.pid} {_exit_text(status)}")
                    return
                self._check_progress()
                continue
            kind = message[0]
            with self._cond:
                if kind == "ready":
                    self._worker_pid = int(message[1])
                elif kind == "failed":
                    self._worker_failure = str(message[1])
                else:
                    self._replies.setdefault(kind, []).append(message[1])
                self._cond.notify_all()
            if kind == "failed":
                self._worker_gone(f"publisher process failed to start:\n{message[1]}")
            elif kind == "closed":
                self._worker_gone("publisher process closed")

    def _check_progress(self) -> None:
        """Warn (once) when the publisher is late to attach or rows are being lost."""
        if self._worker_pid is None and time.monotonic() - self._spawned_at > self.start_timeout_s:
            self._warn(
                "late",
                f"publisher process not ready after {self.start_timeout_s:g} s; the loop runs on, "
                "rows older than the buffers hold are lost (counted in the summary)",
            )
        lost = self.rows_lost()
        if any(lost.values()):
            self._warn("lost", f"rows lost so far {lost} (publisher too slow or not attached; counted in the summary)")

    def rows_lost(self) -> dict[str, int]:
        """Rows already lost per source: overwritten before the publisher drained them (readable any time)."""
        return {b.schema.source: b.dropped_total + max(0, b.pending - (b.capacity - 1)) for b in self.buffers}

    def _await(self, kind: str, timeout_s: float) -> Any:
        """Wait for the worker's next ``kind`` reply (or ``ready``), from the watcher thread.

        Raises
        ------
        TelemetryWorkerError
            If the worker failed, exited, or did not answer within ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                if kind == "ready" and self._worker_pid is not None:
                    return self._worker_pid
                replies = self._replies.get(kind)
                if replies:
                    return replies.pop(0)
                if self._worker_failure is not None:
                    raise TelemetryWorkerError(f"telemetry worker failed to start:\n{self._worker_failure}")
                if self._gone is not None:
                    raise TelemetryWorkerError(f"telemetry worker gone before {kind!r}: {self._gone}")
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    pid = self._process.pid if self._process is not None else None
                    raise TelemetryWorkerError(f"telemetry worker pid {pid}: no {kind!r} within {timeout_s:g} s")
                self._cond.wait(remaining)

    def _request(self, message: tuple[object, ...]) -> None:
        if self._gone is not None or self._conn is None:
            raise TelemetryWorkerError(f"telemetry worker gone: {self._gone}")
        try:
            self._conn.send(message)
        except (BrokenPipeError, OSError) as exc:
            raise TelemetryWorkerError(f"telemetry worker gone: {exc}") from exc

    @property
    def ready(self) -> bool:
        """The publisher is up and draining (always True in thread mode); never waits."""
        return self.mode == "thread" or (self._worker_pid is not None and self._gone is None)

    @property
    def failure(self) -> str | None:
        """Why the publisher process stopped publishing before its close (never ready, failed, killed), or None."""
        if self._closed:
            return self.stats.failure or None
        return self._gone

    @property
    def worker_pid(self) -> int | None:
        """Pid of the publisher process as it reported itself (waits until it is up); None in thread mode.

        Raises
        ------
        TelemetryWorkerError
            If the process failed to start or did not within :attr:`start_timeout_s`.
        """
        if self.mode == "thread":
            return None
        return int(self._await("ready", self.start_timeout_s))

    @property
    def worker_process_pid(self) -> int | None:
        """Pid of the publisher process as started (without waiting for it); None in thread mode."""
        return None if self._process is None else self._process.pid

    def wait_ready(self, timeout_s: float | None = None) -> TelemetryPublisher:
        """Block until the publisher process has attached and opened its sinks (no-op in thread mode).

        Parameters
        ----------
        timeout_s : float, optional
            Longest wait [s] (default :attr:`start_timeout_s`).

        Raises
        ------
        TelemetryWorkerError
            If it failed to start or did not within ``timeout_s``.
        """
        if self.mode == "process":
            self._await("ready", self.start_timeout_s if timeout_s is None else timeout_s)
        return self

    # -- running ---------------------------------------------------------------------------

    def start(self, *, wait: bool = True, wait_s: float = START_WAIT_S) -> TelemetryPublisher:
        """Begin the periodic cycles. Never raises for a publisher process that is slow, failed or gone.

        Parameters
        ----------
        wait : bool
            Process mode: wait (at most ``wait_s``) for the publisher process to be up, so
            that its start-up (importing Rerun, opening the sinks: 1-2 s of CPU on the host)
            does not compete with the loop's first seconds. Past ``wait_s`` this returns
            anyway (warned once): the loop starts on time, the process attaches when it is
            ready and drains what the buffers still hold; older rows are lost and counted.
        wait_s : float
            Longest wait [s] from the process's spawn (default :data:`START_WAIT_S`).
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
                    with contextlib.suppress(TelemetryWorkerError):  # gone: already warned
                        self._request(("start",))
        if wait and self.mode == "process" and self._gone is None:
            try:
                # Counted from the spawn: publishers constructed together boot and are waited for together.
                self._await("ready", max(0.0, self._spawned_at + wait_s - time.monotonic()))
            except TelemetryWorkerError:
                if self._gone is None:
                    self._warn(
                        "slow",
                        f"publisher process not up after {wait_s:g} s; the loop starts without it "
                        f"(buffers hold {min(b.capacity for b in self.buffers)} rows until it attaches)",
                    )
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
            return int(self._await("published", self.start_timeout_s))

    # -- shutting down ---------------------------------------------------------------------

    def close(self, timeout_s: float = 10.0) -> PublisherStats:
        """Stop publishing, send everything still buffered, flush and close the sinks. Never raises.

        In process mode also waits for the publisher process to exit and unlinks the shared
        memory. A process still starting gets ``timeout_s`` more (within :attr:`start_timeout_s`
        of its spawn) to attach and drain; one that never did, failed or died is stopped, and every row
        it did not drain is counted in ``stats.rows_dropped`` (its reason in
        ``stats.failure``). Idempotent. Nothing pushed before ``close`` is lost unless it had
        already been overwritten or the publisher was gone (then it is counted).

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
        failure = self._gone  # before close: failed, died or never started
        stats: PublisherStats | None = None
        if failure is None:
            try:
                self._closing = True  # from here the worker's exit is expected
                self._request(("close", timeout_s))
                if self._worker_pid is None:
                    # Still starting: at most one flush timeout more (a shutdown must not hang),
                    # within its start-up allowance; the close request waits in its pipe.
                    left_s = self._spawned_at + self.start_timeout_s - time.monotonic()
                    try:
                        self._await("ready", min(timeout_s, max(0.0, left_s)))
                    except TelemetryWorkerError:
                        if self._gone is None:
                            raise TelemetryWorkerError(
                                f"publisher process not ready {time.monotonic() - self._spawned_at:.1f} s "
                                "after its start"
                            ) from None
                        raise
                stats = self._await("closed", timeout_s + 5.0)  # the drain, then the sinks' flush
            except TelemetryWorkerError as exc:
                failure = self._gone if self._gone and self._gone != "publisher process closed" else str(exc)
        self._closing = True
        process = self._process
        if process is not None:
            try:
                process.wait(timeout=5.0 if stats is not None else 0.5)
            except subprocess.TimeoutExpired:
                process.kill()  # it holds no state the buffers do not: nothing more to lose
                process.wait()
        if self._watcher is not None:
            self._watcher.join(timeout=10.0)
        if self._conn is not None:
            self._conn.close()
        if stats is not None:
            self.stats = stats
            return
        # No report from the worker: count from the shared memory what it drained and what it lost.
        self.stats = self._stats_from_buffers(failure or "publisher process gone")
        self._warn(
            "gone",
            f"{self.stats.failure}; rows not recorded {self.stats.rows_dropped} of "
            f"{ {b.schema.source: b.pushed for b in self.buffers} }",
        )

    def _stats_from_buffers(self, failure: str) -> PublisherStats:
        """Counts without the worker's report: rows it drained are ``rows_sent`` (a killed process may
        also have lost its sink's unflushed tail), every other row pushed is ``rows_dropped``."""
        drained = {b.schema.source: b.pushed - b.pending - b.dropped_total for b in self.buffers}
        return PublisherStats(
            rows_sent=drained,
            rows_dropped={b.schema.source: b.pushed - drained[b.schema.source] for b in self.buffers},
            events_sent=self.events.posted - self.events.dropped_total - self.events.pending,
            events_dropped=self.events.dropped_total + self.events.pending,
            errors=1,
            publisher_pid=self._worker_pid or 0,
            failure=failure,
        )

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
