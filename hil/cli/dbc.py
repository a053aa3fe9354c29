"""``hil dbc``: the CAN database — bus load, protocol document, path."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

from hil.wire import protocol_doc
from hil.wire.busload import format_table, load_table, total_load
from hil.wire.codec import FrameCodec
from hil.wire.database import DatabaseError, dbc_path

LOAD_LIMIT = 0.5
"""Design rule: worst-case load of the 1 kHz schedule at most 50% of the bus."""


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("dbc", help="the CAN database: bus load, protocol document")
    parser.add_argument("--dbc", type=Path, default=None, help="DBC file (default: the rig's)")
    sub = parser.add_subparsers(dest="dbc_command", metavar="ACTION")
    sub.required = True

    load = sub.add_parser("load", help="worst-case bus load of the cyclic schedule, per message and total")
    load.add_argument("-b", "--bitrate", type=int, default=1_000_000, help="nominal bitrate [bit/s]")
    load.add_argument("--fd", action="store_true", help="send the same frames as CAN FD frames")
    load.add_argument("--data-bitrate", type=int, default=None, help="CAN FD data-phase bitrate [bit/s]")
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
    try:
        codec = _codec(args)
        rows = load_table(
            codec,
            bitrate=args.bitrate,
            control_period_s=args.period,
            fd=args.fd,
            data_bitrate=args.data_bitrate,
            lockstep=args.lockstep,
        )
    except (DatabaseError, ValueError) as exc:
        print(f"hil dbc load: {exc}", file=sys.stderr)
        return 2
    total = total_load(rows)
    if args.json:
        report = {
            "bitrate": args.bitrate,
            "fd": args.fd,
            "data_bitrate": args.data_bitrate,
            "control_period_s": args.period,
            "total_load": total,
            "rows": [asdict(r) for r in rows],
        }
        print(json.dumps(report, indent=2))
    else:
        kind = "CAN FD" if args.fd else "classic CAN"
        print(
            f"{kind}, {args.bitrate} bit/s"
            + (f", data {args.data_bitrate} bit/s" if args.fd else "")
            + f", control period {args.period * 1e3:g} ms"
            + (", lockstep" if args.lockstep else "")
        )
        print(format_table(rows, bitrate=args.bitrate, markdown=args.markdown))
        # Both framings: the nodes send either (`--fd` on both selects CAN FD frames of the same layouts).
        data_bitrate = args.data_bitrate or 2_000_000
        other = load_table(
            codec,
            bitrate=args.bitrate,
            control_period_s=args.period,
            fd=not args.fd,
            data_bitrate=args.data_bitrate if args.fd else data_bitrate,
            lockstep=args.lockstep,
        )
        print(
            (
                "the same frames as classic CAN"
                if args.fd
                else f"the same frames as CAN FD (nodes' --fd), data {data_bitrate} bit/s"
            )
            + f": {100 * total_load(other):.3f}%"
        )
    if args.check and total > LOAD_LIMIT:
        print(f"hil dbc load: worst-case load {total:.1%} exceeds {LOAD_LIMIT:.0%}", file=sys.stderr)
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
