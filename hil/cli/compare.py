"""``hil compare``: one scenario, several laws: metrics table (markdown + JSON) and PNG figures."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any


def register(subparsers: Any) -> None:
    from hil.control.registry import LAW_NAMES

    parser = subparsers.add_parser(
        "compare",
        help="run a scenario for several laws; write a metrics table and figures",
        description="Run a scenario offline for several control laws (default: all) and write "
        "<scenario>-compare.md/.json and <scenario>-forces/-spread/-tracking.png into --out.",
    )
    parser.add_argument("--scenario", default="paper", help="packaged scenario name or TOML path (default: paper)")
    parser.add_argument(
        "--laws",
        nargs="+",
        default=list(LAW_NAMES),
        choices=LAW_NAMES,
        metavar="LAW",
        help=f"laws to compare (default: all: {' '.join(LAW_NAMES)})",
    )
    parser.add_argument("--duration", type=float, default=None, help="run length [s] (default: the scenario's)")
    parser.add_argument("--out", type=Path, default=Path("runs/compare"), help="output folder (default runs/compare)")
    parser.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a controller setting (all laws)")
    parser.add_argument("--no-figures", action="store_true", help="tables only")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.analysis.compare import compare_laws, write_comparison
    from hil.control.settings import SettingsError, parse_assignments
    from hil.scenario import ScenarioError

    try:
        comparison = compare_laws(
            args.scenario, args.laws, duration_s=args.duration, overrides=parse_assignments(args.set)
        )
    except (ScenarioError, SettingsError) as exc:
        print(f"hil compare: {exc}", file=sys.stderr)
        return 2
    paths = write_comparison(comparison, args.out, figures=not args.no_figures)
    print(comparison.markdown(), end="")
    ratio = comparison.ratio("paper")
    if ratio is not None:
        print(f"peak force spread none / paper: {ratio:.3g}")
    print(f"best law (peak force spread): {comparison.best_law()}")
    for r in comparison.runs:
        for note in r.notes:
            print(f"{r.law}: {note}")
    for kind, path in paths.items():
        print(f"wrote {kind}: {path}")
    return 0 if any(r.metrics is not None for r in comparison.runs) else 1
