"""The fault matrix: the monitor's verdict and the fault's cost per run, and the table docs/results.md gets."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from hil.campaign import CampaignError, load_campaign
from hil.campaign.execute import run_campaign
from hil.campaign.report import fault_matrix, replace_section, write_fault_matrix
from hil.cli import main
from hil.scenario import FAULT_KINDS

from .conftest import DATA, rows_by_key


@pytest.fixture(scope="module")
def matrix_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("fault-matrix")
    run_campaign(load_campaign(DATA / "fault_matrix_tiny.toml"), out, progress=False)
    return out


@pytest.fixture(scope="module")
def matrix_rows(matrix_dir: Path) -> dict[str, dict[str, Any]]:
    return {r["fault"]: r for r in rows_by_key(matrix_dir).values()}


def test_rows_say_what_the_monitor_did_and_what_the_fault_cost(matrix_rows: dict[str, dict[str, Any]]) -> None:
    none, silent, hard, spikes = (matrix_rows[k] for k in ("none", "silent", "hard-over", "spikes-2of3"))
    assert none["channels_failed"] == 0 and none["detected_by"] == "" and none["feedback_lost_ticks"] == 0
    # Silent from tick 100 to 199: the last valid feedback at tick 99, failed 3 ticks later.
    assert silent["detected_by"] == "channel 2: no valid feedback for 3 ticks"
    assert silent["detection_ticks"] == 2
    assert silent["feedback_lost_ticks"] == 100, "every tick of the 0.1 s window lacked channel 2's feedback"
    assert hard["detected_by"].startswith("channel 3: implausible: spool does not follow the current")
    assert 0 < hard["detection_ticks"] <= 30
    assert hard["fault_peak_force_spread_N"] > 10 * none["fault_peak_force_spread_N"]
    # Two spiked readings in every three: the kinematic check counts 2, resets, never confirms.
    assert spikes["channels_failed"] == 0 and spikes["detected_by"] == ""
    assert spikes["verdict"] == "fail" and "detection_ticks undefined" in spikes["reasons"]
    assert spikes["fault_peak_force_spread_N"] > 10 * none["fault_peak_force_spread_N"], "the law fights the spikes"


def test_the_table_lists_an_undetected_fault_as_a_finding(matrix_rows: dict[str, dict[str, Any]]) -> None:
    text = fault_matrix(list(matrix_rows.values()))
    lines = {line.split(" | ")[1]: line for line in text.splitlines() if line.startswith("| ") and " | " in line}
    assert "| feedback timeout | 2 | 3 | channel 2 failed, damping |" in lines["silent"]
    assert "servo valve: spool within k i" in lines["hard-over"]
    assert "**no** (finding)" in lines["spikes-2of3"]
    assert "`spikes-2of3` (sensor_spike), channel 1: not detected" in text
    assert "| bus |" in text and "hil fiu" in text, "the bus faults' place in the table"


def test_report_writes_the_matrix_into_its_section_only(matrix_dir: Path, tmp_path: Path) -> None:
    doc = tmp_path / "results.md"
    doc.write_text(
        "# Results\n\n## 6. Campaign\n\nkept\n\n## 7. Fault matrix\n\nold table\n\n## 8. Later\n\nkept too\n"
    )
    assert main(["campaign", "report", str(matrix_dir), "--results-md", str(doc)]) == 0
    text = doc.read_text()
    assert "old table" not in text and "kept\n" in text and "kept too" in text
    assert text.index("## 7. Fault matrix") < text.index("spikes-2of3") < text.index("## 8. Later")
    once = text
    write_fault_matrix(matrix_dir, doc)
    assert doc.read_text() == once, "rewriting the section gives the same file"
    assert replace_section("# R\n", "Fault matrix", "body") == "# R\n\n## Fault matrix\n\nbody\n"


def test_report_refuses_a_folder_that_holds_no_campaign(tmp_path: Path) -> None:
    doc = tmp_path / "results.md"
    with pytest.raises(CampaignError):
        write_fault_matrix(tmp_path / "nothing", doc)
    assert not doc.exists()
    assert main(["campaign", "report", str(tmp_path / "nothing"), "--results-md", str(doc)]) == 2


def test_the_packaged_fault_matrix_covers_every_plant_sensor_and_node_fault_kind() -> None:
    campaign = load_campaign("fault_matrix")
    assert {c.kind for c in campaign.faults} == {"none", *FAULT_KINDS}
    assert campaign.n_runs == len(campaign.faults)
    assert "max_detection_ticks" in campaign.criteria, "every run goes through the monitor"


@pytest.mark.parametrize(
    ("extra", "key", "reason"),
    [
        ("bias = 1.0\n", "fault[1].bias", "unknown key for fault kind 'none'"),
        ("start_s = 0.2\nend_s = 0.1\n", "fault[1].end_s", "must be > start_s"),
        ("start_s = -1\n", "fault[1].start_s", ">= 0"),
    ],
)
def test_the_fault_free_case_takes_only_a_window(tmp_path: Path, extra: str, key: str, reason: str) -> None:
    file = tmp_path / "c.toml"
    file.write_text('scenarios = ["paper"]\nlaws = ["none"]\n[[fault]]\nkind = "none"\n' + extra)
    with pytest.raises(CampaignError) as info:
        load_campaign(file)
    assert info.value.key == key and reason in info.value.reason
