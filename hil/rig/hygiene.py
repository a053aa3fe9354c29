"""Real-time hygiene of a node's process where the OS allows it; each measure optional and reported.

Both nodes (``hil controller``, ``plant-emulator``, and ``hil run`` for both) take the same options
(:func:`add_realtime_arguments`) and apply them before their clock starts (:func:`apply_hygiene`):

* the garbage collector frozen and disabled in the loop (default on);
* ``SCHED_FIFO`` for the loop's thread: by default (``--fifo auto``) at
  :data:`DEFAULT_FIFO_PRIORITY` wherever the process may (root, or an ``RLIMIT_RTPRIO`` that allows
  it), else normal scheduling with the reason printed; ``--fifo PRIO`` asks for a priority,
  ``--fifo off`` keeps normal scheduling. Under normal scheduling the loop competes with every other
  task of a shared host for its core; measured side by side (``hil bench loop``, load 4.4 on 2 cores)
  it overran 15.7 % of its ticks against 0.01 % under ``SCHED_FIFO``;
* pinning to a CPU and locking the memory, when asked.
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import gc
import os
from dataclasses import dataclass, field
from typing import Literal

MCL_CURRENT, MCL_FUTURE = 1, 2

DEFAULT_FIFO_PRIORITY = 50
"""``SCHED_FIFO`` priority of ``--fifo auto`` (1..99): mid-range, as ros2_control's controller manager
takes by default: above every normally scheduled task, below the kernel's highest real-time threads."""

AUTO: Literal["auto"] = "auto"

FifoRequest = int | Literal["auto"] | None
"""``SCHED_FIFO`` at this priority (1..99), :data:`AUTO` (the default priority where permitted), or None (normal)."""


@dataclass
class HygieneReport:
    """What was applied (True), refused (reason) or not asked for (absent)."""

    applied: dict[str, str] = field(default_factory=dict)
    refused: dict[str, str] = field(default_factory=dict)

    def format(self) -> str:
        parts = [f"{k}: {v}" for k, v in self.applied.items()]
        parts += [f"{k}: not applied ({v})" for k, v in self.refused.items()]
        return "; ".join(parts) if parts else "none requested"


def apply_hygiene(
    *,
    freeze_gc: bool = True,
    fifo_priority: FifoRequest = None,
    cpu: int | None = None,
    lock_memory: bool = False,
) -> HygieneReport:
    """Apply the requested measures to the calling process.

    Parameters
    ----------
    freeze_gc : bool
        ``gc.collect(); gc.freeze(); gc.disable()``: no collector pauses inside the loop
        (the loop allocates little; :func:`release_gc` re-enables it at the end).
    fifo_priority : int, "auto" or None
        SCHED_FIFO priority (1..99) of the calling thread; needs root, CAP_SYS_NICE or an
        ``RLIMIT_RTPRIO`` that allows it (refused: reported, the run goes on). ``"auto"``:
        :data:`DEFAULT_FIFO_PRIORITY`. Processes and threads started afterwards get normal
        scheduling (``SCHED_RESET_ON_FORK``): only the loop runs real-time.
    cpu : int, optional
        Pin the process to this CPU.
    lock_memory : bool
        ``mlockall(MCL_CURRENT | MCL_FUTURE)``: no page faults from swapping.
    """
    report = HygieneReport()
    if freeze_gc:
        gc.collect()
        gc.freeze()
        gc.disable()
        report.applied["gc"] = f"frozen ({gc.get_freeze_count()} objects), disabled in loop"
    if fifo_priority is not None:
        priority = DEFAULT_FIFO_PRIORITY if fifo_priority == AUTO else int(fifo_priority)
        how = " (--fifo auto)" if fifo_priority == AUTO else ""
        try:
            policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
            os.sched_setscheduler(0, policy, os.sched_param(priority))
            report.applied["sched"] = f"SCHED_FIFO {priority}{how}"
        except (OSError, AttributeError) as exc:
            report.refused["sched"] = f"SCHED_FIFO {priority}{how}: {exc}; normal scheduling"
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            report.applied["affinity"] = f"CPU {cpu}"
        except (OSError, AttributeError, ValueError) as exc:
            report.refused["affinity"] = str(exc)
    if lock_memory:
        libc_name = ctypes.util.find_library("c")
        try:
            libc = ctypes.CDLL(libc_name or "libc.so.6", use_errno=True)
            if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
                raise OSError(ctypes.get_errno(), os.strerror(ctypes.get_errno()))
            report.applied["mlockall"] = "current and future pages"
        except OSError as exc:
            report.refused["mlockall"] = str(exc)
    return report


def apply_realtime_options(args: argparse.Namespace) -> HygieneReport:
    """:func:`apply_hygiene` with the options of :func:`add_realtime_arguments`, and say what it did
    (one line ``  real-time hygiene: ...`` on stdout, under the node's start line)."""
    report = apply_hygiene(
        freeze_gc=not args.no_gc_freeze, fifo_priority=args.fifo, cpu=args.cpu, lock_memory=args.mlockall
    )
    print(f"  real-time hygiene: {report.format()}", flush=True)
    return report


def release_gc() -> None:
    """Undo the GC part of :func:`apply_hygiene`."""
    gc.enable()
    gc.unfreeze()


def fifo_request(text: str) -> FifoRequest:
    """The argparse type of ``--fifo``: ``auto``, ``off`` or a priority 1..99 (else a usage error)."""
    word = text.strip().lower()
    if word == AUTO:
        return AUTO
    if word in ("off", "none", "no"):
        return None
    try:
        priority = int(word)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected auto, off or a priority 1..99, got {text!r}") from None
    if not 1 <= priority <= 99:
        raise argparse.ArgumentTypeError(f"SCHED_FIFO priorities are 1..99, got {priority}")
    return priority


def add_scheduling_arguments(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--fifo`` and ``--cpu``: how a loop is scheduled (the nodes' and ``hil bench loop``'s alike)."""
    parser.add_argument(
        "--fifo",
        type=fifo_request,
        default=AUTO,
        metavar="PRIO",
        help=f"SCHED_FIFO priority 1..99 of the loop, 'off' for normal scheduling, or 'auto' (default): "
        f"{DEFAULT_FIFO_PRIORITY} where the process may (root, or an rtprio limit), else normal, said at start",
    )
    parser.add_argument("--cpu", type=int, default=None, help="pin the loop to this CPU (reported)")


def add_realtime_arguments(parser: argparse.ArgumentParser) -> argparse._ArgumentGroup:
    """The real-time hygiene options of a node's loop (each applied before the clock starts, reported)."""
    rt = parser.add_argument_group("real-time hygiene (each optional, reported at start)")
    rt.add_argument("--no-gc-freeze", action="store_true", help="leave the garbage collector running in the loop")
    add_scheduling_arguments(rt)
    rt.add_argument("--mlockall", action="store_true", help="lock the process's memory")
    return rt


def hygiene_argv(args: argparse.Namespace) -> list[str]:
    """The options of :func:`add_realtime_arguments` (but ``--cpu``) as a node process's arguments."""
    fifo = args.fifo
    out = ["--fifo", "off" if fifo is None else str(fifo)]
    if args.no_gc_freeze:
        out.append("--no-gc-freeze")
    if args.mlockall:
        out.append("--mlockall")
    return out
