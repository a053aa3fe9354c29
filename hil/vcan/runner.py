"""Run a command with a real, up SocketCAN ``vcan0``: natively, or inside a virtme-ng VM.

On a host whose kernel has SocketCAN the command runs directly after ``vcan0`` is
created and brought up. Otherwise a small VM boots a cached Debian kernel over the
host's root filesystem (shared read-only, see ``docs/vcan-runner.md``); a generated
guest script creates ``vcan0``, runs the command in the same working directory with
the variables that matter, and writes its output and exit status into an exchange
folder shared read-write (``vng`` itself always exits 255 and loses the guest's
output when stdout is not a terminal). Stdlib only.
"""

from __future__ import annotations

import os
import platform
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from hil.vcan.errors import VcanRunTimeoutError, VcanUnavailableError
from hil.vcan.probe import (
    cache_dir,
    interface_state,
    native_vcan_available,
    socketcan_error,
    vm_status,
)

#: Default wall-clock limit for one run, VM boot included [s].
DEFAULT_TIMEOUT_S = 900.0
#: Default guest memory (``vng --memory``).
DEFAULT_MEMORY = "1G"
#: Default guest CPUs (``vng --cpus``).
DEFAULT_CPUS = 2

#: Host variables always forwarded to the guest (when set). NUMBA_CPU_NAME and NUMBA_CACHE_DIR: the guest
#: loads the kernels the host compiled for that CPU into that folder (``hil.vcan.numba_cache``).
FORWARDED_ENV_NAMES: tuple[str, ...] = (
    "PATH",
    "VIRTUAL_ENV",
    "CI",
    "PYTHONPATH",
    "LANG",
    "LC_ALL",
    "TZ",
    "NUMBA_CPU_NAME",
    "NUMBA_CACHE_DIR",
)
#: Host variables with these prefixes are forwarded too.
FORWARDED_ENV_PREFIXES: tuple[str, ...] = ("HIL_",)

# Names of the files in the exchange folder (host and guest agree on them).
GUEST_SCRIPT = "guest.sh"
GUEST_ENV = "env.sh"
GUEST_OUTPUT = "output.log"
GUEST_STATUS = "exit-status"
GUEST_KERNEL = "kernel"
GUEST_FAILURE = "failure"
GUEST_SETUP_LOG = "vcan-setup.log"
VNG_LOG = "vng.log"

_SHELL_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")

# Exit status the CLI uses when the run timed out (as coreutils ``timeout``).
TIMEOUT_EXIT_STATUS = 124


@dataclass(frozen=True)
class CompletedRun:
    """The outcome of :func:`run_in_vcan`.

    Attributes
    ----------
    returncode : int
        The command's exit status (inside the guest on the VM path).
    output : str
        The command's stdout and stderr, interleaved as written.
    kernel : str
        Release of the kernel that provided ``vcan0`` (``uname -r`` where it ran).
    used_vm : bool
        Whether the command ran inside the virtme-ng VM.
    channel : str
        The SocketCAN interface that was up for the command.
    boot_s : float
        Time from starting ``vng`` until the guest script began [s]; 0 natively.
    total_s : float
        Wall-clock time of the whole run [s].
    """

    returncode: int
    output: str
    kernel: str
    used_vm: bool
    channel: str
    boot_s: float
    total_s: float


@dataclass(frozen=True)
class GuestResult:
    """What the guest script left in the exchange folder.

    Attributes
    ----------
    returncode : int or None
        The command's exit status; ``None`` if the script never got to write it.
    output : str
        Contents of the output file (empty if missing).
    kernel : str
        ``uname -r`` inside the guest (empty if the script never ran).
    failure : str
        Why the script gave up before running the command (empty if it did not).
    setup_log : str
        Output of ``modprobe vcan`` / ``ip link`` in the guest.
    """

    returncode: int | None
    output: str
    kernel: str
    failure: str
    setup_log: str


def project_root(start: Path | None = None) -> Path:
    """Find the project root: the nearest ancestor of ``start`` with ``pyproject.toml`` and ``hil/``.

    Parameters
    ----------
    start : pathlib.Path, optional
        Where to start looking; default the current directory.

    Returns
    -------
    pathlib.Path
        The project root, or ``start`` itself when no ancestor qualifies.
    """
    here = (start or Path.cwd()).resolve()
    for candidate in (here, *here.parents):
        if (candidate / "pyproject.toml").is_file() and (candidate / "hil").is_dir():
            return candidate
    return here


