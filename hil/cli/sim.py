"""``hil sim``: offline closed loop (same laws, same plant, no CAN), CSV and metrics JSON."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hil.control.design import DesignError
from hil.control.registry import LAW_NAMES, UnknownLawError
from hil.control.settings import SettingsError, parse_assignments

if TYPE_CHECKING:
    from hil.scenario import Scenario
    from hil.sim import TickRecord


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "sim",
        help="run the offline closed loop (law + plant in one process)",
        description="Run a scenario in closed loop without CAN: deterministic, faster than real time.",
    )
    parser.add_argument("--scenario", default="paper", help="packaged scenario name or TOML path (default: paper)")
    parser.add_argument(
        "--law", default=None, choices=LAW_NAMES, help="control law (default: the scenario's, else paper-diag)"
    )
    parser.add_argument("--duration", type=float, default=None, help="run length [s] (default: the scenario's)")
    parser.add_argument(
        "--period",
        type=float,
        default=None,
        metavar="SECONDS",
        help="control period [s] (default: the scenario's, 0.001); gains adapt to it (docs/controller.md)",
    )
    parser.add_argument("--csv", type=Path, default=None, help="write the sampled signals here")
    parser.add_argument("--metrics", type=Path, default=None, help="write the metrics JSON here")
    parser.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a controller setting")
    parser.add_argument(
        "--wire",
        action="store_true",
        help="the controller sees every feedback value and the actuators every current at its DBC resolution, "
        "as on the rig's bus (the lockstep rig equals this bit for bit); default: ideal values",
    )
    parser.add_argument(
        "--fd",
        action="store_true",
        help="with --wire: the resolutions of the CAN FD frame layout (the nodes' --fd: piston positions at "
        "0.1 um in FbForcePositionFd, not FbPosition's 1 um); default: the classic layout's",
    )
    from plant_emulator.latency import add_command_latency_argument

    add_command_latency_argument(parser, what="as the realtime rig applies commands")
    from hil.telemetry.sinks import add_rerun_argument

    add_rerun_argument(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.scenario import ScenarioError
    from hil.sim import SimError, run_scenario
    from plant_emulator.latency import resolve_command_latency

    if args.fd and not args.wire:
        print("hil sim: --fd selects the wire's frame layout: it needs --wire", file=sys.stderr)
        return 2
    recorder = _Recorder.start(args)
    filters: dict[str, Any] = {}
    if args.wire:
        from hil.wire.inprocess import WireImage

        image = WireImage(fd=args.fd)
        filters = {"measurement_filter": image.measurement, "command_filter": image.command}
    try:
        scenario = _scenario_at_period(args.scenario, args.period)
        result, _ = run_scenario(
            scenario,
            args.law,
            duration_s=args.duration,
            overrides=parse_assignments(args.set),
            on_tick=recorder.on_tick if recorder is not None else None,
            command_latency_substeps=resolve_command_latency(args.command_latency),
            **filters,
        )
    except (DesignError, SettingsError, UnknownLawError, SimError, ScenarioError) as exc:
        print(f"hil sim: {exc}", file=sys.stderr)
        return 2
    finally:
        if recorder is not None:
            recorder.close()
    metrics = result.metrics()
    if args.csv is not None:
        result.write_csv(args.csv)
    if args.metrics is not None:
        args.metrics.write_text(json.dumps(metrics, indent=2) + "\n")
    for key in (
        "law",
        "scenario",
        "peak_force_spread_N",
        "rms_force_spread_N",
        "final_force_spread_N",
        "theta_final_rad",
        "theta_overshoot_pct",
        "settling_time_s",
        "tracking_rms_rad",
        "peak_current_A",
        "di_sign_changes_per_s",
    ):
        value = metrics[key]
        print(f"{key:24s} {value:.6g}" if isinstance(value, float) else f"{key:24s} {value}")
    # The rig's health monitor ran on the offline feedback: say which channels it failed, and why.
    failed = ", ".join(str(c) for c in result.failed_channels) or "none"
    print(f"{'failed_channels':24s} {failed}")
    for note in result.health_notes():
        print(f"health: {note}")
    return 0


def _scenario_at_period(name: str, period_s: float | None) -> str | Scenario:
    """The scenario ``name``, or a loaded copy of it running at control period ``period_s`` [s]."""
    if period_s is None:
        return name
    if not period_s > 0.0:
        raise SettingsError(f"--period must be > 0 s, got {period_s}")
    from hil.scenario import load_scenario

    return dataclasses.replace(load_scenario(name), control_period_s=period_s)


class _Recorder:
    """Rerun recording of an offline run (``--rerun``): the same schemas as the rig's nodes.

    The default save file sits next to ``--csv`` (or ``--metrics``); without either, only
    an explicit sink (``save:PATH``, ``spawn``, ...) records.
    """

    def __init__(self, args: argparse.Namespace, default_path: Path | None) -> None:
        import numpy as np

        from hil.telemetry import TelemetryPublisher, TickBuffer, controller_schema, plant_schema

        n_rows = 1 << 20  # offline runs push faster than real time: a buffer that never wraps for ~17 min
        self.ctrl_schema, self.plant_schema = controller_schema(), plant_schema()
        self.ctrl = TickBuffer(self.ctrl_schema, capacity=n_rows)
        self.plant = TickBuffer(self.plant_schema, capacity=n_rows)
        self.publisher = TelemetryPublisher(
            [self.ctrl, self.plant],
            args.rerun,
            recording_id=args.recording_id,
            default_save_path=default_path,
            blueprint_schemas=[self.ctrl_schema, self.plant_schema],
        ).start()
        self.ctrl_row = np.full(self.ctrl_schema.n_fields, np.nan)
        self.plant_row = np.full(self.plant_schema.n_fields, np.nan)
        self.ci = {n: i for i, n in enumerate(self.ctrl_schema.names)}
        self.pi = {n: i for i, n in enumerate(self.plant_schema.names)}

    @classmethod
    def start(cls, args: argparse.Namespace) -> _Recorder | None:
        base = args.csv or args.metrics
        default = Path(base).with_suffix(".rrd") if base is not None else None
        spec = args.rerun
        if spec.disabled or (default is None and spec.resolve(None).is_empty):
            return None
        return cls(args, default)

    def on_tick(self, record: TickRecord) -> None:
        c, p, ci, pi = self.ctrl_row, self.plant_row, self.ci, self.pi
        m, out, cur = record.measurement, record.outputs, record.current_A
        c[ci["rudder_command"]] = record.theta_ref_rad
        c[ci["rudder_measured"]] = m.rudder_angle_rad
        for i in range(3):
            n = i + 1
            for name, value in (
                ("force", m.force_N[i]),
                ("position", m.position_m[i]),
                ("pressure", m.pressure_Pa[i]),
                ("spool", m.spool_m[i]),
                ("current", cur[i]),
                ("current_unsat", out.current_unsaturated_A[i]),
                ("sliding", out.sigma[i]),
                ("switching", out.switching_A[i]),
                ("z", out.z_A[i]),
                ("force_eq", out.force_eq_A[i]),
                ("health", record.health_states[i]),
            ):
                c[ci[f"{name}_{n}"]] = value
            p[pi[f"current_{n}"]] = cur[i]
        # The publisher derives the estimate, spreads and error norms from these inputs, as for the rig.
        law, plant = record.law, record.plant
        c[self.ctrl_schema.input_slice("law_rows")] = law.tick_rows.ravel()
        c[self.ctrl_schema.input_slice("state_scale")] = law.design.for_n(3).model.state_scale
        ps = self.plant_schema
        plant.copy_state_into(p[ps.input_slice("state")])  # not stepped yet: the state of this tick
        params = plant.params  # the plant's own (a Monte Carlo rig is not the design's)
        p[ps.input_slice("stiffness")] = [c.stiffness for c in params.channels]
        p[ps.input_slice("lever")] = params.rudder.lever_arm
        self.ctrl.push(record.tick, record.t_s, c)
        self.plant.push(record.tick, record.t_s, p)

    def close(self) -> None:
        stats = self.publisher.close()
        print(f"hil sim: recording written ({stats.rows_sent} rows, dropped {stats.rows_dropped})")
