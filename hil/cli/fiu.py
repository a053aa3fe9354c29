"""``hil fiu``: the fault insertion unit, a gateway between the controller's bus and the emulator's.

Every frame read on one bus is written to the other, through the faults of a fault file
(docs/fiu.md); every fault action is logged with its tick and time (JSON lines, and Rerun
events with the gateway's counts: ``--rerun`` as for the nodes, saved as fiu.rrd beside the
event log by default). For example, with the controller on vcan0 and the emulator on vcan1::

    hil fiu --faults catalogue --clock lockstep \\
        --ctrl-interface socketcan --ctrl-channel vcan0 --emu-interface socketcan --emu-channel vcan1

``--clock lockstep`` takes the time from the ``SimStep`` / ``SimAck`` frames crossing it (tick x
period: deterministic); ``realtime`` from the wall clock, starting at the first controller frame.
"""

from __future__ import annotations

import argparse
import json
import signal
from pathlib import Path
from types import FrameType
from typing import Any

from hil.node_cli import fail
from hil.telemetry.sinks import add_rerun_argument
from hil.wire.bus import BusUnavailableError, add_bus_arguments, open_bus


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "fiu",
        help="fault insertion unit: forward frames between two buses, applying scheduled bus faults",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--faults", required=True, metavar="FILE", help="fault file (TOML), or a packaged name (e.g. catalogue)"
    )
    parser.add_argument(
        "--clock",
        choices=("realtime", "lockstep"),
        default="realtime",
        help="the faults' time: wall clock from the first controller frame, or the lockstep tick x period",
    )
    parser.add_argument("--period", type=float, default=1e-3, metavar="S", help="loop period [s] (default 0.001)")
    parser.add_argument("--seed", type=int, default=None, help="seed of the faults' draws (default: the file's)")
    parser.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S s of fault time")
    parser.add_argument(
        "--idle-exit", type=float, default=None, metavar="S", help="stop when no frame came for S s (once some came)"
    )
    parser.add_argument(
        "--events", type=Path, default=Path("fiu-events.jsonl"), metavar="FILE", help="JSON-lines event log"
    )
    parser.add_argument("--summary-json", type=Path, default=None, metavar="FILE", help="write the summary here")
    add_rerun_argument(parser)
    add_bus_arguments(parser, prefix="ctrl")
    add_bus_arguments(parser, prefix="emu")
    parser.set_defaults(func=run)


def _same_bus(args: argparse.Namespace) -> bool:
    # python-can's parser leaves an option it was not given out of the namespace
    ctrl = (getattr(args, "ctrl_interface", None), getattr(args, "ctrl_channel", None))
    emu = (getattr(args, "emu_interface", None), getattr(args, "emu_channel", None))
    return ctrl == emu and ctrl[1] is not None


def run(args: argparse.Namespace) -> int:
    from hil.fiu.gateway import BusGateway, FaultEventLog, event_queue_sink
    from hil.fiu.injector import FaultInjector
    from hil.fiu.plan import FaultFileError, load_fault_plan

    try:
        plan = load_fault_plan(args.faults)
    except FaultFileError as exc:
        return fail("hil fiu", exc)
    if not args.period > 0:
        return fail("hil fiu", ValueError(f"--period must be > 0 s, got {args.period}"))
    if _same_bus(args):
        return fail("hil fiu", ValueError("the controller's and the emulator's bus are the same channel"))
    try:
        ctrl_bus = open_bus(args, prefix="ctrl")
    except BusUnavailableError as exc:
        return fail("hil fiu: controller side", exc)
    try:
        emu_bus = open_bus(args, prefix="emu")
    except BusUnavailableError as exc:
        ctrl_bus.shutdown()
        return fail("hil fiu: emulator side", exc)
    publisher, telemetry, sinks = None, None, []
    if not args.rerun.disabled:
        from hil.fiu.telemetry import FiuTelemetry, fiu_schema
        from hil.telemetry import TelemetryPublisher, TickBuffer

        buffer = TickBuffer(fiu_schema(), capacity=16384)
        publisher = TelemetryPublisher(
            [buffer],
            args.rerun,
            recording_id=args.recording_id,
            default_save_path=args.events.parent / "fiu.rrd",
            event_source="fiu",
        ).start()
        telemetry = FiuTelemetry(buffer)
        sinks.append(event_queue_sink(publisher.events.post))
    log = FaultEventLog(args.events, sinks)
    seed = plan.seed if args.seed is None else args.seed
    gateway = BusGateway(
        FaultInjector(plan.faults, seed=seed),
        ctrl_bus,
        emu_bus,
        clock=args.clock,
        period_s=args.period,
        log=log,
        duration_s=args.duration,
        idle_exit_s=args.idle_exit,
        telemetry=telemetry,
    )

    def _stop(signum: int, frame: FrameType | None) -> None:
        gateway.stop()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    print(
        f"hil fiu: {len(plan.faults)} faults from {plan.source} (seed {seed}), {args.clock} clock, "
        f"controller side {ctrl_bus.channel_info}, emulator side {emu_bus.channel_info}; events to {args.events}",
        flush=True,
    )
    try:
        summary = gateway.run()
    finally:
        log.close()
        ctrl_bus.shutdown()
        emu_bus.shutdown()
        if publisher is not None:
            publisher.close()
    print(summary.format(), flush=True)
    if args.summary_json is not None:
        args.summary_json.write_text(json.dumps(summary.as_dict(), indent=2) + "\n")
    return 0
