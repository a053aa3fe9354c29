"""Campaign throughput, serial in process against a local cluster, in alternating rounds.

``python -m hil.campaign.bench --rigs 250 --rounds 2 --workers 2`` runs the packaged
``montecarlo`` campaign (paper scenario, hil results' tolerances, every law) cut to
``--rigs`` draws per law, serial then on the local cluster, ``--rounds`` times, and prints
rig-seconds simulated per wall second, the scheduling overhead
(``1 - task compute / (wall x workers)``), the mean cost of one task, and the projection
to N workers from those measured costs.  Numbers only: a benchmark, not a test.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import statistics
import tempfile
from pathlib import Path
from typing import Any

from hil.campaign.execute import run_campaign
from hil.campaign.model import load_campaign
from hil.campaign.plan import build_plan


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _steal_ticks() -> int:
    """Cumulative CPU steal ticks of the host (/proc/stat), 0 where unknown."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
        return int(fields[8])
    except (OSError, IndexError, ValueError):
        return 0


def _total_ticks() -> int:
    try:
        return sum(int(v) for v in Path("/proc/stat").read_text().splitlines()[0].split()[1:])
    except (OSError, ValueError):
        return 0


def measure(rigs: int, rounds: int, workers: int, campaign_name: str = "montecarlo") -> dict[str, Any]:
    """Alternate serial and local-cluster runs of ``campaign_name`` cut to ``rigs`` draws; returns every round."""
    base = load_campaign(campaign_name)
    campaign = dataclasses.replace(base, draws=rigs)
    plan = build_plan(campaign)
    rig_s = plan.rig_seconds()
    out: dict[str, Any] = {
        "campaign": campaign_name,
        "rigs_per_law": rigs,
        "runs": plan.n_runs,
        "batches": len(plan.batches),
        "batch_size": campaign.batch_size,
        "rig_s": rig_s,
        "workers": workers,
        "cpu": _cpu_model(),
        "cpus": os.cpu_count(),
        "rounds": [],
    }
    for r in range(rounds):
        for mode in ("serial", "cluster"):
            steal0, total0 = _steal_ticks(), _total_ticks()
            with tempfile.TemporaryDirectory(prefix="hil-campaign-bench-") as tmp:
                s = run_campaign(
                    campaign, tmp, workers=workers if mode == "cluster" else None, progress=False, log=lambda _s: None
                )
            dt = _total_ticks() - total0
            steal = (_steal_ticks() - steal0) / dt if dt > 0 else float("nan")
            n_tasks = len(s.executed_batches)
            per_task = s.compute_s / n_tasks
            overhead_per_task = max(s.wall_s * s.n_workers - s.compute_s, 0.0) / n_tasks
            row = {
                "round": r + 1,
                "mode": mode,
                "wall_s": s.wall_s,
                "startup_s": s.startup_s,
                "compute_s": s.compute_s,
                "n_workers": s.n_workers,
                "rig_s_per_s": rig_s / s.wall_s,
                "overhead": s.overhead,
                "task_s": per_task,
                "overhead_per_task_s": overhead_per_task,
                "steal": steal,
            }
            out["rounds"].append(row)
            print(
                f"round {r + 1} {mode:7s}: {s.wall_s:7.1f} s wall (+{s.startup_s:.1f} s start), "
                f"{row['rig_s_per_s']:6.2f} rig-s/s, {s.n_workers} worker(s), overhead {s.overhead * 100:5.1f} %, "
                f"task {per_task:.3f} s, steal {steal * 100:.1f} %",
                flush=True,
            )
    # one core's cost of a task: the serial rounds' (a cluster worker shares its core with the others here);
    # what a task costs beyond its compute: the cluster rounds'
    task_s = statistics.median(x["task_s"] for x in out["rounds"] if x["mode"] == "serial")
    over_s = statistics.median(x["overhead_per_task_s"] for x in out["rounds"] if x["mode"] == "cluster")
    rig_s_per_task = rig_s / len(plan.batches)
    out["projection"] = {str(n): n * rig_s_per_task / (task_s + over_s) for n in (1, 2, 8, 32, 128)}
    out["task_s"], out["overhead_per_task_s"], out["rig_s_per_task"] = task_s, over_s, rig_s_per_task
    print(
        f"per task: {task_s:.3f} s compute, {over_s * 1e3:.1f} ms overhead, {rig_s_per_task:.1f} rig-s; "
        "projection (rig-s/s on N workers, one core each): "
        + ", ".join(f"N={n}: {v:.1f}" for n, v in out["projection"].items())
    )
    print(f"CPU: {out['cpu']} ({out['cpus']} cores)")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hil.campaign.bench", description=__doc__)
    parser.add_argument("--rigs", type=int, default=250, help="draws per law (the packaged campaign has 10,000)")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--campaign", default="montecarlo")
    parser.add_argument("--json", type=Path, default=None, help="write every round here")
    args = parser.parse_args(argv)
    result = measure(args.rigs, args.rounds, args.workers, args.campaign)
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
