"""Report helpers: machine info, JSON flattening, vcan placeholder, sweep refusal."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from hil.analysis.report import flatten, long_run_section, machine_info, sensitivity_section, vcan_section
from hil.analysis.sensitivity import SweepPoint, SweepResult, SweepSpec, sweep
from hil.analysis.tables import fmt, markdown_table, write_json


def test_machine_info_has_the_fields_the_report_prints() -> None:
    m = machine_info()
    assert m["cores"] >= 1 and len(m["load_average"]) == 3
    assert m["cpu_model"] and m["python"].count(".") == 2 and m["numpy"]


def test_flatten_and_table() -> None:
    rows = dict(
        flatten({"a": {"b": 1.5, "c": [1, 2]}, "long": list(range(10)), "_private": 3, "skip": 1}, skip=("skip",))
    )
    assert rows == {"a.b": 1.5, "a.c": "1, 2"}
    table = markdown_table(["k", "v"], [["x", 1234.5678], ["y", None], ["z", math.nan]])
    assert table.splitlines()[2] == "| x | 1235 |"
    assert "| y | - |" in table and "| z | - |" in table
    assert fmt(2.5e-5) == "2.500e-05" and fmt(True) == "yes"


def test_write_json_turns_nan_into_null(tmp_path: Path) -> None:
    write_json(tmp_path / "x.json", {"a": math.nan, "b": [1.0, math.inf]})
    assert json.loads((tmp_path / "x.json").read_text()) == {"a": None, "b": [1.0, None]}


def test_vcan_section_reads_file_or_says_not_measured(tmp_path: Path) -> None:
    path = tmp_path / "vcan-bench.json"
    assert "not measured in this run" in vcan_section(path)
    path.write_text(json.dumps({"round_trip_us": {"p50": 1600.0, "p99": 2600.0, "max": 3900.0}, "kernel": "6.1.0"}))
    text = vcan_section(path)
    assert "| p99 | 2600 |" in text and "6.1.0" in text
    path.write_text("{broken")
    assert "not measured in this run" in vcan_section(path)


def test_long_run_section_reads_the_bench_json_or_says_not_measured(tmp_path: Path) -> None:
    path = tmp_path / "bench-loop-600s.json"
    assert "not measured" in long_run_section(path)
    path.write_text(
        json.dumps(
            {
                "duration_s": 600,
                "controller": {"ticks": 599000, "overruns": 120, "overrun_pct": 0.02},
                "rss_mb": [[0.0, 140.0], [600.0, 140.5]],
                "rss_growth_after_warmup_mb": 0.25,
                "telemetry_rows_dropped": [{"controller": 0}],
                "cpu_steal_fraction": 0.031,
                "machine": {"cpus": 2},
            }
        )
    )
    text = long_run_section(path)
    assert "| ticks | 599000 |" in text and "| RSS growth after warm-up (MB) | 0.25 |" in text
    assert "| CPU steal during the run | 3.1 % |" in text and "120 (0.020 %)" in text
    path.write_text('{"duration_s": 1}')
    assert "could not be read" in long_run_section(path)


def test_sweep_keeps_refused_points() -> None:
    spec = SweepSpec("k_deflection", (2000.0,), {"k_s": 0.0})
    result = sweep("paper", spec, duration_s=0.02)
    (point,) = result.points
    assert point.metrics is None and point.refused is not None and "unstable" in point.refused
    assert "refused" in result.markdown()
    assert result.to_dict()["points"][0]["refused"] == point.refused


def _point(value: float, peak: float | None) -> SweepPoint:
    if peak is None:
        return SweepPoint(value, None, refused="coupled closed loop ... is unstable")
    return SweepPoint(
        value,
        {
            "peak_force_spread_N": peak,
            "rms_force_spread_N": peak / 3,
            "final_force_spread_N": 1.0,
            "settling_time_s": 0.2,
            "di_sign_changes_per_s": 2.0,
        },
        slowest_pole_rad_s=-25.0,
    )


def test_sensitivity_text_is_computed_from_the_sweeps(tmp_path: Path) -> None:
    ks = SweepResult(SweepSpec("k_s", (0.0, 10.0)), "paper", 0.5, [_point(0.0, 1000.0), _point(10.0, 900.0)])
    kd = SweepResult(
        SweepSpec("k_deflection", (0.0, 500.0, 2000.0)),
        "paper",
        0.5,
        [_point(0.0, 4000.0), _point(500.0, 700.0), _point(2000.0, None)],
    )
    out = tmp_path / "results.md"
    text = sensitivity_section([ks, kd], tmp_path / "img" / "s.png", out)
    assert "between 900 and 1000 N (a 10 % change)" in text
    assert "from 4000 N at 0 to 700 N at k_deflection = 500" in text
    assert "accepts here is 500" in text and "refused" in text and ": 2000." in text
    assert "](img/s.png)" in text


def test_replace_section_rewrites_one_section_only() -> None:
    from hil.analysis.report import MONTECARLO_HEADING, replace_section

    doc = (
        "# R\n\n## 3. Sweeps\n\nold three\n\n"
        "## 4. Monte Carlo robustness\n\nold four\nmore\n\n## 5. Benchmarks\n\nfive\n"
    )
    new = replace_section(doc, MONTECARLO_HEADING, "new four\n")
    assert "old four" not in new and "more" not in new and "new four" in new
    assert new.split("## 4.")[0] == doc.split("## 4.")[0]  # before: untouched
    assert new.endswith("## 5. Benchmarks\n\nfive\n")  # after: untouched
    assert replace_section(new, MONTECARLO_HEADING, "new four\n") == new  # idempotent
    last = replace_section("## 4. Monte Carlo robustness\n\nold\n", MONTECARLO_HEADING, "tail")
    assert last.endswith("tail\n") and "old" not in last  # the last section runs to the end
    with pytest.raises(ValueError, match="Monte Carlo"):
        replace_section("# R\n## 5. Benchmarks\n", MONTECARLO_HEADING, "x")


def test_steal_share_from_tick_counts() -> None:
    from hil.analysis.report import cpu_ticks, steal_share

    assert steal_share((10, 1000), (40, 2000)) == 0.03
    assert steal_share((0, 0), (0, 0)) is None  # unknown (no /proc/stat): not 0 %
    steal, total = cpu_ticks()
    assert 0 <= steal <= total


def test_montecarlo_section_states_latency_machine_and_floor(tmp_path: Path) -> None:
    import numpy as np

    from hil.analysis.montecarlo import LawSpread, MonteCarloResult
    from hil.analysis.report import MonteCarloRun, montecarlo_section

    ok = LawSpread("paper", 4, 4, np.array([1.0, 2.0, 3.0, 4.0]), np.zeros(4), np.full(4, 0.1))
    shaky = LawSpread("none", 4, 3, np.array([1.0, 2.0, 3.0, np.nan]), np.zeros(4), np.full(4, 0.1))
    result = MonteCarloResult(4, 7, 0.5, 0.05, [ok], command_latency_s=400e-6)
    run = MonteCarloRun(result, 1.5, "Some CPU", 2, 0.125)
    text = montecarlo_section(run, tmp_path / "f.png", tmp_path / "r.md", "the command")
    assert "`the command`" in text and "400 us" in text and "Some CPU" in text and "12.5 %" in text
    assert "| paper | 4/4 |" in text and "Floor met" in text
    result.laws.append(shaky)
    text = montecarlo_section(run, tmp_path / "f.png", tmp_path / "r.md")
    assert "**not met**" in text and "`none` (3/4)" in text
