"""``hil dbc``: the CAN database — bus load, protocol document, path."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

from hil.wire import protocol_doc
from hil.wire.busload import DEFAULT_DATA_BITRATE, format_comparison, frames_per_tick, load_table, total_load
from hil.wire.codec import FrameCodec
from hil.wire.database import DatabaseError, dbc_path

LOAD_LIMIT = 0.5
"""Design rule: worst-case load of the 1 kHz schedule at most 50% of the bus."""


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("dbc", help="the CAN database: bus load, protocol document")
    parser.add_argument("--dbc", type=Path, default=None, help="DBC file (default: the rig's)")
    sub = parser.add_subparsers(dest="dbc_command", metavar="ACTION")
    sub.required = True

    load = sub.add_parser(
        "load", help="worst-case bus load of the cyclic schedule, classic and CAN FD layouts side by side"
    )
    load.add_argument("-b", "--bitrate", type=int, default=1_000_000, help="nominal (arbitration) bitrate [bit/s]")
    load.add_argument(
        "--fd", action="store_true", help="--check and the JSON total judge the CAN FD layout (default: classic)"
    )
    load.add_argument(
        "--data-bitrate",
        type=int,
        default=None,
        help=f"CAN FD data-phase bitrate [bit/s] (default {DEFAULT_DATA_BITRATE})",
    )
    load.add_argument("--period", type=float, default=1e-3, help="control period [s] (default 0.001)")
    load.add_argument("--lockstep", action="store_true", help="include the lockstep simulation frames")
    load.add_argument("--markdown", action="store_true", help="print a markdown table")
    load.add_argument("--json", action="store_true", help="print JSON")
    load.add_argument("--check", action="store_true", help=f"exit 1 if the total exceeds {LOAD_LIMIT:.0%}")
    load.set_defaults(func=run_load)

    doc = sub.add_parser("doc", help="write the protocol document (docs/protocol.md) from the DBC")
    doc.add_argument("-o", "--output", type=Path, default=None, help="output file (default: stdout)")
    doc.set_defaults(func=run_doc)

    path = sub.add_parser("path", help="print the path of the DBC in use")
    path.set_defaults(func=run_path)


def _codec(args: argparse.Namespace) -> FrameCodec:
    return FrameCodec(args.dbc)


def run_load(args: argparse.Namespace) -> int:
    data_bitrate = args.data_bitrate or DEFAULT_DATA_BITRATE
    try:
        codec = _codec(args)
        tables = {
            fd: load_table(
                codec,
                bitrate=args.bitrate,
                control_period_s=args.period,
                fd=fd,
                data_bitrate=data_bitrate,
                lockstep=args.lockstep,
            )
            for fd in (False, True)
        }
    except (DatabaseError, ValueError) as exc:
        print(f"hil dbc load: {exc}", file=sys.stderr)
        return 2
    judged = tables[args.fd]
    total = total_load(judged)
    if args.json:
        layouts = {
            ("fd" if fd else "classic"): {
                "total_load": total_load(rows),
                "frames_per_tick": frames_per_tick(rows, args.period),
                "rows": [asdict(r) for r in rows],
            }
            for fd, rows in tables.items()
        }
        report = {
            "bitrate": args.bitrate,
            "fd": args.fd,
            "data_bitrate": data_bitrate,
            "control_period_s": args.period,
            "total_load": total,
            "rows": [asdict(r) for r in judged],
            "layouts": layouts,
        }
        print(json.dumps(report, indent=2))
    else:
        print(
            f"worst-case bus load, control period {args.period * 1e3:g} ms"
            + (", lockstep frames included" if args.lockstep else "")
            + f"; classic layout at {args.bitrate} bit/s; CAN FD layout (nodes' --fd) at {args.bitrate} bit/s "
            f"arbitration, {data_bitrate} bit/s data"
        )
        print(format_comparison(tables[False], tables[True], control_period_s=args.period, markdown=args.markdown))
    if args.check and total > LOAD_LIMIT:
        layout = "CAN FD" if args.fd else "classic"
        print(
            f"hil dbc load: worst-case load of the {layout} layout {total:.1%} exceeds {LOAD_LIMIT:.0%}",
            file=sys.stderr,
        )
        return 1
    return 0


def run_doc(args: argparse.Namespace) -> int:
    try:
        text = protocol_doc.render(_codec(args))
    except DatabaseError as exc:
        print(f"hil dbc doc: {exc}", file=sys.stderr)
        return 2
    if args.output is None:
        sys.stdout.write(text)
    else:
        args.output.write_text(text)
        print(f"wrote {args.output}")
    return 0


def run_path(args: argparse.Namespace) -> int:
    print(args.dbc or dbc_path())
    return 0
