"""The ``hil`` command: one subcommand per module in this package.

Each subcommand module exposes ``register(subparsers)``, which adds its parser and
sets ``func`` to a callable ``run(args) -> int``. Only the subcommand being run is
imported (``hil controller`` must not load the plant, scipy or the analysis); ``hil --help``
and a command line without a subcommand import them all for the listing.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# Subcommand modules, in the order ``hil --help`` lists them.
SUBCOMMANDS: tuple[str, ...] = (
    "run",
    "monitor",
    "replay",
    "controller",
    "dbc",
    "bench",
    "vcan",
    "design",
    "sim",
    "compare",
    "results",
    "campaign",
    "fiu",
    "fuzz",
    "truth",
)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``hil`` parser; with ``command``, only that subcommand's module is imported.

    The other subcommands are then bare names (their choices still show in a usage error).
    """
    parser = argparse.ArgumentParser(
        prog="hil",
        description="Hardware-in-the-loop rig for a triple-redundant electro-hydraulic rudder.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    for name in SUBCOMMANDS:
        if command is None or name == command:
            importlib.import_module(f"hil.cli.{name}").register(subparsers)
        else:
            subparsers.add_parser(name)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    arguments = list(sys.argv[1:] if argv is None else argv)
    # The top level has no options but --help, so a subcommand, when given, comes first.
    command = arguments[0] if arguments and arguments[0] in SUBCOMMANDS else None
    parser = build_parser(command)
    args = parser.parse_args(arguments)
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
