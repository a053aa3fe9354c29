"""``hil run``: the closed loop — controller and plant emulator — with its dashboard.

Where the host has a SocketCAN ``vcan0`` the two nodes run as two OS processes on it
(``-i socketcan -c vcan0``), each pinned to a CPU of its own when there are two (:class:`CorePlan`), their
telemetry publishers off those CPUs or at nice 19 (:func:`move_helpers`), and both nodes' timing is printed side by side
at the end; elsewhere both run in this process over python-can's
in-process ``virtual`` bus, co-scheduled on one clock (see :mod:`hil.runtime.together`).
Both log into one Rerun recording (shared recording id).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.cli.common import (
    RigSetup,
    SetupError,
    add_run_dir_argument,
    add_scenario_arguments,
    fail,
    install_stop_handlers,
    make_run_dir,
    resolve,
    write_json,
)
from hil.cli.controller import CONTROLLER_LOG_NAME, add_controller_arguments, controller_config, summary_dict
from hil.node_cli import add_log_argument, bus_log_path, close_bus_log, open_bus_log
from hil.rig.hygiene import hygiene_argv
from hil.telemetry.sinks import add_rerun_argument, new_recording_id
from hil.vcan import native_vcan_available


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("run", help="run the closed loop (controller + plant emulator) with its dashboard")
    add_scenario_arguments(parser)
    add_run_dir_argument(parser)
    parser.add_argument(
        "--transport",
        choices=("auto", "virtual", "vcan"),
        default="auto",
        help="auto: two processes on vcan0 when the host has it, else the in-process bus",
    )
    parser.add_argument("--channel", default="vcan0", help="SocketCAN channel for --transport vcan (default vcan0)")
    parser.add_argument(
        "--fiu",
        metavar="FILE",
        default=None,
        help="bus faults from this fault file (or a packaged name, e.g. catalogue) through a gateway between the "
        "two nodes (in-process transport; on SocketCAN run `hil fiu`); docs/fiu.md",
    )
    parser.add_argument(
        "--viewer",
        choices=("auto", "yes", "no"),
        default="auto",
        help="open the Rerun viewer at the end (auto: when a display exists)",
    )
    add_controller_arguments(parser)
    from plant_emulator.latency import add_command_latency_argument

    add_command_latency_argument(
        parser, what="--lockstep only, given to the emulator (realtime applies each command on arrival and measures)"
    )
    add_log_argument(parser, CONTROLLER_LOG_NAME)
    parser.add_argument(
        "--fd",
        action="store_true",
        help="both nodes send the DBC's CAN FD frame layout (docs/protocol.md; vcan0: the VM's vcan0 takes it, mtu 72)",
    )
    add_rerun_argument(parser)
    parser.set_defaults(func=run)


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _finish(args: argparse.Namespace, run_dir: Path) -> None:
    recordings = sorted(str(p) for p in run_dir.glob("*.rrd"))
    want_viewer = args.viewer == "yes" or (args.viewer == "auto" and has_display())
    rerun = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    if recordings and want_viewer and Path(rerun).exists():
        print("opening the dashboard: " + " ".join(["rerun", *recordings]))
        subprocess.Popen([rerun, "--memory-limit", "25%", *recordings])
    elif recordings:
        print("dashboard recording: " + ", ".join(recordings))
        print("open it with: " + " ".join([rerun if Path(rerun).exists() else "rerun", *recordings]))


def run(args: argparse.Namespace) -> int:
    try:
        setup = resolve(args)
    except SetupError as exc:
        return fail("hil run", exc)
    transport = args.transport
    if transport == "auto":
        transport = "vcan" if native_vcan_available(args.channel) else "virtual"
        if transport == "virtual":
            print(
                f"hil run: no SocketCAN {args.channel} on this host: running both nodes in this process over "
                "the in-process bus. For two processes on a real vcan0: `sudo modprobe vcan && sudo ip link add "
                f"dev {args.channel} type vcan && sudo ip link set up {args.channel}` (or `hil vcan run -- hil run`)",
                flush=True,
            )
    if args.fiu is not None and transport == "vcan":
        print(
            "hil run: --fiu runs on the in-process transport (--transport virtual); on SocketCAN start "
            "`hil fiu` between two interfaces (docs/fiu.md)",
            file=sys.stderr,
        )
        return 2
    run_dir = make_run_dir(args, setup.scenario.name)
    if args.recording_id is None:
        args.recording_id = new_recording_id()
    if transport == "vcan":
        code = _run_two_processes(args, setup.scenario.name, run_dir)
    else:
        code = _run_in_process(args, setup, run_dir)
    _finish(args, run_dir)
    return code


def _forwarded(args: argparse.Namespace) -> list[str]:
    out = ["--scenario", str(args.scenario), "--recording-id", args.recording_id]
    for flag, value in (
        ("--duration", args.duration),
        ("--seed", args.seed),
        ("--reference", args.reference),
        ("--period", args.period),
    ):
        if value is not None:
            out += [flag, str(value)]
    if args.lockstep:
        out.append("--lockstep")
    if getattr(args, "fd", False):
        out.append("--fd")
    return out + hygiene_argv(args)  # each node's process applies them to its own loop


def _child_rerun_spec(spec: Any) -> str:
    """The ``--rerun`` spec each node process gets: the same live sinks; each saves its own default file.

    Explicit ``save:PATH`` files are not forwarded (two processes cannot write one file).
    """
    if spec.disabled:
        return "none"
    items = ["save"]
    if spec.spawn:
        items.append(f"spawn:{spec.spawn_memory_limit}")
    items += [f"connect:{url}" for url in spec.connect_urls]
    if spec.serve:
        items.append(f"serve:{spec.serve_web_port}")
    return ",".join(items)


# ---------------------------------------------------------------------- cores of the two-process run
@dataclass(frozen=True)
class CorePlan:
    """Which CPUs the two node processes and everything else of the run (telemetry publishers) get.

    ``controller`` / ``emulator``: one CPU each, or None (not pinned: fewer than two CPUs); ``others``:
    the CPUs left for the publishers (empty when the nodes take them all: the publishers then run
    anywhere at nice 19, the smallest share a node's CPU can give; not ``SCHED_IDLE``, which on a
    loaded host can starve a publisher whose pipe a node writes to).
    """

    controller: int | None
    emulator: int | None
    others: frozenset[int]

    @classmethod
    def for_cpus(cls, cpus: Iterable[int]) -> CorePlan:
        """The plan for the CPUs this process may use: the nodes on the two lowest, publishers on the rest."""
        ordered = sorted(set(cpus))
        if len(ordered) < 2:
            return cls(None, None, frozenset(ordered))
        return cls(ordered[0], ordered[1], frozenset(ordered[2:]))

    def node_preexec(self, cpu: int | None) -> Callable[[], None] | None:
        """A ``preexec_fn`` that pins the node process (before it starts any thread) to ``cpu``."""
        if cpu is None:
            return None
        return lambda: os.sched_setaffinity(0, {cpu})


HELPER_NICE = 19
"""Nice value of the publishers' threads when they share the nodes' CPUs."""


@dataclass
class PinReport:
    """What :func:`move_helpers` did: thread ids moved off the nodes' CPUs, and what the OS refused."""

    moved: set[int] = field(default_factory=set)
    refused: dict[int, str] = field(default_factory=dict)


