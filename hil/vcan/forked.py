"""Python processes forked from one preloaded interpreter: a start-up in milliseconds, not a minute.

In the software-emulated VM a Python start-up with the rig's imports (numpy, scipy, python-can,
cantools) takes 30 to 100 s, so a tier that starts a dozen node processes spends most of its time
importing. :func:`preload` imports those modules once in this process; :func:`fork_python` then
forks a child that runs ``python -m MODULE ARGS`` or ``python SCRIPT ARGS`` the way a fresh
interpreter would (``runpy``, ``__main__``, fresh signal handlers, warning filters and ``atexit``
registry, stdin from ``/dev/null``, stdout and stderr into a pipe), but with the imports already
done. The child is a separate OS process with its own pid, sockets and signals; only the
interpreter's start-up and the imports are shared. Stdlib only, Linux (``os.fork``).
"""

from __future__ import annotations

import atexit
import contextlib
import faulthandler
import importlib
import io
import os
import runpy
import signal
import subprocess
import sys
import threading
import time
import traceback
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NoReturn

#: How often :meth:`ForkedProcess.wait` looks at a child that has a timeout [s].
_POLL_S = 0.05


def preload(modules: Sequence[str], *, warm_up: bool = True) -> dict[str, float]:
    """Import ``modules`` in this process, so children forked later start with them.

    Parameters
    ----------
    modules : sequence of str
        Dotted module names, imported in order.
    warm_up : bool
        Then call :func:`hil.jit.warm_up` if those modules imported :mod:`hil.jit`, so their compiled
        kernels are in memory (a child inherits them instead of loading numba's cache).

    Returns
    -------
    dict
        Seconds each import took (``"hil.jit.warm_up"`` for the warm-up), in order.
    """
    took: dict[str, float] = {}
    for name in modules:
        started = time.perf_counter()
        importlib.import_module(name)
        took[name] = time.perf_counter() - started
    # Only where a preloaded module defines kernels: importing numba alone took 74 s in the VM.
    if warm_up and "hil.jit" in sys.modules:
        started = time.perf_counter()
        sys.modules["hil.jit"].warm_up()
        took["hil.jit.warm_up"] = time.perf_counter() - started
    return took


