"""Campaign files and the plan: validation errors, the product, run keys and draws."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from hil.campaign import Campaign, CampaignError, build_plan, load_campaign, packaged_campaigns, parse_campaign
from hil.campaign.plan import draw_fault
from hil.cli import main

from .conftest import DATA

BAD = sorted((DATA / "bad").glob("*.toml"))


def _expected(path: Path) -> tuple[str, str]:
    text = path.read_text()
    key = re.search(r"^# expect-key: ?(.*)$", text, re.M)
    reason = re.search(r"^# expect-reason: (.*)$", text, re.M)
    assert key is not None and reason is not None, f"{path.name} lacks its expect lines"
    return key.group(1).strip(), reason.group(1).strip()


@pytest.mark.parametrize("path", BAD, ids=[p.stem for p in BAD])
def test_bad_campaign_gives_one_line_naming_file_and_key_and_exit_2(
    path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    key, reason = _expected(path)
    assert main(["campaign", "plan", str(path), "--no-estimate"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, lines
    prefix = f"hil campaign: {path}: {key}: " if key else f"hil campaign: {path}: "
    assert lines[0].startswith(prefix), lines[0]
    assert reason in lines[0]
    with pytest.raises(CampaignError) as info:
        load_campaign(path)
    assert isinstance(info.value, ValueError)
    assert (info.value.file, info.value.key) == (str(path), key)


def test_missing_file_and_unknown_name_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["campaign", "plan", str(tmp_path / "absent.toml"), "--no-estimate"]) == 2
    assert main(["campaign", "plan", "no_such_campaign", "--no-estimate"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "cannot read" in err[0] and "no packaged campaign" in err[1] and "smoke" in err[1]


def test_packaged_campaigns_load_and_smoke_is_small() -> None:
    names = packaged_campaigns()
    assert "smoke" in names
    for name in names:
        assert load_campaign(name).n_runs > 0
    smoke = load_campaign("smoke")
    assert smoke.n_runs <= 200
    assert build_plan(smoke).n_runs == smoke.n_runs


def test_plan_is_the_full_product_with_unique_keys(tiny: Campaign) -> None:
    plan = build_plan(tiny)
    runs = list(plan.runs())
    assert len(runs) == 2 * 3 * 3 * 1 == tiny.n_runs
    assert len({r.key for r in runs}) == len(runs)
    combos = {(r.scenario, r.law, r.fault, r.seed, r.draw) for r in runs}
    assert len(combos) == len(runs)
    assert all(len(b.runs) <= tiny.batch_size for b in plan.batches)
    assert all(len({(r.scenario, r.law) for r in b.runs}) == 1 for b in plan.batches)
    assert [b.index for b in plan.batches] == list(range(len(plan.batches)))


def test_draws_depend_on_the_run_not_on_the_batching(tiny: Campaign) -> None:
    a = {r.key: r for r in build_plan(tiny).runs()}
    b = {r.key: r for r in build_plan(dataclasses.replace(tiny, batch_size=1)).runs()}
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].params == b[k].params and a[k].fault_table == b[k].fault_table
    runs = list(a.values())
    # one rig per (seed, draw), shared by every law and fault case; different draws differ
    by_draw: dict[tuple[int, int], set[object]] = {}
    for r in runs:
        by_draw.setdefault((r.seed, r.draw), set()).add(r.params)
    assert all(len(v) == 1 for v in by_draw.values())
    assert len({next(iter(v)) for v in by_draw.values()}) == tiny.draws


def test_fault_ranges_are_drawn_within_bounds_and_repeat(tiny: Campaign) -> None:
    case = next(c for c in tiny.faults if c.name == "null-bias")
    values = [draw_fault(case, 7, d) for d in range(50)]
    assert all(-2e-3 <= v["current_A"] <= 2e-3 and 0.01 <= v["start_s"] <= 0.03 for v in values)
    assert len({v["current_A"] for v in values}) == 50
    assert draw_fault(case, 7, 3) == values[3]
    assert values[0]["channel"] == 3 and values[0]["kind"] == "valve_null_bias"


def test_channel_list_expands_into_cases() -> None:
    text = """
scenarios = ["paper"]
[[fault]]
name = "jam"
kind = "valve_jam"
channel = [1, 2, 3]
"""
    c = parse_campaign(text, source="<test>")
    assert [f.name for f in c.faults] == ["jam@ch1", "jam@ch2", "jam@ch3"]
    assert [f.channel for f in c.faults] == [1, 2, 3]
    from hil.control.registry import LAW_NAMES

    assert c.n_runs == 3 * len(LAW_NAMES)  # every law by default


def test_plan_prints_runs_and_an_estimate(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["campaign", "plan", str(DATA / "tiny.toml")]) == 0
    out = capsys.readouterr().out
    assert "18 runs = 1 scenarios x 2 laws x 3 draws x 3 faults x 1 seeds" in out
    assert re.search(r"estimate: [0-9.]+ s serial", out)
