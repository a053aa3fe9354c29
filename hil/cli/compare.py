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
        "<scenario>-compare.md/.json and <scenario>-forces/-spread/-tracking.png into --out. "
        "The plant applies every command at the law's design latency (--set command_latency_s=...). "
        "Each row states whose law it is, its gains and the command prefilter; by default every law "
        "runs with and without the 20 ms prefilter.",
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
    parser.add_argument(
        "--prefilter",
        choices=("both", "on", "off"),
        default="both",
        help="command prefilter rows: both (default), only the laws' own (on), or only without it (off)",
    )
    parser.add_argument("--no-figures", action="store_true", help="tables only")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.analysis.compare import PAPER_FAMILY, compare_laws, write_comparison
    from hil.control.settings import SettingsError, parse_assignments
    from hil.scenario import ScenarioError

    try:
        overrides: dict[str, object] = dict(parse_assignments(args.set))
        if args.prefilter == "off":
            overrides["reference_tau_s"] = 0.0
        comparison = compare_laws(
            args.scenario,
            args.laws,
            duration_s=args.duration,
            overrides=overrides,
            prefilter_variants=args.prefilter == "both",
        )
    except (ScenarioError, SettingsError) as exc:
        print(f"hil compare: {exc}", file=sys.stderr)
        return 2
    paths = write_comparison(comparison, args.out, figures=not args.no_figures)
    print(comparison.markdown(), end="")
    for r in comparison.runs:
        ratio = comparison.ratio(r.law)
        if r.law != "none" and ratio is not None:
            print(f"peak force spread none / {r.law} ({r.prefilter} prefilter): {ratio:.3g}")
    print(f"best law (peak force spread): {comparison.best_law()}")
    family = comparison.best_law(laws=PAPER_FAMILY)
    if family is not None:
        print(f"best of the paper's family ({', '.join(PAPER_FAMILY)}): {family}")
    for r in comparison.runs:
        for note in r.notes:
            print(f"{r.law}: {note}")
    for kind, path in paths.items():
        print(f"wrote {kind}: {path}")
    return 0 if any(r.metrics is not None for r in comparison.runs) else 1