class ForkedProcess:
    """A child of :func:`fork_python`, with the part of :class:`subprocess.Popen` the tier uses.

    Attributes
    ----------
    args : list of str
        The command it stands for (``[sys.executable, "-m", MODULE, ...]``).
    pid : int
        The child's process id.
    returncode : int or None
        Exit status once it ended (``-N`` when killed by signal ``N``, as ``Popen``), else ``None``.
    """

    def __init__(self, args: list[str], pid: int, output_fd: int) -> None:
        self.args = args
        self.pid = pid
        self.returncode: int | None = None
        self._chunks: list[bytes] = []
        self._reader = threading.Thread(target=self._read, args=(output_fd,), daemon=True)
        self._reader.start()

    def _read(self, fd: int) -> None:
        # os.read only: no Python-level lock a later fork could inherit held.
        try:
            while chunk := os.read(fd, 65536):
                self._chunks.append(chunk)
        finally:
            os.close(fd)

    def poll(self) -> int | None:
        """The exit status if the child has ended, else ``None`` (reaps it)."""
        if self.returncode is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid == self.pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the child to end and return its exit status.

        Raises
        ------
        subprocess.TimeoutExpired
            If it still runs after ``timeout`` seconds.
        """
        if timeout is None:
            if self.returncode is None:
                self.returncode = os.waitstatus_to_exitcode(os.waitpid(self.pid, 0)[1])
            return self.returncode
        deadline = time.monotonic() + timeout
        while (code := self.poll()) is None:
            if time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(self.args, timeout)
            time.sleep(_POLL_S)
        return code

    def communicate(self, timeout: float | None = None) -> tuple[str, None]:
        """Wait for the child to end; return its stdout and stderr (interleaved) as text, and ``None``."""
        self.wait(timeout)
        self._reader.join()
        return b"".join(self._chunks).decode(errors="replace"), None

    def send_signal(self, sig: int) -> None:
        """Send ``sig`` to the child, unless it has already been reaped."""
        if self.poll() is None:
            os.kill(self.pid, sig)

    def terminate(self) -> None:
        """SIGTERM."""
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        """SIGKILL."""
        self.send_signal(signal.SIGKILL)


def fork_python(
    args: Sequence[str], *, env: Mapping[str, str] | None = None, cwd: str | Path | None = None
) -> ForkedProcess:
    """Fork a child that runs ``python ARGS`` in this (preloaded) interpreter.

    Parameters
    ----------
    args : sequence of str
        What would follow the interpreter on its command line: ``["-m", "MODULE", *argv]`` or
        ``["SCRIPT.py", *argv]``. Interpreter options are not supported.
    env : mapping, optional
        The child's whole environment (default: this process's).
    cwd : path-like, optional
        The child's working directory (default: this process's).

    Returns
    -------
    ForkedProcess

    Raises
    ------
    ValueError
        If ``args`` is empty, starts with an interpreter option other than ``-m``, or ``-m`` has no module.
    """
    words = list(args)
    if not words or (words[0].startswith("-") and words[0] != "-m") or words == ["-m"]:
        raise ValueError(f"expected ['-m', MODULE, ...] or [SCRIPT, ...], got {words!r}")
    command = [sys.executable, *words]
    child_env = dict(os.environ if env is None else env)
    workdir = os.fspath(cwd) if cwd is not None else os.getcwd()
    read_fd, write_fd = os.pipe()
    # Nothing of ours may sit half-written in a buffer the child would write out a second time.
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child; its coverage is its behaviour, tested through the parent
        os.close(read_fd)
        _run_child(words, child_env, workdir, write_fd)
    os.close(write_fd)
    return ForkedProcess(command, pid, read_fd)


def _fresh_interpreter_state(env: Mapping[str, str], cwd: str, output_fd: int) -> None:
    """Undo what the parent (pytest, say) set up that a fresh interpreter would not have."""
    for sig in signal.valid_signals():
        if sig in (signal.SIGKILL, signal.SIGSTOP):
            continue
        with contextlib.suppress(OSError, ValueError):  # some cannot be caught or set
            signal.signal(sig, signal.SIG_DFL)
    # What CPython itself installs at start-up.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGPIPE, signal.SIG_IGN)
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_SETMASK, set())
    if faulthandler.is_enabled():
        faulthandler.disable()
    atexit._clear()
    # CPython's default filters (a release build, no -W, no PYTHONWARNINGS), last one first.
    warnings.resetwarnings()
    warnings.filterwarnings("ignore", category=ResourceWarning)
    warnings.filterwarnings("ignore", category=ImportWarning)
    warnings.filterwarnings("ignore", category=PendingDeprecationWarning)
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    warnings.filterwarnings("default", category=DeprecationWarning, module="__main__")
    os.environ.clear()
    os.environ.update(env)
    os.chdir(cwd)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.close(null)
    os.dup2(output_fd, 1)
    os.dup2(output_fd, 2)
    os.close(output_fd)
    # As exec with close_fds: the parent's other descriptors (pytest keeps a copy of the original
    # stdout, say) must not stay open as long as the child runs.
    os.closerange(3, _max_fd())
    # New text streams over the new fds; the parent's objects are left alone (their locks may be held).
    sys.stdin = io.TextIOWrapper(io.FileIO(0, "r", closefd=False))
    sys.stdout = io.TextIOWrapper(io.FileIO(1, "w", closefd=False), write_through=True, line_buffering=True)
    sys.stderr = io.TextIOWrapper(
        io.FileIO(2, "w", closefd=False), write_through=True, line_buffering=True, errors="backslashreplace"
    )


def _max_fd() -> int:
    try:
        return int(os.sysconf("SC_OPEN_MAX"))
    except (OSError, ValueError):
        return 1024


def _exit_status(exc: SystemExit) -> int:
    """The exit status CPython gives for an uncaught ``SystemExit`` (printing a non-int code)."""
    code = exc.code
    if code is None:
        return 0
    if isinstance(code, int):
        return code & 0xFF
    print(code, file=sys.stderr)
    return 1


def _run_child(words: list[str], env: Mapping[str, str], cwd: str, output_fd: int) -> NoReturn:
    status = 1
    try:
        _fresh_interpreter_state(env, cwd, output_fd)
        if words[0] == "-m":
            sys.argv = [words[1], *words[2:]]  # runpy puts the module's file in argv[0]
            sys.path.insert(0, cwd)
            run: Callable[[], dict[str, Any]] = lambda: runpy.run_module(  # noqa: E731
                words[1], run_name="__main__", alter_sys=True
            )
        else:
            script = os.path.join(cwd, words[0])
            sys.argv = [words[0], *words[1:]]
            sys.path.insert(0, os.path.dirname(script))
            run = lambda: runpy.run_path(script, run_name="__main__")  # noqa: E731
        try:
            run()
            status = 0
        except SystemExit as exc:
            status = _exit_status(exc)
        except KeyboardInterrupt:
            traceback.print_exc()
            status = -int(signal.SIGINT)  # CPython ends by the signal itself, so its parent sees -2
        except BaseException:
            traceback.print_exc()
            status = 1
        atexit._run_exitfuncs()
        for thread in threading.enumerate():  # as interpreter shutdown: wait for non-daemon threads
            if thread is not threading.current_thread() and not thread.daemon:
                thread.join()
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        if status < 0:
            signal.signal(-status, signal.SIG_DFL)
            os.kill(os.getpid(), -status)
        os._exit(status if status >= 0 else 1)