def default_rwdir(start: Path | None = None) -> Path:
    """The project's ``runs/`` folder, the read-write folder every run gets by default."""
    return project_root(start) / "runs"


def select_guest_env(
    host_env: Mapping[str, str],
    *,
    pass_env: Sequence[str] = (),
    extra_env: Mapping[str, str] | None = None,
    rwdir: Path,
    channel: str,
) -> dict[str, str]:
    """Choose the environment the command gets inside the guest.

    Parameters
    ----------
    host_env : mapping
        The host environment (usually ``os.environ``).
    pass_env : sequence of str
        Further host variable names to forward (``--env NAME``); unset ones are skipped.
    extra_env : mapping, optional
        Variables to set explicitly (``--env NAME=VALUE``); they win over host values.
    rwdir : pathlib.Path
        Exported as ``HIL_VCAN_RWDIR``: where the command may write results.
    channel : str
        Exported as ``HIL_VCAN_CHANNEL``.

    Returns
    -------
    dict
        Name to value. ``HIL_VCAN_KERNEL`` is not in it: the guest sets it from ``uname -r``.
    """
    env = {name: value for name, value in host_env.items() if name.startswith(FORWARDED_ENV_PREFIXES)}
    for name in (*FORWARDED_ENV_NAMES, *pass_env):
        if name in host_env:
            env[name] = host_env[name]
    # The host filesystem is read-only in the guest: no bytecode, no pytest cache.
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    env["PYTHONUNBUFFERED"] = "1"
    addopts = host_env.get("PYTEST_ADDOPTS", "")
    if "no:cacheprovider" not in addopts:
        addopts = f"{addopts} -p no:cacheprovider".strip()
    env["PYTEST_ADDOPTS"] = addopts
    env.update(extra_env or {})
    env["HIL_VCAN_RWDIR"] = str(rwdir)
    env["HIL_VCAN_CHANNEL"] = channel
    env["HIL_VCAN_GUEST"] = "1"
    return env


def render_env_file(env: Mapping[str, str]) -> str:
    """Render ``env`` as POSIX-shell ``export`` lines (sourced by the guest script).

    Raises
    ------
    ValueError
        If a name is not a valid shell variable name.
    """
    lines = []
    for name, value in sorted(env.items()):
        if not _SHELL_NAME.fullmatch(name):
            raise ValueError(f"environment variable name {name!r} is not a valid shell name")
        lines.append(f"export {name}={shlex.quote(value)}")
    return "\n".join(lines) + "\n"


GUEST_EXTRA_CHANNELS: tuple[str, ...] = ("vcan1",)
"""Interfaces the guest creates besides ``channel``: the fault insertion unit's second bus (``hil fiu``
between vcan0 and vcan1)."""