def _threads(pid: int) -> list[int]:
    try:
        return [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:  # gone
        return []


def _descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (children, their children...), from /proc (no psutil needed in a node)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat", "rb") as f:
                stat = f.read()
        except OSError:
            continue
        ppid = int(stat[stat.rindex(b")") + 2 :].split()[1])  # the name in parentheses may hold spaces
        children.setdefault(ppid, []).append(int(entry))
    out, todo = [], list(children.get(pid, []))
    while todo:
        child = todo.pop()
        out.append(child)
        todo.extend(children.get(child, []))
    return out


def move_helpers(node_pids: Iterable[int], plan: CorePlan, report: PinReport | None = None) -> PinReport:
    """Move every thread of the node processes' descendants (the telemetry publishers) off the nodes' path.

    Each such thread gets the CPUs ``plan.others`` when there are any, else every CPU of this process's
    affinity at nice 19 (:data:`HELPER_NICE`). Threads already moved are
    left alone; a thread that is gone or refuses is noted, never an error (the run goes on).
    """
    report = report or PinReport()
    nodes = set(node_pids)
    everywhere = os.sched_getaffinity(0) | {c for c in (plan.controller, plan.emulator) if c is not None}
    for pid in [d for n in nodes for d in _descendants(n) if d not in nodes]:
        for tid in _threads(pid):
            if tid in report.moved:
                continue
            try:
                if plan.others:
                    os.sched_setaffinity(tid, plan.others)
                else:
                    os.sched_setaffinity(tid, everywhere)
                    os.setpriority(os.PRIO_PROCESS, tid, HELPER_NICE)  # per thread on Linux
                report.moved.add(tid)
            except OSError as exc:  # exited meanwhile, or not allowed
                report.refused[tid] = str(exc)
    return report


def _keep_moving_helpers(node_pids: list[int], plan: CorePlan, stop: threading.Event, report: PinReport) -> None:
    """:func:`move_helpers` every second until ``stop``: publishers start (and start threads) after the nodes."""
    while not stop.wait(1.0):
        move_helpers(node_pids, plan, report)


def side_by_side(controller: dict[str, Any], emulator: dict[str, Any], plan: CorePlan) -> str:
    """Both nodes' timing from their summary JSON (``timing`` as :meth:`LoopTiming.summary`), one column each."""
    rows = [("CPU", str(plan.controller), str(plan.emulator))]
    ct, et = controller.get("timing") or {}, emulator.get("timing") or {}
    for key in ("ticks", "overruns", "skipped_ticks", "overrun_pct"):
        rows.append((key, _cell(ct.get(key)), _cell(et.get(key))))
    for key in ("wake_lateness_us", "compute_us", "io_us"):
        for q in ("p50", "p99", "max"):
            rows.append((f"{key} {q}", _cell((ct.get(key) or {}).get(q)), _cell((et.get(key) or {}).get(q))))
    width = max(len(r[0]) for r in rows)
    lines = [f"  {'':<{width}}  {'controller':>12}  {'emulator':>12}"]
    lines += [f"  {a:<{width}}  {b:>12}  {c:>12}" for a, b, c in rows]
    return "\n".join(lines)


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.3g}"
    return str(value)


