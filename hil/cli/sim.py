"""``hil sim``: offline closed loop (same laws, same plant, no CAN), CSV and metrics JSON."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from hil.control.design import DesignError
from hil.control.registry import LAW_NAMES, UnknownLawError
from hil.control.settings import SettingsError, parse_assignments


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "sim",
        help="run the offline closed loop (law + plant in one process)",
        description="Run a scenario in closed loop without CAN: deterministic, faster than real time.",
    )
    parser.add_argument("--scenario", default="paper", help="packaged scenario name or TOML path (default: paper)")
    parser.add_argument("--law", default=None, choices=LAW_NAMES, help="control law (default: the scenario's)")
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
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.sim import SimError, run_scenario

    try:
        scenario = _scenario_at_period(args.scenario, args.period)
        result, _ = run_scenario(scenario, args.law, duration_s=args.duration, overrides=parse_assignments(args.set))
    except (DesignError, SettingsError, UnknownLawError, SimError) as exc:
        print(f"hil sim: {exc}", file=sys.stderr)
        return 2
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
    return 0


def _scenario_at_period(name: str, period_s: float | None) -> Any:
    """The scenario ``name``, or a loaded copy of it running at control period ``period_s`` [s]."""
    if period_s is None:
        return name
    if not period_s > 0.0:
        raise SettingsError(f"--period must be > 0 s, got {period_s}")
    from hil.scenario import load_scenario

    return dataclasses.replace(load_scenario(name), control_period_s=period_s)