def render_guest_script(
    cmd: Sequence[str],
    *,
    exchange: Path,
    cwd: Path,
    channel: str = "vcan0",
    extra_channels: Sequence[str] = GUEST_EXTRA_CHANNELS,
) -> str:
    """Render the POSIX shell script the guest runs.

    It creates and brings up ``channel`` (and ``extra_channels``), records ``uname -r``, sources the env file,
    changes to ``cwd``, runs ``cmd`` with stdout and stderr into the output file and
    writes the exit status last (atomically, so the host never reads half of it).

    Parameters
    ----------
    cmd : sequence of str
        The command and its arguments (not interpreted by a shell).
    exchange : pathlib.Path
        The read-write exchange folder (same path in host and guest).
    cwd : pathlib.Path
        Working directory for the command.
    channel : str
        Interface to create.
    extra_channels : sequence of str
        Further interfaces to create (default :data:`GUEST_EXTRA_CHANNELS`).
    """
    if not cmd:
        raise ValueError("guest command is empty: give the command after `--`")
    q = shlex.quote
    x = '"$X"'
    extras = [name for name in dict.fromkeys(extra_channels) if name != channel]
    links = "".join(f" && ip link add dev {q(name)} type vcan && ip link set up {q(name)}" for name in extras)
    created = " and ".join([channel, *extras])
    return f"""#!/bin/sh
# Generated by hil.vcan.runner; runs as root inside the virtme-ng guest.
X={q(str(exchange))}
fail() {{ printf '%s\\n' "$1" >{x}/{GUEST_FAILURE}; exit 0; }}
uname -r >{x}/{GUEST_KERNEL}
{{ modprobe vcan && ip link add dev {q(channel)} type vcan && ip link set up {q(channel)}{links}; }} \\
    >{x}/{GUEST_SETUP_LOG} 2>&1 || fail {q(f"could not create {created} in the guest (modprobe vcan / ip link)")}
. {x}/{GUEST_ENV} || fail "could not source the environment file"
HIL_VCAN_KERNEL=$(uname -r)
export HIL_VCAN_KERNEL
cd {q(str(cwd))} || fail {q(f"could not cd to {cwd} in the guest")}
{shlex.join(cmd)} </dev/null >{x}/{GUEST_OUTPUT} 2>&1
echo $? >{x}/{GUEST_STATUS}.tmp
mv {x}/{GUEST_STATUS}.tmp {x}/{GUEST_STATUS}
"""


def build_vng_command(
    vng: Path,
    vmlinuz: Path,
    script: Path,
    *,
    rwdirs: Sequence[Path],
    cpus: int = DEFAULT_CPUS,
    memory: str = DEFAULT_MEMORY,
) -> list[str]:
    """Build the ``vng`` command line that boots ``vmlinuz`` and runs ``script`` as root.

    Always ``--disable-kvm`` (KVM guests hang at boot on these hosts) and ``--verbose``
    (the console log is the only clue when a boot fails).
    """
    if cpus < 1:
        raise ValueError(f"cpus must be >= 1, got {cpus}")
    cmd = [str(vng), "--disable-kvm", "--verbose", "--cpus", str(cpus), "--memory", memory]
    for rwdir in rwdirs:
        cmd += ["--rwdir", str(rwdir)]
    cmd += ["--run", str(vmlinuz), "--user", "root", "--exec", f"sh {shlex.quote(str(script))}"]
    return cmd


def read_guest_result(exchange: Path) -> GuestResult:
    """Read what the guest script left in ``exchange`` (tolerates missing files)."""

    def text(name: str) -> str:
        try:
            return (exchange / name).read_text(errors="replace")
        except OSError:
            return ""

    status = text(GUEST_STATUS).strip()
    try:
        returncode: int | None = int(status) if status else None
    except ValueError:
        returncode = None
    return GuestResult(
        returncode=returncode,
        output=text(GUEST_OUTPUT),
        kernel=text(GUEST_KERNEL).strip(),
        failure=text(GUEST_FAILURE).strip(),
        setup_log=text(GUEST_SETUP_LOG).strip(),
    )


def _tail(text: str, lines: int = 5) -> str:
    return " | ".join(line.strip() for line in text.strip().splitlines()[-lines:])


class _FileFollower(threading.Thread):
    """Copy a growing file to a stream (like ``tail -f``) until stopped."""

    def __init__(self, path: Path, stream: TextIO | None, poll_s: float = 0.2) -> None:
        super().__init__(daemon=True)
        self._path = path
        self._stream = stream
        self._poll_s = poll_s
        self._stop_event = threading.Event()
        self._offset = 0

    def _pump(self) -> None:
        try:
            with self._path.open("rb") as handle:
                handle.seek(self._offset)
                chunk = handle.read()
        except OSError:
            return
        if chunk:
            self._offset += len(chunk)
            if self._stream is not None:
                self._stream.write(chunk.decode(errors="replace"))
                self._stream.flush()

    def run(self) -> None:
        while not self._stop_event.wait(self._poll_s):
            self._pump()

    def stop(self) -> None:
        self._stop_event.set()
        self.join()
        self._pump()


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _kill_group(proc: subprocess.Popen[bytes] | subprocess.Popen[str], grace_s: float = 5.0) -> None:
    """End the process group we started for ``proc`` (vng and its qemu), and wait for it.

    SIGTERM first (QEMU exits cleanly on it), SIGKILL for whatever is left after ``grace_s``.
    """
    pgid = proc.pid  # start_new_session=True: the child leads its own group
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(pgid, sig)
        except ProcessLookupError:
            break
        deadline = time.monotonic() + grace_s
        while time.monotonic() < deadline:
            if proc.poll() is not None and not _group_alive(pgid):
                return
            time.sleep(0.05)
    proc.poll()


