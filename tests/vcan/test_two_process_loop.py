"""The rig on a real SocketCAN vcan0: controller and plant emulator as two OS processes.

Every test starts ``plant-emulator`` and ``hil controller`` as separate processes that
talk only over ``vcan0`` (python-can ``socketcan``), and prints the kernel, the interface
and both process ids so a reader of the log can see that the real path ran.

The processes are forked from this pytest process once it has imported the nodes' modules
(``hil.vcan.forked``, fixture ``preloaded`` in ``conftest.py``): in the software-emulated VM a
fresh interpreter took 30 to 100 s to import them, a fork takes milliseconds. Each node still
runs its command line's ``__main__`` in its own OS process with its own sockets and signals;
the interpreter's start-up itself is what the smoke test's peers (fresh interpreters) and the
host suite cover.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pytest

from hil.vcan.forked import ForkedProcess, fork_python

if TYPE_CHECKING:
    from hil.sim import SimResult

#: Python in the software-emulated VM is 5-25x slower than on the host (imports alone take tens of
#: seconds on a loaded machine): our own timeouts print the processes' output, pytest's is the backstop.
TIMEOUT_S = 600.0
pytestmark = [pytest.mark.vcan, pytest.mark.timeout(3 * TIMEOUT_S)]


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONDONTWRITEBYTECODE": "1", "PYTHONUNBUFFERED": "1"}


#: The realtime nodes' failure and fail-safe thresholds in the VM [s], the same time at every rate: on a
#: busy host a node there went 160 ms without a tick, so the controller fails a channel after 1 s without
#: feedback, the emulator damps after 0.3 s without commands (tested below to the period). Plausibility
#: fails a channel after 0.5 s of failed checks in a row: a loop missing periods in a loaded VM rings hard
#: enough for attachment forces and pressures of one sample to disagree by 170 kN and 0.6 mm (CI run of
#: 2026-12-14, 50 Hz, second controller of the kill test); the sensors were right, the loop was late.
VM_FAILED_AFTER_S = 1.0
VM_FAILSAFE_S = 0.3
VM_IMPLAUSIBLE_AFTER_S = 0.5
#: The lockstep runs' length [ticks of 1 ms]: the first half of the ``paper`` scenario, the step and the
#: force fight's transient. Each tick costs the emulated VM some 20 ms, and far more on a loaded host.
LOCKSTEP_TICKS = 250


@dataclass(frozen=True)
class RealtimeLoop:
    """One realtime configuration of the two nodes in the VM, as command-line arguments.

    Attributes
    ----------
    period_s : float
        Control period of both nodes [s].
    substep_s : float
        The emulator's plant substep [s] (a whole fraction of the period).
    law : str
        The controller's law.
    design : str
        The name of its design in ``tools/run_vcan_tier.py``'s ``TIER_DESIGNS``: made there for this
        law and period with a command latency of one period (the loop applies a command one period
        after its sample), so the controller asks for the same (``--set command_latency_s``).
    """

    period_s: float
    substep_s: float
    law: str
    design: str

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.period_s

    def periods(self, seconds: float) -> int:
        """``seconds`` as a whole number of periods (at least one)."""
        return max(1, round(seconds / self.period_s))

    def emulator_args(self) -> tuple[str, ...]:
        return (
            "--period",
            f"{self.period_s:g}",
            "--substep",
            f"{self.substep_s:g}",
            "--forever",
            "--failsafe-ticks",
            str(self.periods(VM_FAILSAFE_S)),
            # The realtime tests record the bus with a process of their own (candump); the node's log
            # writer thread would format every frame in Python beside the tick, on the VM's two emulated CPUs.
            "--log",
            "none",
            # Normal scheduling in the guest, as the tier ran before --fifo auto: its two CPUs are threads of
            # the host's emulator, and with both nodes under SCHED_FIFO a busy host's CI failed the kill test
            # (the emulator missed its commands, went to fail-safe, every channel failed, the controller ended).
            "--fifo",
            "off",
        )

    def controller_args(self) -> tuple[str, ...]:
        return (
            "--fifo",
            "off",
            "--period",
            f"{self.period_s:g}",
            "--law",
            self.law,
            "--scenario",
            "paper",
            "--spin-us",
            "0",
            "--startup-timeout",
            "120",
            "--failed-after",
            str(self.periods(VM_FAILED_AFTER_S)),
            "--implausible-after",
            str(self.periods(VM_IMPLAUSIBLE_AFTER_S)),
            "--set",
            f"command_latency_s={self.period_s:g}",
            "--log",
            "none",
        )


#: The tier's realtime loop: 50 Hz (20 ms is the longest period the coupled check accepts, for the
#: per-channel modal law ``none``), the emulator integrating in 5 ms substeps (about 1e-3 error on this
#: small step, docs/model.md): the kill test's loop.
VM_50HZ = RealtimeLoop(period_s=0.02, substep_s=0.005, law="none", design="none-50hz")
#: The ``paper`` law at 125 and 250 Hz with 1 ms plant substeps (accepted by the coupled check from 8 ms
#: down, with one period of command latency).
VM_125HZ = RealtimeLoop(period_s=0.008, substep_s=0.001, law="paper", design="paper-125hz")
VM_250HZ = RealtimeLoop(period_s=0.004, substep_s=0.001, law="paper", design="paper-250hz")
#: The realtime test's loop: law ``none`` at 50 Hz, the rate a busy host still leaves the VM. The ``paper``
#: law does not hold there yet: at 250 Hz it passed only while the host left the VM its CPUs (load under 2),
#: at 125 Hz once of twice on a host loaded to 4-5 (docs/vcan-runner.md, "The paper law in the realtime
#: test"): both nodes' guest ticks take most of the period (at 250 Hz controller compute + I/O 2.4-3.9 ms
#: p50, emulator compute 2.3-3.9 ms p50 of 4 ms; at 125 Hz the emulator's 4.8-7.1 ms of 8), so a host that
#: takes half of each emulated CPU makes them skip periods by the hundred and the loop diverges.
#: ``tests/vcan/bench_realtime.py`` measures the faster loops.
VM_REALTIME_TEST = VM_50HZ
VM_FAILSAFE_TICKS = VM_50HZ.periods(VM_FAILSAFE_S)
VM_REALTIME_EMULATOR = VM_50HZ.emulator_args()
VM_REALTIME_CONTROLLER = VM_50HZ.controller_args()


#: A process of a test: forked (the default) or a fresh interpreter; both have what the tests use.
Proc = ForkedProcess | subprocess.Popen[str]
_SPAWNED: list[Proc] = []

#: ``HIL_VCAN_FRESH_INTERPRETERS=1``: start every process as a fresh interpreter instead (minutes slower
#: in the VM; tells whether a failure has anything to do with the fork).
FRESH_INTERPRETERS = os.environ.get("HIL_VCAN_FRESH_INTERPRETERS") == "1"


def spawn(args: list[str]) -> Proc:
    """Start ``python ARGS`` as a process of the test (forked from the preloaded interpreter, stdout and
    stderr into one pipe); whatever still runs when the test ends is killed then."""
    proc: Proc
    if FRESH_INTERPRETERS:
        proc = subprocess.Popen(
            [sys.executable, *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
            env=_env(),
        )
    else:
        proc = fork_python(args, env=_env())
    _SPAWNED.append(proc)
    return proc


@pytest.fixture(autouse=True)
def _no_process_outlives_its_test(preloaded: dict[str, float]) -> Iterator[None]:
    """A failed test must not leave an emulator sending on vcan0 into the next test (seen: a realtime
    emulator left by a failed kill test made the next test's channels implausible)."""
    yield
    while _SPAWNED:
        proc = _SPAWNED.pop()
        if proc.poll() is None:
            args = proc.args if isinstance(proc.args, list) else [proc.args]
            print(f"[vcan tier] killing leftover process {proc.pid}: {' '.join(map(str, args[:4]))} ...")
            proc.kill()
            proc.communicate()


def emulator(channel: str, run_dir: Path, *args: str) -> Proc:
    cmd = [
        "-m",
        "plant_emulator",
        "-i",
        "socketcan",
        "-c",
        channel,
        "--run-dir",
        str(run_dir),
        "--rerun",
        "none",
        "--summary-json",
        str(run_dir / "plant-summary.json"),
        *args,
    ]
    return spawn(cmd)


def design_args(name: str) -> list[str]:
    """``--design FILE`` for the tier's design ``name`` when the host saved it before the boot
    (``tools/run_vcan_tier.py``, ``TIER_DESIGNS``: a design computed there instead of in the VM)."""
    folder = os.environ.get("HIL_VCAN_DESIGN_DIR")
    path = Path(folder, f"{name}.npz") if folder else None
    return ["--design", str(path)] if path is not None and path.is_file() else []


def controller(channel: str, run_dir: Path, *args: str, design: str) -> Proc:
    cmd = [
        "-m",
        "hil",
        "controller",
        "-i",
        "socketcan",
        "-c",
        channel,
        "--run-dir",
        str(run_dir),
        "--rerun",
        "none",
        "--summary-json",
        str(run_dir / "controller-summary.json"),
        *args,
        *design_args(design),
    ]
    return spawn(cmd)


def lockstep_controller(channel: str, run_dir: Path, *args: str) -> Proc:
    """``hil controller --lockstep`` on the ``paper`` scenario with law ``paper`` for ``LOCKSTEP_TICKS`` (the
    run :func:`offline_sim_on_the_wire` simulates), ``args`` added; it waits up to 120 s for the emulator."""
    duration = str(LOCKSTEP_TICKS * 0.001)
    lockstep = (
        "--lockstep",
        "--scenario",
        "paper",
        "--law",
        "paper",
        "--duration",
        duration,
        "--startup-timeout",
        "120",
        # Lockstep waits, it never races: a loaded host stalls the emulated VM for seconds (a CI run
        # stopped at tick 263 on the default 2 s). The emulators here exit after 30 s idle.
        "--lockstep-timeout",
        "20",
    )
    return controller(channel, run_dir, *lockstep, *args, design="paper-lockstep")


def announce(channel: str, **pids: int) -> None:
    kernel = os.environ.get("HIL_VCAN_KERNEL") or os.uname().release
    print(
        f"[vcan tier] kernel {kernel}, interface socketcan/{channel}, "
        + ", ".join(f"{name} pid {pid}" for name, pid in pids.items())
    )


def finish(proc: Proc, name: str, timeout: float = TIMEOUT_S) -> str:
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        raise AssertionError(f"{name} did not finish within {timeout:g} s:\n{out or ''}{err or ''}") from None
    out = f"{out or ''}{err or ''}"  # a recorder writing its log on stdout gives its stderr only
    print(f"----- {name} (exit {proc.returncode}) -----\n{out}")
    return out


def read_csv(path: Path) -> dict[str, np.ndarray]:
    """The run's truth: the CSV the emulator wrote at its end, or the journal of one killed or still running
    (every whole row: ``plant_emulator.truth.read_truth``, the one reader of truth files)."""
    from plant_emulator.truth import read_truth

    return read_truth(path)


def offline_sim_on_the_wire(duration_s: float | None = None, *, fd: bool = False) -> SimResult:
    """``hil sim`` of the ``paper`` scenario with law ``paper``, the codec's quantisation applied in process
    and the emulator's default command latency: what a lockstep run over the bus must equal.

    ``fd``: the quantisation of the CAN FD frame layout (``hil sim --wire --fd``: the positions at 0.1 um),
    what a run of the nodes with ``--fd`` must equal.

    ``duration_s``: the run's first seconds only (default ``LOCKSTEP_TICKS`` periods). The design is the one
    the tier saved for the controller (``design_args``) when there is one: designing again cost the VM tens
    of seconds.
    """
    from hil.control.registry import design_law, saved_law, settings_for_law
    from hil.reference import from_command
    from hil.scenario import load_scenario
    from hil.sim import run_closed_loop
    from hil.wire.inprocess import WireImage
    from plant_emulator.latency import default_latency_substeps
    from plant_emulator.model import Plant
    from plant_emulator.sensors import SensorModel

    sc = load_scenario("paper")
    if duration_s is None:
        duration_s = LOCKSTEP_TICKS * sc.control_period_s
    wire = WireImage(fd=fd)
    settings = settings_for_law("paper")
    saved = design_args("paper-lockstep")
    law = (
        saved_law(Path(saved[1]), "paper", sc.params, sc.control_period_s, settings)
        if saved
        else design_law("paper", sc.params, sc.control_period_s, settings)
    ).law
    sim = run_closed_loop(
        Plant(sc.params, faults=sc.faults),
        law,
        from_command(sc.command, duration_s),
        duration_s=duration_s,
        control_period_s=sc.control_period_s,
        measure=SensorModel(sc.params, sc.sensors, sc.seed, faults=sc.faults).measure,
        measurement_filter=wire.measurement,
        command_filter=wire.command,
        command_latency_substeps=default_latency_substeps(),
    )
    return sim


def test_lockstep_over_vcan_equals_the_offline_sim_with_quantisation(vcan_channel: str, tmp_path: Path) -> None:

    emu = emulator(vcan_channel, tmp_path, "--lockstep", "--idle-exit", "30")  # the default command latency
    ctrl = lockstep_controller(vcan_channel, tmp_path)
    announce(vcan_channel, emulator=emu.pid, controller=ctrl.pid)
    # The offline sim while the two nodes run (this process would only wait for them; the VM has two CPUs).
    sim = offline_sim_on_the_wire()
    finish(ctrl, "controller")
    emu.send_signal(signal.SIGTERM)
    finish(emu, "emulator")
    assert ctrl.returncode == 0
    summary = json.loads((tmp_path / "controller-summary.json").read_text())
    assert summary["ticks"] == LOCKSTEP_TICKS and summary["frames"]["bad_crc"] == 0

    truth = read_csv(tmp_path / "truth.csv")
    n = len(truth["t"])
    assert n == LOCKSTEP_TICKS
    np.testing.assert_allclose(truth["theta"], sim.theta[:n], rtol=0, atol=1e-12)
    for i in range(3):
        np.testing.assert_allclose(truth[f"F{i + 1}"], sim.force[:n, i], rtol=0, atol=1e-6)
        np.testing.assert_allclose(truth[f"i{i + 1}"], sim.current[:n, i], rtol=0, atol=1e-12)
    print(
        f"[vcan tier] lockstep: {n} ticks equal to hil sim with the codec's quantisation "
        f"(max |d theta| {np.abs(truth['theta'] - sim.theta[:n]).max():.2e} rad)"
    )


class TruthTail:
    """The emulator's truth as it grows (its journal while it runs), read from the row the last look ended
    at: reading the whole file every half second, as the waits once did, kept one of the VM's two CPUs
    from the nodes."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.rows = 0  # whole rows read so far
        self.commanded = 0  # of them, rows with channel 1 out of fail-safe
        self.last: dict[str, float] = {}

    def update(self) -> None:
        try:
            new = read_csv(self.path) if self.rows == 0 else _read_from(self.path, self.rows)
        except FileNotFoundError:  # the emulator has not opened it yet
            return
        n = len(new["tick"])
        if n:
            self.rows += n
            self.commanded += int(np.count_nonzero(new["fail_safe1"] == 0.0))
            self.last = {name: float(values[-1]) for name, values in new.items()}


def _read_from(path: Path, first_row: int) -> dict[str, np.ndarray]:
    from plant_emulator.truth import read_truth

    return read_truth(path, first_row=first_row)


def wait_commanded(path: Path, rows: int, *procs: Proc) -> None:
    """Wait until the emulator has run ``rows`` periods on valid commands (out of its start-up fail-safe):
    in the VM a controller takes tens of seconds to start, while the emulator writes rows from its start."""
    deadline = time.monotonic() + TIMEOUT_S
    tail = TruthTail(path)
    while True:
        for p in procs:
            assert p.poll() is None, f"process {p.args!r} exited early:\n{p.communicate()[0]}"
        tail.update()
        if tail.commanded >= rows:
            return
        assert time.monotonic() < deadline, f"{path}: the emulator never ran {rows} periods on commands"
        time.sleep(0.5)


def bus_recorder(channel: str, log_path: Path, kind: str | None = None) -> tuple[Proc, str]:
    """Record every frame on ``channel`` into the candump log ``log_path`` (what ``can.LogReader`` reads).

    ``kind`` ``"candump"``: can-utils' ``candump -L`` (C; ``hil vcan setup`` installs can-utils), the
    recorder users know, which costs the VM's two emulated CPUs next to nothing; ``"can.logger"``:
    python-can's ``python -m can.logger``, forked from this interpreter, which formats every frame in
    Python beside both nodes. Default: candump where it is installed, else can.logger, said in one line.
    Either stops on SIGINT. Returns the process and the recorder's name.
    """
    if kind is None:
        kind = "candump" if shutil.which("candump") else "can.logger"
        if kind != "candump":
            print("[vcan tier] candump not found (apt package can-utils, `make vcan-setup` installs it): recording")
            print("[vcan tier] the bus with python -m can.logger, which costs the nodes' CPUs far more")
    if kind == "candump":
        exe = shutil.which("candump")
        assert exe is not None, "candump asked for, not installed (apt package can-utils)"
        with log_path.open("w") as out:
            proc: Proc = subprocess.Popen(
                [exe, "-L", channel], stdout=out, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True
            )
        _SPAWNED.append(proc)
    elif kind == "can.logger":
        proc = spawn(["-m", "can.logger", "-i", "socketcan", "-c", channel, "-f", str(log_path)])
    else:
        raise ValueError(f"unknown bus recorder {kind!r} (candump, can.logger)")
    return proc, kind


#: The realtime runs' reference: a step of this size [rad] ...
STEP_RAD = 0.05
#: ... at this time of the controller's run [s], which lasts ``REALTIME_DURATION_S``.
STEP_AT_S = 2.0
REALTIME_DURATION_S = 6.0


@dataclass
class RealtimeRun:
    """What a realtime run of the two nodes left: exit statuses, both summaries, the truth, the bus log."""

    loop: RealtimeLoop
    recorder: str
    controller_exit: int
    emulator_exit: int
    controller: dict[str, Any]
    emulator: dict[str, Any]
    truth: dict[str, np.ndarray]
    log_path: Path

    @property
    def expected_ticks(self) -> int:
        """The controller's periods in its run."""
        return self.loop.periods(REALTIME_DURATION_S)

    def report(self) -> str:
        """Both nodes' timing in one block (printed, never asserted: rates belong to benchmarks)."""

        def span(h: dict[str, float]) -> str:
            return f"p50 {h['p50'] / 1e3:.2f} / p99 {h['p99'] / 1e3:.2f} ms"

        lines = [
            f"[vcan tier] realtime {self.loop.rate_hz:g} Hz, law {self.loop.law}, bus recorded by {self.recorder}:"
        ]
        for name, summary in (("controller", self.controller), ("emulator", self.emulator)):
            t = summary["timing"]
            extra = (
                f", replayed {summary['replayed_ticks']}, held {summary['held_ticks']}" if name == "emulator" else ""
            )
            lines.append(
                f"[vcan tier]   {name:<10} ticks {t['ticks']}, skipped {t['skipped_ticks']}, overruns {t['overruns']} "
                f"({t['overrun_pct']:.1f} %){extra}; compute {span(t['compute_us'])}, I/O {span(t['io_us'])}, "
                f"wake lateness {span(t['wake_lateness_us'])}"
            )
        return "\n".join(lines)


def filesystem_of(path: Path) -> str:
    """The type and mount point of the filesystem ``path`` is on (``/proc/mounts``' longest prefix), and for
    an overlay where its writes go: in the VM the rw folders are 9p (every write a round trip to the host),
    the guest's ``/tmp`` an overlay whose upper layer is guest-local."""
    try:
        mounts = [line.split() for line in Path("/proc/mounts").read_text().splitlines()]
    except OSError:
        return "unknown"

    def mount_of(p: str) -> list[str]:
        best = ["?", "", "?", ""]
        for fields in mounts:
            if len(fields) < 4:
                continue
            point = fields[1].replace("\\040", " ")
            if (p == point or p.startswith(point.rstrip("/") + "/")) and len(point) >= len(best[1]):
                best = fields
        return best

    fields = mount_of(str(path.resolve()))
    where = f"{fields[2]} on {fields[1]}"
    upper = [o.split("=", 1)[1] for o in fields[3].split(",") if o.startswith("upperdir=")]
    if fields[2] == "overlay" and upper:
        below = mount_of(upper[0])
        where += f", writes to {upper[0]} ({below[2]} on {below[1]})"
    return where


def pinned(cpu: int) -> tuple[str, ...]:
    """``--cpu CPU`` where this machine has that many CPUs (the VM has two: one node on each, so neither
    waits for the other's tick on a shared CPU; candump and pytest, nearly idle, float), else nothing."""
    return ("--cpu", str(cpu)) if len(os.sched_getaffinity(0)) > max(cpu, 1) else ()


def run_realtime(
    channel: str, run_dir: Path, loop: RealtimeLoop, *, recorder: str | None = None, truth: bool = True
) -> RealtimeRun:
    """Run ``loop`` in realtime for ``REALTIME_DURATION_S`` on a ``STEP_RAD`` step, the bus recorded by
    ``recorder`` (:func:`bus_recorder`); the controller ends by itself, then the emulator and the recorder
    are stopped as a user would (SIGTERM, SIGINT). ``truth`` False: the emulator writes no truth CSV
    (``--no-truth``, to measure what its row costs a tick; the run's ``truth`` is then empty)."""
    log_path = run_dir / "bus.log"
    logger, kind = bus_recorder(channel, log_path, recorder)
    emu = emulator(channel, run_dir, *loop.emulator_args(), *pinned(1), *(() if truth else ("--no-truth",)))
    ctrl = controller(
        channel,
        run_dir,
        *loop.controller_args(),
        *pinned(0),
        "--duration",
        f"{REALTIME_DURATION_S:g}",
        "--reference",
        f"step:amplitude_rad={STEP_RAD:g},start_s={STEP_AT_S:g}",
        design=loop.design,
    )
    announce(channel, emulator=emu.pid, controller=ctrl.pid, recorder=logger.pid)
    print(f"[vcan tier] run files in {run_dir} ({filesystem_of(run_dir)})")
    finish(ctrl, "controller")
    emu.send_signal(signal.SIGTERM)
    finish(emu, "emulator")
    logger.send_signal(signal.SIGINT)
    finish(logger, kind, 120)
    assert ctrl.returncode is not None and emu.returncode is not None
    run = RealtimeRun(
        loop=loop,
        recorder=kind,
        controller_exit=ctrl.returncode,
        emulator_exit=emu.returncode,
        controller=json.loads((run_dir / "controller-summary.json").read_text()),
        emulator=json.loads((run_dir / "plant-summary.json").read_text()),
        truth=read_csv(run_dir / "truth.csv") if truth else {},
        log_path=log_path,
    )
    print(run.report())
    return run


def logged_forces(log_path: Path) -> np.ndarray:
    """The forces [N] of every accepted ``FbForce`` frame of a candump log, one row a frame."""
    import can

    from hil.wire.codec import FrameCodec

    codec = FrameCodec()
    forces = []
    with can.LogReader(str(log_path)) as reader:
        for msg in reader:
            result = codec.decode_message(msg)
            if result.name == "FbForce" and result.status.accepted and result.values is not None:
                forces.append([result.values[f"Force{n}"] for n in (1, 2, 3)])
    return np.array(forces).reshape(-1, 3)


def print_bare_loop_floor(periods_s: tuple[float, ...] = (0.02, 0.004, 0.001)) -> None:
    """Where the VM's limit is, in the same run: a loop on the rig's clock and deadlines that does no work
    (``hil bench loop``'s floor) for 1 s at each period. Printed, not asserted: rates belong to benchmarks;
    this says how much of the period the emulated CPU leaves to a tick."""
    from hil.cli.bench import bare_loop

    for period_s in periods_s:
        floor = bare_loop(period_s, 1.0, spin_s=0.0)
        print(
            f"[vcan tier] bare-loop floor at {1 / period_s:g} Hz: {floor.ticks} ticks, {floor.overruns} overruns, "
            f"wake lateness p50 {floor.lateness.percentile_s(50) * 1e6:.0f} us, "
            f"p99 {floor.lateness.percentile_s(99) * 1e6:.0f} us"
        )


#: How close the rudder must stay to the step in the last second the emulator ran on commands [rad]:
#: every law settles within 1 % of a 0.05 rad step without overshoot in about 0.19 s at 1 kHz
#: (docs/controller.md, section 7); ``paper`` at 8 ms and 4 ms with one period of command latency in
#: 0.15 and 0.17 s, overshoot 0.02 % and 0.002 % (``hil sim --period 0.008 --set command_latency_s=0.008
#: --command-latency 79 --wire``, docs/vcan-runner.md); and that second begins some 3 s after the step.
#: 5 % (the bound this test has always had) leaves room for what the VM adds and the law does not:
#: 5 ms plant substeps at 50 Hz, and periods a stall made the controller skip, passing on the held
#: command. A loop that diverged is off by tenths of a radian (seen at 125 and 250 Hz on a loaded host:
#: 0.1-2 rad).
FOLLOWS_STEP_RAD = 0.05 * STEP_RAD


def test_realtime_loop_with_a_logger(vcan_channel: str, tmp_path: Path) -> None:
    """Realtime in the software-emulated VM (``VM_REALTIME_TEST``: law ``none`` at 50 Hz, 5 ms plant
    substeps, the nodes on the VM's two CPUs, one each; the laws are compared elsewhere): the loop closes
    and follows the step, every period is accounted for, both nodes end cleanly, and a third process
    (candump) records the bus to a log that decodes back to the forces the emulator sent. The nodes get
    the VM's slowness as configuration (a channel failed after 1 s without feedback, fail-safe after
    0.3 s), not as special cases in the code. Timing is printed (never asserted), with the VM's bare-loop
    floor."""
    run = run_realtime(vcan_channel, tmp_path, VM_REALTIME_TEST)
    print_bare_loop_floor()  # before the assertions: where the limit is, whatever they find
    ctrl, emu, truth = run.controller, run.emulator, run.truth

    assert run.controller_exit == 0, ctrl["stop_reason"]
    assert run.emulator_exit == 0, emu["stop_reason"]
    assert ctrl["ticks"] + ctrl["timing"]["skipped_ticks"] == run.expected_ticks, "every period run or counted"
    # A channel may fail in a loaded VM, as configured (a stall of 1 s is a missing actuator): said, not failed.
    failed = [e for e in ctrl["health_events"] if e["to"] == "FAILED"]
    print(f"[vcan tier] channels failed during the run: {failed or 'none'}")
    assert emu["frames"]["bad_crc"] == 0 and ctrl["frames"]["bad_crc"] == 0
    # The last second the emulator ran on commands (after the controller's end it damps, as it should).
    commanded = np.all([truth[f"fail_safe{n}"] == 0.0 for n in (1, 2, 3)], axis=0)
    t = truth["t"][commanded]
    assert t.size and t[-1] - t[0] > REALTIME_DURATION_S - STEP_AT_S, "the emulator ran on commands throughout"
    error = np.abs(truth["theta"][commanded][t >= t[-1] - 1.0] - STEP_RAD)
    print(f"[vcan tier] the rudder's last second: |theta - {STEP_RAD:g}| max {error.max():.2e} rad")
    assert error.max() < FOLLOWS_STEP_RAD, "the rudder follows the 0.05 rad step"

    # The candump log decodes back into the forces the emulator sent (quantised to 10 N).
    forces = logged_forces(run.log_path)
    assert len(forces) > 100
    sent = np.column_stack([truth["F1"], truth["F2"], truth["F3"]])
    for row in forces[:: max(1, len(forces) // 50)]:
        assert np.any(np.all(np.abs(sent - row) <= 5.0 + 1e-6, axis=1)), f"logged forces {row} never sent"
    print(f"[vcan tier] {run.recorder} log: {len(forces)} FbForce frames decoded back to the emulator's forces")


def test_foreign_frames_are_rejected_by_both_nodes_and_the_loop_keeps_running(
    vcan_channel: str, tmp_path: Path
) -> None:
    """A third process floods the bus with bad CRCs, replayed frames, unknown IDs and wrong lengths;
    both nodes reject and count them and the (lockstep) loop runs to the end.

    E2E Profile 1 detects faults, it is no security layer: with a 4-bit alive counter about one
    replay in 15 carries the expected counter and passes (and the next genuine frame is then
    refused as a wrong sequence). So under this flood the rudder is slowed, not stopped."""
    intruder_script = tmp_path / "intruder.py"
    intruder_script.write_text(INTRUDER)
    emu = emulator(vcan_channel, tmp_path, "--lockstep", "--idle-exit", "30")
    intruder = spawn([str(intruder_script), vcan_channel])
    ctrl = lockstep_controller(vcan_channel, tmp_path)
    announce(vcan_channel, emulator=emu.pid, controller=ctrl.pid, intruder=intruder.pid)
    finish(ctrl, "controller")
    intruder.send_signal(signal.SIGTERM)
    finish(intruder, "intruder", 120)
    emu.send_signal(signal.SIGTERM)
    finish(emu, "emulator")
    ctrl_summary = json.loads((tmp_path / "controller-summary.json").read_text())
    emu_summary = json.loads((tmp_path / "plant-summary.json").read_text())
    assert ctrl_summary["ticks"] == LOCKSTEP_TICKS, "the loop kept running"
    for who, frames in (("controller", ctrl_summary["frames"]), ("emulator", emu_summary["frames"])):
        rejected: dict[str, Any] = {k: v for k, v in frames.items() if k not in ("ok", "skipped") and v}
        print(f"[vcan tier] {who} rejected: {rejected}")
        assert frames["bad_crc"] > 0 and frames["unknown_id"] > 0 and frames["bad_length"] > 0
    assert ctrl_summary["frames"]["repeated"] + ctrl_summary["frames"]["wrong_sequence"] > 0
    truth = read_csv(tmp_path / "truth.csv")
    assert len(truth["theta"]) == LOCKSTEP_TICKS and np.all(np.isfinite(truth["theta"]))
    assert 0.005 < truth["theta"][-1] < 0.055, "still moving to the 0.05 rad command"
    print(
        f"[vcan tier] under the flood the rudder reached {truth['theta'][-1]:.4f} rad of 0.05 rad "
        f"in {LOCKSTEP_TICKS} ticks"
    )


INTRUDER = """
import signal, sys, time
import can
from hil.wire.codec import FrameCodec

stop = False
def handler(*_):
    global stop
    stop = True
signal.signal(signal.SIGTERM, handler)
bus = can.Bus(interface="socketcan", channel=sys.argv[1])
codec = FrameCodec()
replay_fb = codec.encode("FbForce", {"Force1": 0, "Force2": 0, "Force3": 0,
                                     "FailSafe1": 0, "FailSafe2": 0, "FailSafe3": 0})
replay_cmd = codec.encode("CmdCurrent", {"ValveCurrent1": 0, "ValveCurrent2": 0, "ValveCurrent3": 0})
sent = 0
while not stop:
    bad = bytearray(replay_fb); bad[4] ^= 0x5A
    badc = bytearray(replay_cmd); badc[5] ^= 0x33
    for msg in (
        can.Message(arbitration_id=0x110, data=bytes(bad), is_extended_id=False),
        can.Message(arbitration_id=0x100, data=bytes(badc), is_extended_id=False),
        can.Message(arbitration_id=0x110, data=replay_fb, is_extended_id=False),
        can.Message(arbitration_id=0x100, data=replay_cmd, is_extended_id=False),
        can.Message(arbitration_id=0x3AB, data=b"flooding", is_extended_id=False),
        can.Message(arbitration_id=0x111, data=b"\\x00\\x01", is_extended_id=False),
        can.Message(arbitration_id=0x100, data=b"\\x00\\x01\\x02", is_extended_id=False),
    ):
        try:
            bus.send(msg, timeout=0.01)
            sent += 1
        except can.CanError:
            pass
    time.sleep(0.025)  # ~280 bad frames/s: more than the rig's own traffic at 50 Hz, within what the VM can read
print(f"intruder sent {sent} frames")
bus.shutdown()
"""
