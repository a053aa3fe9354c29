"""``hil run``: the closed loop — controller and plant emulator — with its dashboard.

Where the host has a SocketCAN ``vcan0`` the two nodes run as two OS processes on it
(``-i socketcan -c vcan0``); elsewhere both run in this process over python-can's
in-process ``virtual`` bus, co-scheduled on one clock (see :mod:`hil.runtime.together`).
Both log into one Rerun recording (shared recording id).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import subprocess
import sys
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
from hil.cli.controller import add_controller_arguments, controller_config, summary_dict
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
    return out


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
        *rerun_spec,
    ]
    if args.law:
        controller_cmd += ["--law", args.law]
    for item in args.settings:
        controller_cmd += ["--set", item]
    if args.design is not None:
        controller_cmd += ["--design", str(args.design)]
    emulator = subprocess.Popen(emulator_cmd)
    print(f"hil run: plant emulator pid {emulator.pid}, controller starting on {args.channel}", flush=True)
    try:
        code = subprocess.call(controller_cmd)
    finally:
        emulator.terminate()
        try:
            emulator.wait(10)
        except subprocess.TimeoutExpired:
            emulator.kill()
    print(f"hil run: logs in {run_dir}")
    return code


def _run_in_process(args: argparse.Namespace, setup: RigSetup, run_dir: Path) -> int:
    from hil.cli.common import start_telemetry
    from hil.runtime.controller_node import ControllerNode
    from hil.runtime.hygiene import apply_hygiene, release_gc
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
    channel = f"hil-run-{os.getpid()}"
    # The rig's in-process bus: python-can's interface, without python-can virtual's copy of every frame.
    ctrl_bus, emu_bus = LoopbackBus(channel), LoopbackBus(channel)
    # Both publisher processes boot in parallel; start() waits until each is up.
    ctrl_buf, ctrl_pub = start_telemetry(args, "controller", run_dir, "controller.rrd", start=False)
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
    install_stop_handlers(controller, emulator)
    sys.setswitchinterval(2e-4)
    hygiene = apply_hygiene(
        freeze_gc=not args.no_gc_freeze, fifo_priority=args.fifo, cpu=args.cpu, lock_memory=args.mlockall
    )
    print(
        f"hil run: scenario {scenario.name}, law {setup.law_name}, realtime at {1 / period:g} Hz on the in-process "
        f"bus, {setup.duration_s:g} s; logs in {run_dir}",
        flush=True,
    )
    print(f"  real-time hygiene: {hygiene.format()}", flush=True)
    try:
        run_together(controller, emulator, spin_s=args.spin_us * 1e-6)
    finally:
        release_gc()
        stats = [ctrl_pub.close(), plant_pub.close()]
        ctrl_bus.shutdown()
        emu_bus.shutdown()
    print(controller.summary.format())
    print(emulator.summary.format())
    print(f"  telemetry: rows sent {[s.rows_sent for s in stats]}, dropped {[s.rows_dropped for s in stats]}")
    write_json(run_dir / "controller-summary.json", summary_dict(controller.summary))
    write_json(run_dir / "plant-summary.json", plant_summary_dict(emulator.summary))
    return 0
