"""``hil truth``: the CSV of a truth journal a killed (or crashed) plant emulator left behind."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from hil.cli.common import fail


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "truth",
        help="write the truth CSV of a killed emulator's journal (truth.csv.journal)",
        description="A running plant emulator writes its truth rows to truth.csv.journal and the CSV at its "
        "end; a killed one leaves the journal, every whole row in it. This writes the CSV from it (the same "
        "text the emulator writes) and removes the journal.",
    )
    parser.add_argument("journal", type=Path, nargs="+", metavar="JOURNAL", help="truth.csv.journal file(s)")
    parser.add_argument("--out", type=Path, default=None, help="the CSV (one journal only; default: beside it)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from plant_emulator.truth import TruthFormatError, csv_from_journal, truth_rows

    if args.out is not None and len(args.journal) > 1:
        return fail("hil truth", ValueError("--out names one CSV: give one journal"))
    for journal in args.journal:
        try:
            rows = truth_rows(journal)
            csv = csv_from_journal(journal, args.out)
        except (TruthFormatError, OSError) as exc:
            return fail("hil truth", exc)
        print(f"hil truth: {csv} ({rows} rows; journal {journal} removed)")
    return 0
