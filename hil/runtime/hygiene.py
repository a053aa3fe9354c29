"""Real-time hygiene where the OS allows it; each measure optional and reported."""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
from dataclasses import dataclass, field

MCL_CURRENT, MCL_FUTURE = 1, 2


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
    fifo_priority: int | None = None,
    cpu: int | None = None,
    lock_memory: bool = False,
) -> HygieneReport:
    """Apply the requested measures to the calling process.

    Parameters
    ----------
    freeze_gc : bool
        ``gc.collect(); gc.freeze(); gc.disable()``: no collector pauses inside the loop
        (the loop allocates little; :func:`release_gc` re-enables it at the end).
    fifo_priority : int, optional
        SCHED_FIFO priority (1..99); needs CAP_SYS_NICE / root.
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
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo_priority))
            report.applied["sched"] = f"SCHED_FIFO {fifo_priority}"
        except (OSError, AttributeError) as exc:
            report.refused["sched"] = str(exc)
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


def release_gc() -> None:
    """Undo the GC part of :func:`apply_hygiene`."""
    gc.enable()
    gc.unfreeze()
