"""``hil controller``: the controller node on a CAN bus (python-can CLI conventions).

The node and the law are imported in :func:`run`: ``hil controller --help`` builds its parser
without them (the real-time options come from :mod:`hil.rig.hygiene`, which imports nothing heavy).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hil.cli.common import (
    RigSetup,
    SetupError,
    add_run_dir_argument,
    add_scenario_arguments,
    fail,
    make_run_dir,
    resolve,
    start_telemetry,
)
from hil.node_cli import (
    add_log_argument,
    open_node_bus,
    prepare_node,
    run_and_report,
    whole_number_type,
)
from hil.rig.hygiene import add_realtime_arguments
from hil.telemetry.sinks import add_rerun_argument
from hil.wire.bus import BusUnavailableError, add_bus_arguments

if TYPE_CHECKING:
    from hil.runtime.controller_node import ControllerConfig, ControllerSummary


_ticks = whole_number_type("ticks", 1, "1 tick")
"""A count of ticks >= 1 (argparse type)."""


def add_controller_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--lockstep", action="store_true", help="advance on the emulator's SimAck (deterministic)")
    parser.add_argument("--period", type=float, default=None, help="control period [s] (default: the scenario's)")
    parser.add_argument(
        "--failed-after",
        type=_ticks,
        default=3,
        metavar="TICKS",
        help="declare a channel failed after this many ticks without valid feedback",
    )
    parser.add_argument(
        "--implausible-after",
        type=_ticks,
        default=3,
        metavar="CHECKS",
        help="declare a channel failed after this many plausibility checks in a row failed "
        "(position/angle/force, force/pressure, spool/current)",
    )
    parser.add_argument(
        "--startup-timeout",
        type=float,
        default=30.0,
        metavar="S",
        help="wait this long for the actuators' first feedback (lockstep: reset answer)",
    )
    parser.add_argument(
        "--lockstep-timeout",
        type=float,
        default=2.0,
        metavar="S",
        help="lockstep: stop when the emulator has not answered a step for this long (default 2 s)",
    )
    parser.add_argument(
        "--auto-readmit", action="store_true", help="re-admit a recovered channel automatically (default: stays failed)"
    )
    rt = add_realtime_arguments(parser)
    rt.add_argument("--spin-us", type=float, default=200.0, help="spin this long before each deadline [us]")
    parser.add_argument("--summary-json", type=Path, default=None, help="write the end-of-run summary here")
    parser.add_argument(
        "--design",
        type=Path,
        default=None,
        metavar="FILE",
        help="run the checked design saved by `hil design --save FILE` (no scipy, no design at "
        "start); refused unless made for this law, settings, period and rig",
    )


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("controller", help="run the controller node on a CAN bus")
    add_bus_arguments(parser)
    add_scenario_arguments(parser)
    add_run_dir_argument(parser)
    add_controller_arguments(parser)
    add_log_argument(parser, CONTROLLER_LOG_NAME)
    parser.add_argument(
        "--replay",
        type=Path,
        default=None,
        metavar="LOG",
        help="no bus: run the controller offline on the feedback frames of LOG (any --log format), as fast as it "
        "can, write the commands it would have sent (--log, default <run-dir>/replay-commands.log) and compare "
        "them with the log's",
    )
    add_rerun_argument(parser)
    parser.set_defaults(func=run)


CONTROLLER_LOG_NAME = "controller-bus.log"
"""The controller's bus log in its run folder when ``--log`` names none."""


def summary_dict(summary: ControllerSummary) -> dict[str, Any]:
    """The controller's end-of-run summary as JSON (``--summary-json``; ``hil run`` writes the same): every
    field of :class:`ControllerSummary`, each health event as a record."""
    values = summary.fields_for_json()
    values["health_events"] = [
        {"tick": e.tick, "channel": e.channel, "from": e.old.name, "to": e.new.name, "reason": e.reason}
        for e in summary.health_events
    ]
    return values


def controller_config(args: argparse.Namespace, setup: RigSetup) -> ControllerConfig:
    """The node's configuration from the options of :func:`add_controller_arguments` (``hil controller``
    and ``hil run`` share them)."""
    from hil.runtime.controller_node import ControllerConfig
    from hil.runtime.health import HealthSettings

    return ControllerConfig(
        control_period_s=setup.control_period_s,
        lockstep=bool(getattr(args, "lockstep", False)),
        duration_s=setup.duration_s,
        spin_s=args.spin_us * 1e-6,
        startup_timeout_s=args.startup_timeout,
        lockstep_timeout_s=getattr(args, "lockstep_timeout", 2.0),
        health=HealthSettings(
            timeout_ticks=args.failed_after, implausible_count=args.implausible_after, auto_readmit=args.auto_readmit
        ),
    )


def run(args: argparse.Namespace) -> int:
    from hil.rig.hygiene import apply_realtime_options, release_gc
    from hil.runtime.controller_node import ControllerNode

    try:
        setup = resolve(args)
        law = setup.designed_law(args.design).law
    except SetupError as exc:
        return fail("hil controller", exc)
    if args.replay is not None:
        from hil.cli.replay import run_controller_replay

        return run_controller_replay(args, setup, law, controller_config(args, setup).health)
    scenario = setup.scenario
    period = setup.control_period_s
    run_dir = make_run_dir(args, f"{scenario.name}-controller")
    try:
        bus, bus_log = open_node_bus(args, run_dir, CONTROLLER_LOG_NAME)
    except (SetupError, BusUnavailableError) as exc:
        return fail("hil controller", exc)
    buffer, publisher = start_telemetry(args, "controller", run_dir, "controller.rrd")
    node = ControllerNode(
        bus,
        law,
        scenario.params,
        setup.reference,
        controller_config(args, setup),
        telemetry=buffer,
        events=publisher.events,
        log=lambda line: print(line, file=sys.stderr, flush=True),
    )
    prepare_node(node, args, bus_log)
    sys.setswitchinterval(2e-4)  # the publisher thread must not hold the GIL across a tick
    print(
        f"hil controller: {bus.channel_info}, scenario {scenario.name}, law {setup.law_name}, "
        f"{'lockstep' if args.lockstep else 'realtime'} at {1 / period:g} Hz"
        + (", CAN FD frames" if node.fd else "")
        + f", logs in {run_dir}",
        flush=True,
    )
    apply_realtime_options(args)
    return run_and_report(
        node, args, bus=bus, bus_log=bus_log, publisher=publisher, summary_dict=summary_dict, after_loop=release_gc
    )
