"""In-process campaigns: rows, determinism, the idempotent writer, resume, replay and the report."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import pytest

from hil.campaign import Campaign, CampaignError, build_plan
from hil.campaign.execute import CampaignSummary, replay_run, run_batch_spec, run_campaign
from hil.campaign.model import METRIC_NAMES
from hil.campaign.results import ResultsWriter, parameter_columns, read_rows
from hil.cli import main

from .conftest import DATA, rows_by_key


def test_rows_hold_inputs_metrics_and_verdicts(tiny: Campaign, tiny_serial: dict[str, dict[str, Any]]) -> None:
    assert len(tiny_serial) == tiny.n_runs
    plan = {r.key: r for r in build_plan(tiny).runs()}
    assert tiny_serial.keys() == plan.keys()
    for key, row in tiny_serial.items():
        run = plan[key]
        assert row["ch1_kqx"] == run.params.channels[0].kqx and row["rudder_inertia"] == run.params.rudder.inertia
        assert (row["law"], row["fault"], row["seed"], row["draw"]) == (run.law, run.fault, run.seed, run.draw)
        assert all(row[m] is not None for m in METRIC_NAMES if m != "settling_time_s")
        assert row["verdict"] == ("pass" if row["peak_force_spread_N"] <= 12000.0 else "fail")
    assert all(c in next(iter(tiny_serial.values())) for c in parameter_columns())
    # the laws differ on the same rigs, and both verdicts occur (the criterion can fail)
    verdicts = {r["verdict"] for r in tiny_serial.values()}
    assert verdicts == {"pass", "fail"}


def test_injected_faults_reach_the_plant_and_the_sensors(tiny_serial: dict[str, dict[str, Any]]) -> None:
    for law in ("none", "paper"):
        base = tiny_serial[f"paper/{law}/none/s7/d0"]
        bias = tiny_serial[f"paper/{law}/null-bias/s7/d0"]
        noisy = tiny_serial[f"paper/{law}/noisy-position/s7/d0"]
        assert bias["fault_current_A"] is not None and base["fault_current_A"] is None
        # the null bias starts after t = 10 ms and moves the forces; noise on one position sensor does too
        assert bias["rms_force_spread_N"] != base["rms_force_spread_N"]
        assert noisy["mean_abs_di_dt_A_s"] != base["mean_abs_di_dt_A_s"]


def test_serial_runs_repeat_bit_for_bit(tiny: Campaign, tiny_serial: dict[str, dict[str, Any]], tmp_path: Path) -> None:
    run_campaign(tiny, tmp_path, progress=False)
    assert rows_by_key(tmp_path) == tiny_serial


def test_writer_keeps_one_row_per_run_key(tiny: Campaign, tmp_path: Path) -> None:
    plan = build_plan(tiny)
    result = run_batch_spec(plan.batches[0])
    writer = ResultsWriter(tmp_path, tiny, resume=False, n_batches=len(plan.batches))
    assert writer.write(0, result["rows"]) == len(result["rows"])
    assert writer.write(0, result["rows"]) == 0  # a retried task delivering the same batch again
    again = ResultsWriter(tmp_path, tiny, resume=True, n_batches=len(plan.batches))
    assert again.write(0, result["rows"]) == 0
    assert len(read_rows(tmp_path)) == len(result["rows"])


def test_existing_results_need_resume_and_the_same_file(
    tiny: Campaign, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run_campaign(tiny, tmp_path, progress=False)
    with pytest.raises(CampaignError, match="already holds results"):
        run_campaign(tiny, tmp_path, progress=False)
    other = dataclasses.replace(tiny, text=tiny.text + "\n# changed\n")
    with pytest.raises(CampaignError, match="different campaign file"):
        run_campaign(other, tmp_path, progress=False, resume=True)
    assert main(["campaign", "run", str(DATA / "tiny.toml"), "--out", str(tmp_path), "--serial", "--quiet"]) == 2
    assert "pass --resume" in capsys.readouterr().err


class _Interrupt(KeyboardInterrupt):
    pass


def test_interrupted_campaign_resumes_without_duplicates_or_recomputation(
    tiny: Campaign, tiny_serial: dict[str, dict[str, Any]], tmp_path: Path
) -> None:
    first: list[int] = []

    def stop_after_two(batch: int, summary: CampaignSummary) -> None:
        first.append(batch)
        if len(first) == 2:
            raise _Interrupt

    with pytest.raises(_Interrupt):
        run_campaign(tiny, tmp_path, progress=False, on_batch=stop_after_two)
    parts = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in (tmp_path / "results").glob("*.parquet")}
    assert len(parts) == 2
    done = {r["run_key"] for r in read_rows(tmp_path)}

    summary = run_campaign(tiny, tmp_path, progress=False, resume=True)
    assert summary.skipped_runs == len(done)
    assert not set(summary.executed_batches) & set(first)
    assert sorted(first + summary.executed_batches) == list(range(summary.n_batches))
    for p, (mtime, data) in parts.items():  # the finished batches were not rewritten
        assert (p.stat().st_mtime_ns, p.read_bytes()) == (mtime, data)
    assert rows_by_key(tmp_path) == tiny_serial
    # a resume of a finished campaign runs nothing
    assert run_campaign(tiny, tmp_path, progress=False, resume=True).executed_batches == []


def test_replay_alone_matches_the_batched_row(tiny: Campaign, tiny_serial: dict[str, dict[str, Any]]) -> None:
    for key in ("paper/paper/null-bias/s7/d2", "paper/none/noisy-position/s7/d1"):
        _, metrics = replay_run(tiny, key)
        row = tiny_serial[key]
        for m in ("peak_force_spread_N", "final_force_spread_N", "tracking_rms_rad", "peak_current_A"):
            assert math.isclose(metrics[m], row[m], rel_tol=1e-6, abs_tol=1e-9), (key, m, metrics[m], row[m])
        assert metrics["verdict"] == row["verdict"]
    with pytest.raises(CampaignError, match="no run with key"):
        replay_run(tiny, "paper/paper/none/s99/d0")


def test_report_has_pass_rates_figures_and_replay_commands(
    tiny: Campaign, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    assert main(["campaign", "run", str(DATA / "tiny.toml"), "--out", str(out), "--serial", "--quiet"]) == 0
    assert main(["campaign", "report", str(out), "--worst", "3"]) == 0
    text = (out / "report.md").read_text()
    rows = read_rows(out)
    n_pass = sum(r["verdict"] == "pass" for r in rows)
    assert f"{n_pass} pass" in text
    none_rows = [r for r in rows if r["law"] == "none" and r["fault"] == "none"]
    n = sum(r["verdict"] == "pass" for r in none_rows)
    assert f"| none | {n}/{len(none_rows)} " in text
    for png in ("campaign-pass-rate.png", "campaign-spreads.png"):
        assert (out / "img" / png).stat().st_size > 1000
        assert f"img/{png}" in text
    worst = [line for line in text.splitlines() if "hil campaign replay" in line]
    assert len(worst) == 3
    failing = [r for r in rows if r["verdict"] != "pass"]
    assert failing and failing[0]["run_key"] in text
    key = worst[0].split("`hil campaign replay ")[1].split("`")[0].split()[-1].strip("'")
    capsys.readouterr()
    assert main(["campaign", "replay", str(out), key]) == 0
    assert key in capsys.readouterr().out


def test_report_of_a_folder_without_results_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["campaign", "report", str(tmp_path)]) == 2
    assert "not a campaign results folder" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--workers", "0"], "--workers must be >= 1"),
        (["--scheduler", "127.0.0.1:8786"], "--scheduler must be an address like tcp://"),
    ],
)
def test_bad_run_flags_exit_2(
    flags: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["campaign", "run", "smoke", "--out", str(tmp_path), *flags]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not (tmp_path / "results").exists()


def test_every_fault_kind_in_the_batch_matches_its_single_rig_replay(tmp_path: Path) -> None:
    from hil.campaign import load_campaign

    campaign = load_campaign(DATA / "every_fault.toml")
    assert len(build_plan(campaign).batches) == 1  # all kinds stepped together in one BatchPlant
    run_campaign(campaign, tmp_path, progress=False)
    rows = rows_by_key(tmp_path)
    assert len(rows) == 9
    base = rows["paper/paper/none/s5/d0"]
    for key, row in rows.items():
        # Every fault moves the forces away from the fault-free run, but a bias of the rudder angle
        # sensor: the laws' observers read the pistons and load cells, the RVDT feeds the health
        # monitor (a common offset of every channel, which fails none).
        if row["fault"] not in ("none", "rudder-bias"):
            assert row["rms_force_spread_N"] != base["rms_force_spread_N"], key
        _, replay = replay_run(campaign, key)
        for m in (
            "peak_force_spread_N",
            "rms_force_spread_N",
            "final_force_spread_N",
            "tracking_rms_rad",
            "mean_abs_di_dt_A_s",
        ):
            assert math.isclose(replay[m], row[m], rel_tol=1e-6, abs_tol=1e-9), (key, m, replay[m], row[m])


def test_the_health_monitor_acts_in_campaign_runs_and_criteria_bound_detection(tmp_path: Path) -> None:
    """A silent channel is failed by the rig's monitor (its feedback missing for the monitor's
    window), counted, and timed from the fault's start; the fault-free run fails nothing and, with no
    fault, has no detection time: the criterion says so."""
    from hil.campaign import load_campaign

    campaign = load_campaign(DATA / "detection.toml")
    run_campaign(campaign, tmp_path, progress=False)
    rows = rows_by_key(tmp_path)
    silent = rows["paper/none/silent-2/s3/d0"]
    healthy = rows["paper/none/none/s3/d0"]
    assert silent["channels_failed"] == 1.0
    assert 0 < silent["detection_ticks"] <= 60, silent["detection_ticks"]
    assert silent["verdict"] == "pass", silent["reasons"]
    assert healthy["channels_failed"] == 0.0
    assert healthy["detection_ticks"] is None or math.isnan(healthy["detection_ticks"])
    assert healthy["verdict"] == "fail" and "detection_ticks undefined" in healthy["reasons"]
    _, replay = replay_run(campaign, "paper/none/silent-2/s3/d0")
    assert replay["detection_ticks"] == silent["detection_ticks"] and replay["channels_failed"] == 1.0


def test_the_results_section_is_the_campaign_report_with_its_figures_beside_the_page(tmp_path: Path) -> None:
    from hil.analysis.report import ReportConfig
    from hil.campaign.report import results_section

    config = ReportConfig(
        out=tmp_path / "docs" / "results.md", img_dir=tmp_path / "docs" / "img", data_dir=tmp_path / "runs"
    )
    config.img_dir.mkdir(parents=True)
    text = results_section(config, str(DATA / "tiny.toml"))
    assert text.startswith("Made by `hil campaign run ") and "### Campaign `tiny`" in text
    for png in ("campaign-pass-rate.png", "campaign-spreads.png"):
        assert f"](img/{png})" in text and (config.img_dir / png).stat().st_size > 0
    assert "paper/none/null-bias/s7/d0" in text or "paper/paper/" in text, "the worst runs are listed"
