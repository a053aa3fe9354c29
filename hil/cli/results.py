"""``hil results``: regenerate docs/results.md (comparison, sweeps, Monte Carlo, benchmarks), all measured."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "results",
        help="measure everything and write docs/results.md",
        description="Run the law comparison, sensitivity sweeps, Monte Carlo and the hil bench commands, "
        "and write the measured results as markdown with PNG figures.",
    )
    parser.add_argument(
        "--quick", action="store_true", help="fewer sweep points, scenarios (4), rigs (20) and shorter benchmarks"
    )
    parser.add_argument(
        "--out", type=Path, default=Path("docs/results.md"), help="markdown file (default docs/results.md)"
    )
    parser.add_argument("--img-dir", type=Path, default=None, help="figures folder (default: img/ beside --out)")
    parser.add_argument("--data-dir", type=Path, default=Path("runs/results"), help="raw JSON (default runs/results)")
    parser.add_argument("--rigs", type=int, default=100, help="Monte Carlo rigs per law (default 100; 20 with --quick)")
    parser.add_argument(
        "--loop-seconds", type=float, default=10.0, help="hil bench loop duration (default 10; 3 quick)"
    )
    parser.add_argument("--no-bench", action="store_true", help="skip the hil bench subprocesses")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.analysis.report import ReportConfig, generate

    if args.rigs < 1:
        raise SystemExit("hil results: --rigs must be >= 1")
    config = ReportConfig(
        quick=args.quick,
        out=args.out,
        img_dir=args.img_dir if args.img_dir is not None else args.out.parent / "img",
        data_dir=args.data_dir,
        mc_rigs=args.rigs,
        loop_seconds=args.loop_seconds,
        benchmarks=not args.no_bench,
    )
    from hil.campaign.report import fault_matrix_results_section, results_section

    generate(
        config,
        extra_sections=[
            ("## 6. Campaign: the packaged `smoke` campaign", results_section),
            ("## 7. Fault matrix", fault_matrix_results_section),
        ],
    )
    return 0
