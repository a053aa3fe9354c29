"""The command latency in plant substeps: one meaning for ``hil sim``, lockstep runs and the flags.

A command latency of ``L`` substeps: period ``k`` holds the command computed from sample ``k-1``
over its substeps ``0..L-1`` and the one computed from sample ``k`` from substep ``L`` on
(docs/model.md, "Command latency"). Realtime, the emulator applies each command at the substep
after its arrival instead, and measures the latency it sees. No numba here: ``--help`` stays fast.
"""

from __future__ import annotations

import argparse
import math

from hil.node_cli import whole_number_type
from hil.params import DEFAULT_COMMAND_LATENCY_S

#: The plant's default integration substep [s].
DEFAULT_SUBSTEP_S = 1e-4


def latency_substeps(latency_s: float, substep_s: float = DEFAULT_SUBSTEP_S) -> int:
    """A latency [s] in whole substeps, rounded up (a command is applied at a substep boundary)."""
    if not (latency_s >= 0.0 and substep_s > 0.0):
        raise ValueError(f"latency must be >= 0 s and substep > 0 s, got {latency_s!r}, {substep_s!r}")
    return math.ceil(latency_s / substep_s - 1e-9)


def default_latency_substeps(substep_s: float = DEFAULT_SUBSTEP_S) -> int:
    """:data:`hil.params.DEFAULT_COMMAND_LATENCY_S` (the realtime rig's measured p99) in substeps."""
    return latency_substeps(DEFAULT_COMMAND_LATENCY_S, substep_s)


_substeps = whole_number_type("substeps", 0, "0 substeps")
"""A count of substeps >= 0 (argparse type)."""


def add_command_latency_argument(parser: argparse.ArgumentParser | argparse._ArgumentGroup, *, what: str) -> None:
    """``--command-latency L`` (substeps; default None: :func:`default_latency_substeps` of the run's substep)."""
    parser.add_argument(
        "--command-latency",
        type=_substeps,
        default=None,
        metavar="SUBSTEPS",
        help=f"{what}: plant substeps from a sample to the command computed from it being applied; the "
        "period's first L substeps hold the previous command (default: the realtime rig's measured p99, "
        f"{DEFAULT_COMMAND_LATENCY_S * 1e6:g} us, rounded up to substeps: "
        f"{default_latency_substeps()} at 100 us; 0: none)",
    )


def resolve_command_latency(value: int | None, substep_s: float = DEFAULT_SUBSTEP_S) -> int:
    """The flag's value, or the default for ``substep_s``."""
    return default_latency_substeps(substep_s) if value is None else value
