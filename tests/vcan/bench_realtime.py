"""Benchmark, not a test: the realtime loop in the VM at several rates, recorded by candump and by
can.logger in alternating rounds, with the VM's bare-loop floor in the same run. It prints both nodes'
timing and asserts nothing (rates belong to benchmarks).

Not collected with the tier (the file name is not ``test_*.py``); name it to run it, with the designs
the rates need saved on the host (``HIL_VCAN_DESIGN_DIR``, as ``tools/run_vcan_tier.py`` saves them)::

    .venv/bin/python tools/run_vcan_tier.py tests/vcan/bench_realtime.py -k rates

``HIL_VCAN_BENCH_RUNS`` lists the runs of a round as ``RATE:RECORDER[:no-truth]`` (default
``DEFAULT_RUNS``: ``none`` at 50 Hz with 5 ms substeps, as the kill test runs, ``paper`` at 125 and 250 Hz
with 1 ms substeps, each recorded by candump and by can.logger); a design not saved there is computed in
the guest (a minute each). ``HIL_VCAN_BENCH_ROUNDS`` rounds (default 1), every other one in reverse
order. The runs write their files in the guest's own ``/tmp`` (pytest's ``tmp_path``: a tmpfs; the shared
folder is 9p, where every write of the truth journal or the candump log is a round trip to the host),
and each run's folder is copied to ``$HIL_VCAN_RWDIR/vcan-bench/`` (the host's ``runs/``) after it.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import pytest

from tests.vcan.test_two_process_loop import (
    TIMEOUT_S,
    VM_50HZ,
    VM_125HZ,
    VM_250HZ,
    RealtimeLoop,
    _no_process_outlives_its_test,  # noqa: F401 (autouse: no process outlives its test)
    print_bare_loop_floor,
    run_realtime,
)

pytestmark = [pytest.mark.vcan, pytest.mark.timeout(20 * TIMEOUT_S)]

LOOPS: dict[str, RealtimeLoop] = {
    "50": VM_50HZ,
    "125": VM_125HZ,
    "250": VM_250HZ,
}
#: ``RATE:RECORDER[:no-truth]`` entries, each run once a round, in order (reversed every other round).
DEFAULT_RUNS = "50:candump,50:can.logger,125:candump,125:can.logger,250:candump,250:can.logger"


def test_rates_and_recorders_side_by_side(vcan_channel: str, tmp_path: Path) -> None:
    entries = os.environ.get("HIL_VCAN_BENCH_RUNS", DEFAULT_RUNS).split(",")
    rounds = int(os.environ.get("HIL_VCAN_BENCH_ROUNDS", "1"))
    # Copied after each run where the host can read them (the guest's /tmp is thrown away).
    rw = os.environ.get("HIL_VCAN_RWDIR")
    keep = Path(rw, "vcan-bench", time.strftime("%Y%m%dT%H%M%S")) if rw else None
    lines = []
    for k in range(rounds):
        for entry in entries if k % 2 == 0 else entries[::-1]:
            rate, recorder, *variant = entry.split(":")
            truth = "no-truth" not in variant
            run_dir = tmp_path / f"{k}-{entry.replace(':', '-')}"
            run_dir.mkdir(parents=True)
            run = run_realtime(vcan_channel, run_dir, LOOPS[rate], recorder=recorder, truth=truth)
            if keep is not None:
                shutil.copytree(run_dir, keep / run_dir.name)
            ctrl = run.controller
            theta = f"last theta {run.truth['theta'][-1]:.5f} rad" if truth else "no truth"
            lines.append(
                f"{run.report()}{'' if truth else ' (emulator --no-truth)'}\n[vcan tier]   controller exit "
                f"{run.controller_exit}, stop {ctrl['stop_reason']!r}; ticks + skipped {ctrl['ticks']} + "
                f"{ctrl['timing']['skipped_ticks']} of {run.expected_ticks}; {theta}; in "
                f"{keep or tmp_path}/{run_dir.name}"
            )
        print_bare_loop_floor()
    print("\n[vcan tier] ===== bench summary =====\n" + "\n".join(lines))
    print_bare_loop_floor()