def _read_summary(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _run_two_processes(args: argparse.Namespace, name: str, run_dir: Path) -> int:
    bus = ["-i", "socketcan", "-c", args.channel]
    rerun_spec = ["--rerun", _child_rerun_spec(args.rerun)]
    emulator_cmd = [
        sys.executable,
        "-m",
        "plant_emulator",
        *bus,
        *_forwarded(args),
        "--run-dir",
        str(run_dir),
        "--summary-json",
        str(run_dir / "plant-summary.json"),
        *rerun_spec,
    ]
    if args.lockstep:
        emulator_cmd += ["--idle-exit", "3"]
        if args.command_latency is not None:
            emulator_cmd += ["--command-latency", str(args.command_latency)]
    else:
        emulator_cmd.append("--forever")
    controller_cmd = [
        sys.executable,
        "-m",
        "hil",
        "controller",
        *bus,
        *_forwarded(args),
        "--run-dir",
        str(run_dir),
        "--summary-json",
        str(run_dir / "controller-summary.json"),
        "--log",
        str(args.log if args.log is not None else run_dir / CONTROLLER_LOG_NAME),
        *rerun_spec,
    ]
    if args.law:
        controller_cmd += ["--law", args.law]
    for item in args.settings:
        controller_cmd += ["--set", item]
    if args.design is not None:
        controller_cmd += ["--design", str(args.design)]
    # Each node on a CPU of its own when there are two (set before it starts any thread, so all its
    # threads stay there); the telemetry publishers they start are moved off those CPUs as they appear.
    plan = CorePlan.for_cpus(os.sched_getaffinity(0))
    emulator = subprocess.Popen(emulator_cmd, preexec_fn=plan.node_preexec(plan.emulator))
    controller = subprocess.Popen(controller_cmd, preexec_fn=plan.node_preexec(plan.controller))
    pinning = (
        f"controller on CPU {plan.controller}, emulator on CPU {plan.emulator}, telemetry publishers "
        + (f"on CPUs {sorted(plan.others)}" if plan.others else f"at nice {HELPER_NICE}")
        if plan.controller is not None
        else "one CPU: nodes not pinned"
    )
    print(f"hil run: plant emulator pid {emulator.pid}, controller pid {controller.pid} on {args.channel}; {pinning}")
    stop, report = threading.Event(), PinReport()
    mover = threading.Thread(
        target=_keep_moving_helpers, args=([emulator.pid, controller.pid], plan, stop, report), daemon=True
    )
    mover.start()
    try:
        code = controller.wait()
    finally:
        stop.set()
        emulator.terminate()
        try:
            emulator.wait(10)
        except subprocess.TimeoutExpired:
            emulator.kill()
        controller.poll()
        if controller.returncode is None:
            controller.terminate()
    print(f"hil run: timing of both nodes ({len(report.moved)} publisher threads moved off their CPUs)")
    print(
        side_by_side(
            _read_summary(run_dir / "controller-summary.json"), _read_summary(run_dir / "plant-summary.json"), plan
        )
    )
    print(f"hil run: logs in {run_dir}")
    return code


def _run_in_process(args: argparse.Namespace, setup: RigSetup, run_dir: Path) -> int:
    from hil.cli.common import start_telemetry
    from hil.rig.hygiene import apply_realtime_options, release_gc
    from hil.runtime.controller_node import ControllerNode
    from hil.runtime.together import run_together
    from hil.wire.loopback import LoopbackBus
    from plant_emulator.cli import plant_and_sensors
    from plant_emulator.cli import summary_dict as plant_summary_dict
    from plant_emulator.node import EmulatorConfig, EmulatorNode
    from plant_emulator.truth import TruthWriter

    scenario = setup.scenario
    period = setup.control_period_s
    try:
        law = setup.designed_law(args.design).law
    except SetupError as exc:
        return fail("hil run", exc)
    try:
        bus_log = open_bus_log(bus_log_path(args, run_dir, CONTROLLER_LOG_NAME))
    except SetupError as exc:
        return fail("hil run", exc)
    channel = f"hil-run-{os.getpid()}"
    plan = None
    if args.fiu is not None:
        from hil.fiu.plan import FaultFileError, load_fault_plan

        try:
            plan = load_fault_plan(args.fiu)
        except FaultFileError as exc:
            return fail("hil run", exc)
    # Both publisher processes boot in parallel; start() waits until each is up.
    ctrl_buf, ctrl_pub = start_telemetry(args, "controller", run_dir, "controller.rrd", start=False)
    fiu = None
    if plan is None:
        # The rig's in-process bus: python-can's interface, without python-can virtual's copy of every frame.
        ctrl_bus, emu_bus = LoopbackBus(channel), LoopbackBus(channel)
    else:
        from hil.fiu.gateway import FaultEventLog, InProcessFiu, event_queue_sink
        from hil.fiu.injector import FaultInjector

        # The nodes on two channels, the fault insertion unit between them; its events in the controller's.
        sinks = [] if ctrl_pub.events is None else [event_queue_sink(ctrl_pub.events.post)]  # None: --rerun none
        events = FaultEventLog(run_dir / "fiu-events.jsonl", sinks)
        fiu = InProcessFiu(FaultInjector(plan.faults, seed=plan.seed), channel=channel, period_s=period, log=events)
        ctrl_bus, emu_bus = fiu.controller_bus, fiu.emulator_bus
        print(f"hil run: bus faults from {plan.source} ({len(plan.faults)} faults, seed {plan.seed})", flush=True)
    plant_buf, plant_pub = start_telemetry(args, "plant", run_dir, "plant.rrd", start=False)
    ctrl_pub.start()
    plant_pub.start()
    log = lambda line: print(line, file=sys.stderr, flush=True)  # noqa: E731
    plant, sensors = plant_and_sensors(setup)
    emulator = EmulatorNode(
        emu_bus,
        plant,
        sensors,
        EmulatorConfig(control_period_s=period),
        truth=TruthWriter(run_dir / "truth.csv"),
        telemetry=plant_buf,
        events=plant_pub.events,
        log=log,
    )
    if args.lockstep:
        print(
            "hil run: --lockstep needs two processes on SocketCAN; in one process the nodes run realtime "
            "(`hil sim` is the deterministic offline loop)",
            flush=True,
        )
    if args.command_latency is not None:
        print(
            "hil run: --command-latency is for lockstep; realtime, the emulator applies each command at the "
            "substep after its arrival and reports the latency it measured",
            flush=True,
        )
    # One process, one co-scheduled clock: always realtime.
    config = dataclasses.replace(controller_config(args, setup), lockstep=False)
    controller = ControllerNode(
        ctrl_bus, law, scenario.params, setup.reference, config, telemetry=ctrl_buf, events=ctrl_pub.events, log=log
    )
    if bus_log is not None:  # the controller's view of the bus: every frame of the run, with its direction
        controller.log_bus(bus_log)
    if getattr(args, "fd", False):
        controller.use_fd()
        emulator.use_fd()
    install_stop_handlers(controller, emulator)
    sys.setswitchinterval(2e-4)
    print(
        f"hil run: scenario {scenario.name}, law {setup.law_name}, realtime at {1 / period:g} Hz on the in-process "
        f"bus, {setup.duration_s:g} s; logs in {run_dir}",
        flush=True,
    )
    apply_realtime_options(args)
    try:
        run_together(controller, emulator, spin_s=args.spin_us * 1e-6, gateway=None if fiu is None else fiu.gateway)
    finally:
        release_gc()
        stats = [ctrl_pub.close(), plant_pub.close()]
        if fiu is None:
            ctrl_bus.shutdown()
            emu_bus.shutdown()
        else:
            fiu.shutdown()
        log_line = close_bus_log(bus_log)
    print(controller.summary.format())
    print(emulator.summary.format())
    if log_line:
        print(log_line)
    if fiu is not None:
        fiu_summary = fiu.gateway.summary()
        print(fiu_summary.format())
        write_json(run_dir / "fiu-summary.json", fiu_summary.as_dict())
    print(f"  telemetry: rows sent {[s.rows_sent for s in stats]}, dropped {[s.rows_dropped for s in stats]}")
    write_json(run_dir / "controller-summary.json", summary_dict(controller.summary))
    write_json(run_dir / "plant-summary.json", plant_summary_dict(emulator.summary))
    return 0