def ensure_native_vcan(channel: str = "vcan0") -> None:
    """Create (``modprobe vcan``, ``ip link add``) and bring up ``channel`` on a SocketCAN host.

    Raises
    ------
    VcanUnavailableError
        If the interface cannot be created or brought up (typically: not root).
    """
    state = interface_state(channel)
    steps: list[list[str]] = []
    if state == "missing":
        steps += [["modprobe", "vcan"], ["ip", "link", "add", "dev", channel, "type", "vcan"]]
    if state != "up":
        steps.append(["ip", "link", "set", "up", channel])
    for step in steps:
        try:
            proc = subprocess.run(step, capture_output=True, text=True, check=False)
        except FileNotFoundError as exc:
            raise VcanUnavailableError(
                f"native SocketCAN: `{step[0]}` not found while setting up {channel}; install kmod and iproute2"
            ) from exc
        if proc.returncode != 0 and step[0] != "modprobe":  # vcan may be built in
            raise VcanUnavailableError(
                f"native SocketCAN: `{shlex.join(step)}` failed: {_tail(proc.stderr or proc.stdout, 1)}; "
                f"run it as root (sudo) or create {channel} beforehand"
            )
    if not native_vcan_available(channel):
        raise VcanUnavailableError(f"native SocketCAN: {channel} still not usable after setting it up")


def _run_native(
    cmd: Sequence[str],
    *,
    channel: str,
    rwdir: Path,
    cwd: Path,
    timeout_s: float,
    extra_env: Mapping[str, str] | None,
    stream: TextIO | None,
) -> CompletedRun:
    started = time.monotonic()
    ensure_native_vcan(channel)
    env = dict(os.environ)
    env.update(extra_env or {})
    env.update(
        HIL_VCAN_RWDIR=str(rwdir), HIL_VCAN_CHANNEL=channel, HIL_VCAN_KERNEL=platform.release(), HIL_VCAN_GUEST="0"
    )
    chunks: list[str] = []
    proc = subprocess.Popen(
        list(cmd),
        cwd=cwd,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        errors="replace",
        start_new_session=True,
    )
    assert proc.stdout is not None

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            chunks.append(line)
            if stream is not None:
                stream.write(line)
                stream.flush()

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    try:
        returncode = proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired as exc:
        _kill_group(proc)
        reader.join(timeout=5.0)
        raise VcanRunTimeoutError(
            f"timed out after {timeout_s:g} s: killed `{shlex.join(cmd)}`",
            timeout_s=timeout_s,
            output="".join(chunks),
        ) from exc
    reader.join()
    return CompletedRun(
        returncode=returncode,
        output="".join(chunks),
        kernel=platform.release(),
        used_vm=False,
        channel=channel,
        boot_s=0.0,
        total_s=time.monotonic() - started,
    )


def niced(
    cmd: Sequence[str], nice: int, *, current: int | None = None, may_lower: bool | None = None
) -> tuple[list[str], str]:
    """``cmd`` run at niceness ``nice`` (through ``nice -n``, relative to ``current``, this process's by
    default) and a few words saying what it runs at; unchanged where ``nice`` is 0 or is lower than
    ``current`` without the privilege (``may_lower``, tried on a child when not given) or a ``nice``."""
    if not nice:
        return list(cmd), ""
    current = os.nice(0) if current is None else current
    nice_exe = shutil.which("nice")
    if nice_exe is None:
        return list(cmd), f", nice {current} (asked {nice}: no nice command)"
    if nice < current and not (_may_lower_niceness() if may_lower is None else may_lower):
        return list(cmd), f", nice {current} (asked {nice}: not permitted)"
    return [nice_exe, "-n", str(nice - current), *cmd], f", nice {nice}"


