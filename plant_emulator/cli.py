"""``plant-emulator``: the three EHAs and the rudder as a CAN node (python-can CLI conventions)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hil.node_cli import (
    ScenarioSetup,
    SetupError,
    add_log_argument,
    add_run_dir_argument,
    add_scenario_arguments,
    fail,
    make_run_dir,
    open_node_bus,
    prepare_node,
    resolve_scenario,
    run_and_report,
    start_telemetry,
)
from hil.rig.hygiene import add_realtime_arguments, apply_realtime_options, release_gc
from hil.telemetry.sinks import add_rerun_argument
from hil.wire.bus import BusUnavailableError, add_bus_arguments
from plant_emulator.latency import add_command_latency_argument, resolve_command_latency
from plant_emulator.model import ModelError, Plant
from plant_emulator.node import EmulatorConfig, EmulatorNode, EmulatorSummary
from plant_emulator.sensors import SensorModel
from plant_emulator.truth import TruthWriter


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="plant-emulator",
        description="Emulate the actuator electronics of three EHAs and the rudder on a CAN bus.",
    )
    add_bus_arguments(parser)
    add_scenario_arguments(parser)
    add_run_dir_argument(parser)
    parser.add_argument("--lockstep", action="store_true", help="advance one period per SimStep frame")
    parser.add_argument("--period", type=float, default=None, help="control period [s] (default: the scenario's)")
    parser.add_argument(
        "--substep",
        type=float,
        default=1e-4,
        metavar="S",
        help="plant integration substep [s] (default 1e-4, at most 5e-3). Coarser is cheaper but only for "
        "small signals: at 1e-3, 0.6 %% error on a 50 Hz chirp, 44 %% in saturated spool reversals "
        "(docs/model.md)",
    )
    parser.add_argument("--failsafe-ticks", type=int, default=3, help="periods without valid commands before damping")
    add_command_latency_argument(
        parser, what="lockstep only (realtime applies each command at the substep after its arrival)"
    )
    parser.add_argument("--truth", type=Path, default=None, help="truth CSV (default: <run-dir>/truth.csv)")
    parser.add_argument("--no-truth", action="store_true", help="do not write the truth CSV")
    parser.add_argument(
        "--idle-exit", type=float, default=None, metavar="S", help="lockstep: exit after S seconds without SimStep"
    )
    parser.add_argument("--forever", action="store_true", help="ignore the scenario duration (run until stopped)")
    parser.add_argument("--summary-json", type=Path, default=None, help="write the end-of-run summary here")
    add_log_argument(parser, PLANT_LOG_NAME)
    add_rerun_argument(parser)
    add_realtime_arguments(parser)
    return parser


PLANT_LOG_NAME = "plant-bus.log"
"""The emulator's bus log in its run folder when ``--log`` names none."""


def plant_and_sensors(setup: ScenarioSetup, substep_s: float = 1e-4) -> tuple[Plant, SensorModel]:
    """The scenario's plant (with its faults) and sensor model; ``plant-emulator`` and ``hil run`` share it.

    Raises
    ------
    ModelError
        If the substep is out of range or the control period is not a whole number of substeps.
    """
    scenario = setup.scenario
    plant = Plant(scenario.params, substep_s=substep_s, faults=scenario.faults)
    plant.n_substeps(setup.control_period_s)  # the period must be whole substeps: say so now, not in the loop
    return plant, SensorModel(scenario.params, scenario.sensors, setup.seed, faults=scenario.faults)


def summary_dict(summary: EmulatorSummary) -> dict[str, Any]:
    """The emulator's end-of-run summary as JSON (``--summary-json``; ``hil run`` writes the same): every
    field of :class:`EmulatorSummary`, the command latency as percentiles [us] and its count."""
    values = summary.fields_for_json()
    latency = values.pop("command_latency")
    values["command_latency_us"] = latency.summary_us()
    values["commands_applied"] = latency.count
    return values


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        setup = resolve_scenario(args)
    except SetupError as exc:
        return fail("plant-emulator", exc)
    scenario = setup.scenario
    period = setup.control_period_s
    try:
        plant, sensors = plant_and_sensors(setup, args.substep)
    except ModelError as exc:
        return fail("plant-emulator", SetupError(f"--substep {args.substep:g}: {exc}"))
    latency = resolve_command_latency(args.command_latency, args.substep)
    per_period = plant.n_substeps(period)
    if latency >= per_period:
        return fail(
            "plant-emulator",
            SetupError(f"--command-latency {latency}: must be below the {per_period} substeps of one period"),
        )
    run_dir = make_run_dir(args, f"{scenario.name}-plant")
    try:
        bus, bus_log = open_node_bus(args, run_dir, PLANT_LOG_NAME)
    except (SetupError, BusUnavailableError) as exc:
        return fail("plant-emulator", exc)
    truth = None if args.no_truth else TruthWriter(args.truth or run_dir / "truth.csv")
    buffer, publisher = start_telemetry(args, "plant", run_dir, "plant.rrd")
    config = EmulatorConfig(
        control_period_s=period,
        lockstep=args.lockstep,
        duration_s=None if args.forever or args.lockstep else setup.duration_s,
        failsafe_ticks=args.failsafe_ticks,
        idle_exit_s=args.idle_exit,
        command_latency_substeps=latency,
    )
    node = EmulatorNode(
        bus,
        plant,
        sensors,
        config,
        truth=truth,
        telemetry=buffer,
        events=publisher.events,
        log=lambda line: print(line, file=sys.stderr, flush=True),
    )
    prepare_node(node, args, bus_log)
    if args.substep != 1e-4:
        print(
            f"plant-emulator: substep {args.substep * 1e6:g} us instead of 100 us: accuracy as in docs/model.md "
            "(fine for small signals, not for saturated spool reversals)",
            file=sys.stderr,
            flush=True,
        )
    print(
        f"plant-emulator: {bus.channel_info}, scenario {scenario.name}, "
        f"{'lockstep' if args.lockstep else 'realtime'} at {1 / period:g} Hz, logs in {run_dir}",
        flush=True,
    )
    # After the publisher has started: its process keeps normal scheduling and the collector.
    apply_realtime_options(args)
    return run_and_report(
        node, args, bus=bus, bus_log=bus_log, publisher=publisher, summary_dict=summary_dict, after_loop=release_gc
    )


if __name__ == "__main__":
    sys.exit(main())
