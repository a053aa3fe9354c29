"""``hil campaign``: plan, run and report fault and tolerance campaigns (docs/campaign.md)."""

from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path
from typing import Any


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "campaign",
        help="run fault and tolerance campaigns on Dask (plan, run, report, replay)",
        description="Campaigns: scenarios x laws x parameter draws x fault injections x seeds, one Parquet row "
        "per run. FILE_OR_NAME is a TOML file or a packaged campaign (smoke, ...).",
    )
    sub = parser.add_subparsers(dest="campaign_command", metavar="ACTION")
    sub.required = True

    plan = sub.add_parser("plan", help="how many runs and batches, and an estimate of the time")
    plan.add_argument("campaign", metavar="FILE_OR_NAME")
    plan.add_argument("--no-estimate", action="store_true", help="skip the short calibration run")
    plan.set_defaults(func=run_plan)

    run = sub.add_parser("run", help="run every batch, writing the rows as they finish")
    run.add_argument("campaign", metavar="FILE_OR_NAME")
    run.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder (Parquet dataset)")
    where = run.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="local cluster of N worker processes on 127.0.0.1 (default: the CPU count)",
    )
    where.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="an existing Dask scheduler")
    where.add_argument("--serial", action="store_true", help="in this process, no Dask")
    run.add_argument("--resume", action="store_true", help="skip the runs already written in DIR")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=run_run)

    report = sub.add_parser("report", help="Markdown + PNG figures from a results folder")
    report.add_argument("out", type=Path, metavar="DIR")
    report.add_argument("--worst", type=int, default=10, help="worst runs listed (default 10)")
    report.add_argument(
        "--results-md", type=Path, metavar="FILE", help="also write the fault matrix into FILE's 'Fault matrix' section"
    )
    report.set_defaults(func=run_report)

    replay = sub.add_parser("replay", help="run one campaign run alone in the single-rig closed loop of hil sim")
    replay.add_argument("out", type=Path, metavar="DIR")
    replay.add_argument("key", metavar="RUN_KEY")
    replay.add_argument("--csv", type=Path, default=None, help="write the sampled signals here")
    replay.set_defaults(func=run_replay)


def _fail(exc: Exception) -> int:
    print(f"hil campaign: {exc}", file=sys.stderr)
    return 2


def run_plan(args: argparse.Namespace) -> int:
    from hil.campaign import CampaignError, build_plan, load_campaign
    from hil.campaign.estimate import estimate

    try:
        campaign = load_campaign(args.campaign)
        plan = build_plan(campaign)
    except CampaignError as exc:
        return _fail(exc)
    print(
        f"campaign {campaign.name}: {plan.n_runs} runs = {len(campaign.scenarios)} scenarios x "
        f"{len(campaign.laws)} laws x {campaign.draws} draws x {len(campaign.faults)} faults x "
        f"{len(campaign.seeds)} seeds"
    )
    print(f"{len(plan.batches)} batches of up to {campaign.batch_size} rigs; {plan.rig_seconds():.1f} rig-s simulated")
    if not args.no_estimate:
        est = estimate(plan)
        cpus = os.cpu_count() or 1
        print(
            f"estimate: {est.serial_s:.1f} s serial ({est.s_per_rig_s * 1e3:.1f} ms per rig-s, measured on "
            f"{est.calibration_rigs} rigs here), {est.on_workers(cpus):.1f} s on {cpus} workers"
        )
    return 0


def run_run(args: argparse.Namespace) -> int:
    from hil.campaign import CampaignError, load_campaign
    from hil.campaign.execute import run_campaign

    if args.workers is not None and args.workers < 1:
        return _fail(ValueError(f"--workers must be >= 1, got {args.workers}"))
    if args.scheduler is not None and not args.scheduler.startswith(("tcp://", "tls://", "inproc://")):
        return _fail(ValueError(f"--scheduler must be an address like tcp://127.0.0.1:8786, got {args.scheduler!r}"))
    workers = None if (args.serial or args.scheduler) else (args.workers or os.cpu_count() or 1)
    # a TERM (a job runner stopping us) ends the campaign like Ctrl-C: the cluster is closed, the rows kept
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        campaign = load_campaign(args.campaign)
        summary = run_campaign(
            campaign, args.out, workers=workers, scheduler=args.scheduler, resume=args.resume, progress=not args.quiet
        )
    except CampaignError as exc:
        return _fail(exc)
    except KeyboardInterrupt:
        print(
            f"hil campaign: interrupted; the finished batches are in {args.out}: continue with --resume",
            file=sys.stderr,
        )
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
    print(
        f"{summary.written_runs} runs written, {summary.skipped_runs} already there, "
        f"{len(summary.executed_batches)} batches in {summary.wall_s:.1f} s on {summary.n_workers} worker(s); "
        f"scheduling overhead {summary.overhead * 100:.1f} %"
    )
    print(f"results: {args.out}/results  (report: hil campaign report {args.out})")
    return 0


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def run_report(args: argparse.Namespace) -> int:
    from hil.campaign import CampaignError
    from hil.campaign.report import write_fault_matrix, write_report

    try:
        path = write_report(args.out, worst=args.worst)
        if args.results_md is not None:
            print(f"fault matrix: {write_fault_matrix(args.out, args.results_md)}")
    except CampaignError as exc:
        return _fail(exc)
    print(f"report: {path}")
    return 0


def run_replay(args: argparse.Namespace) -> int:
    from hil.campaign import CampaignError
    from hil.campaign.execute import replay_run
    from hil.campaign.results import load_results_campaign

    try:
        campaign = load_results_campaign(args.out)
        result, metrics = replay_run(campaign, args.key)
    except CampaignError as exc:
        return _fail(exc)
    if result is not None and args.csv is not None:
        result.write_csv(args.csv)
    for key, value in metrics.items():
        print(f"{key:24s} {value:.6g}" if isinstance(value, float) else f"{key:24s} {value}")
    return 0