def _may_lower_niceness() -> bool:
    """Whether this process may lower a niceness (root or ``CAP_SYS_NICE``, or an ``RLIMIT_NICE``): tried on
    a throw-away child, so this process keeps its own."""
    try:
        probe = subprocess.run(
            [sys.executable, "-c", "import os; os.nice(-1)"], capture_output=True, timeout=30, check=False
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return probe.returncode == 0


def _run_vm(
    cmd: Sequence[str],
    *,
    channel: str,
    rwdirs: Sequence[Path],
    cwd: Path,
    timeout_s: float,
    pass_env: Sequence[str],
    extra_env: Mapping[str, str] | None,
    cpus: int,
    memory: str,
    stream: TextIO | None,
    status_stream: TextIO | None,
    keep_exchange: bool,
    nice: int = 0,
) -> CompletedRun:
    status = vm_status()
    if not status.ready or status.kernel is None or status.vng is None:
        raise VcanUnavailableError(
            f"no native SocketCAN ({socketcan_error()}) and the VM path is not ready "
            f"(missing: {', '.join(status.missing)}); fix: run `{sys.executable} -m hil.vcan setup` as root"
        )
    exchange_parent = cache_dir() / "exchange"
    exchange_parent.mkdir(parents=True, exist_ok=True)
    exchange = Path(tempfile.mkdtemp(prefix="run-", dir=exchange_parent))
    env = select_guest_env(os.environ, pass_env=pass_env, extra_env=extra_env, rwdir=rwdirs[0], channel=channel)
    (exchange / GUEST_ENV).write_text(render_env_file(env))
    script = exchange / GUEST_SCRIPT
    script.write_text(render_guest_script(cmd, exchange=exchange, cwd=cwd, channel=channel))
    vng_cmd = build_vng_command(
        status.vng, status.kernel.vmlinuz, script, rwdirs=[exchange, *rwdirs], cpus=cpus, memory=memory
    )
    # vng runs its helpers (virtme-run, ...) from PATH: put its own folder first.
    vng_env = dict(os.environ)
    vng_env["PATH"] = f"{status.vng.parent}{os.pathsep}{vng_env.get('PATH', '')}"

    def note(message: str) -> None:
        if status_stream is not None:
            print(f"hil vcan: {message}", file=status_stream, flush=True)

    vng_cmd, niceness = niced(vng_cmd, nice)
    note(
        f"booting VM (kernel {status.kernel.version}, software emulation, {cpus} CPUs, {memory}{niceness}); "
        f"rw: {', '.join(str(d) for d in rwdirs)}"
    )
    started = time.monotonic()
    follower = _FileFollower(exchange / GUEST_OUTPUT, stream)
    with (exchange / VNG_LOG).open("wb") as vng_log:
        proc = subprocess.Popen(
            vng_cmd,
            cwd=cwd,
            env=vng_env,
            stdin=subprocess.DEVNULL,
            stdout=vng_log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        follower.start()
        boot_s = 0.0
        deadline = started + timeout_s
        timed_out = False
        try:
            while proc.poll() is None:
                if not boot_s and (exchange / GUEST_KERNEL).exists():
                    boot_s = time.monotonic() - started
                    note(f"guest up after {boot_s:.1f} s; running {shlex.join(cmd)}")
                if time.monotonic() > deadline:
                    timed_out = True
                    break
                time.sleep(0.1)
        finally:
            # Also on Ctrl-C: vng sits in its own session and would not see the SIGINT.
            if proc.poll() is None or timed_out:
                _kill_group(proc)
            follower.stop()
    total_s = time.monotonic() - started
    result = read_guest_result(exchange)
    if timed_out:
        raise VcanRunTimeoutError(
            f"timed out after {timeout_s:g} s (VM killed; guest "
            f"{'had booted' if result.kernel else 'had not finished booting'}); "
            f"console log: {exchange / VNG_LOG}",
            timeout_s=timeout_s,
            output=result.output,
            console_log=exchange / VNG_LOG,
        )
    if result.returncode is None:
        reason = result.failure or "the guest never wrote an exit status (boot failure?)"
        detail = result.setup_log or _tail((exchange / VNG_LOG).read_text(errors="replace"))
        raise VcanUnavailableError(f"VM path: {reason}: {detail}; console log kept at {exchange / VNG_LOG}")
    note(f"VM done in {total_s:.1f} s (boot {boot_s:.1f} s); command exited {result.returncode}")
    if not keep_exchange:
        shutil.rmtree(exchange, ignore_errors=True)
    return CompletedRun(
        returncode=result.returncode,
        output=result.output,
        kernel=result.kernel,
        used_vm=True,
        channel=channel,
        boot_s=boot_s,
        total_s=total_s,
    )


def run_in_vcan(
    cmd: Sequence[str],
    *,
    rwdirs: Sequence[str | Path] = (),
    timeout_s: float = DEFAULT_TIMEOUT_S,
    env: Mapping[str, str] | None = None,
    pass_env: Sequence[str] = (),
    channel: str = "vcan0",
    cpus: int = DEFAULT_CPUS,
    memory: str = DEFAULT_MEMORY,
    force_vm: bool = False,
    cwd: str | Path | None = None,
    stream: TextIO | None = None,
    status_stream: TextIO | None = None,
    keep_exchange: bool = False,
    nice: int = 0,
) -> CompletedRun:
    """Run ``cmd`` where a real, up SocketCAN ``channel`` exists and return its outcome.

    Natively when this kernel has SocketCAN (``channel`` is created and brought up if
    needed), otherwise inside the virtme-ng VM.

    Parameters
    ----------
    cmd : sequence of str
        Command and arguments (no shell).
    rwdirs : sequence of path-like
        Folders the command may write to (the host root filesystem is read-only in
        the VM). Created if missing. The first is exported as ``HIL_VCAN_RWDIR``;
        default: the project's ``runs/``.
    timeout_s : float
        Wall-clock limit, VM boot included [s]; the VM (or command) is killed after it.
    env : mapping, optional
        Extra variables to set for the command.
    pass_env : sequence of str
        Further host variable names to forward into the VM (PATH, VIRTUAL_ENV, CI,
        PYTHONPATH, NUMBA_CPU_NAME, NUMBA_CACHE_DIR and HIL_* always are).
    channel : str
        Interface name, default ``"vcan0"``.
    cpus : int
        Guest CPUs.
    memory : str
        Guest memory, ``vng --memory`` syntax (``"1G"``).
    force_vm : bool
        Use the VM even when the host has SocketCAN.
    cwd : path-like, optional
        Working directory for the command; default the current one.
    stream : TextIO, optional
        Receives the command's output while it runs (``None``: only returned).
    status_stream : TextIO, optional
        Receives the runner's own progress lines (boot, timings).
    keep_exchange : bool
        Keep the VM exchange folder (script, env, logs) even on success.
    nice : int
        The VM's niceness on the host (``nice -n``, inherited by every QEMU thread; 0: unchanged). A
        negative value gives the guest's CPUs precedence over the host's batch jobs, as the rig's own
        loops get ``SCHED_FIFO``; without the privilege to lower it the VM runs at the caller's.

    Returns
    -------
    CompletedRun

    Raises
    ------
    VcanUnavailableError
        No path can give a real ``channel`` (what was tried and how to fix it).
    VcanRunTimeoutError
        The run exceeded ``timeout_s``.
    ValueError
        Empty command or bad arguments.
    """
    if not cmd:
        raise ValueError("no command given: put it after `--`")
    if timeout_s <= 0:
        raise ValueError(f"timeout must be > 0 s, got {timeout_s:g}")
    workdir = Path(cwd).resolve() if cwd is not None else Path.cwd()
    rw = [Path(d).resolve() for d in rwdirs] or [default_rwdir(workdir)]
    for folder in rw:
        folder.mkdir(parents=True, exist_ok=True)
    if not force_vm and socketcan_error() is None:
        return _run_native(
            cmd, channel=channel, rwdir=rw[0], cwd=workdir, timeout_s=timeout_s, extra_env=env, stream=stream
        )
    return _run_vm(
        cmd,
        channel=channel,
        rwdirs=rw,
        cwd=workdir,
        timeout_s=timeout_s,
        pass_env=pass_env,
        extra_env=env,
        cpus=cpus,
        memory=memory,
        stream=stream,
        status_stream=status_stream,
        keep_exchange=keep_exchange,
        nice=nice,
    )
