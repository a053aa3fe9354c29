"""Section 1b's generator (hil.analysis.realtime) and the finding it reports: the rig's position resolution."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import pytest

from hil.analysis.realtime import (
    HEADING,
    LawComparison,
    RigRun,
    peak_spread_of_truth,
    replace_subsection,
    section_markdown,
    sim_peak_spread,
)
from hil.cli import main as hil_main


def _truth(path: Path, forces: list[tuple[float, float, float]]) -> Path:
    lines = ["tick,t,F1,F2,F3"] + [f"{k},{k * 1e-3},{a},{b},{c}" for k, (a, b, c) in enumerate(forces)]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_peak_spread_of_a_truth_file_is_the_largest_max_minus_min(tmp_path: Path) -> None:
    path = _truth(tmp_path / "truth.csv", [(0.0, 0.0, 0.0), (10.0, -5.0, 2.0), (3.0, 4.0, 1.0)])
    assert peak_spread_of_truth(path) == (15.0, 3)


def test_a_truth_file_without_rows_is_a_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "truth.csv"
    path.write_text("tick,t,F1,F2,F3\n")
    with pytest.raises(ValueError, match="no truth rows"):
        peak_spread_of_truth(path)


def test_replace_subsection_rewrites_only_1b() -> None:
    doc = "\n".join(["## 1. Paper", "table", HEADING, "", "old 1b", "old row", "## 2. Library", "kept"])
    out = replace_subsection(doc, HEADING, "new 1b")
    assert "old 1b" not in out and "old row" not in out
    assert out.index("table") < out.index(HEADING) < out.index("new 1b") < out.index("## 2. Library")
    assert out.endswith("kept")
    with pytest.raises(ValueError, match="no line"):
        replace_subsection("## 1. Paper\n", HEADING, "x")


def _run(law: str, peak: float, held: int = 0) -> RigRun:
    return RigRun(law, peak, 500 - held, 200.0, 600.0, held, 1.0, 0.01)


def test_the_floor_verdict_names_the_law_outside_15_percent() -> None:
    comps = [
        LawComparison("none", 4231.0, 4231.0, (4224.0, 4242.0), rig=[_run("none", 4229.0), _run("none", 4230.0)]),
        LawComparison("wide", 800.0, 900.0, (850.0, 1000.0), rig=[_run("wide", 1000.0), _run("wide", 990.0)]),
    ]
    text = section_markdown(comps, command="cmd", date="today", cpu_model="cpu", cores=2, latency_us=400.0)
    against_sim, against_wire = (line for line in text.splitlines() if line.startswith("* Against"))
    assert "`wide`" in against_sim  # 995 / 800: +24 %
    assert "every law" in against_wire  # 995 / 900: +10.6 %
    assert "load average 1.00-1.00" in text and "CPU steal 1.0-1.0 %" in text
    assert "`wide` (+12.5 %)" in text  # its offline spread moves with the wire's resolution, none's does not
    assert "`none` (" not in text


def test_a_run_a_host_stall_held_is_counted_but_not_in_the_median() -> None:
    comp = LawComparison("x", 800.0, 800.0, (800.0, 800.0), rig=[_run("x", 810.0), _run("x", 5e4, held=40)])
    assert comp.rig_median_N == 810.0
    assert comp.worst_deviation(800.0) == pytest.approx(810.0 / 800.0 - 1.0)
    stalled_only = LawComparison("y", 800.0, 800.0, (800.0, 800.0), rig=[_run("y", 900.0, held=3)])
    assert stalled_only.rig_median_N == 900.0  # every run stalled: they are all there is
    text = section_markdown([comp], command="c", date="d", cpu_model="cpu", cores=2, latency_us=400.0)
    assert "| 1 / 2 | 40 (50000) |" in text


def test_position_resolution_is_what_paper_diag_is_sensitive_to() -> None:
    """The finding of section 1b: at the wire's 1 um position resolution (400 N of attachment force at
    K = 4e8 N/m) the sync term of ``paper-diag`` (5.4 mA per um of position difference) raises its peak
    spread well above the ideal-feedback one, while ``deflection`` (whose sync error is resolved by the
    force signal) does not move."""
    diag_ideal, diag_wire = (sim_peak_spread("paper-diag", 4, wire=w) for w in (False, True))
    defl_ideal, defl_wire = (sim_peak_spread("deflection", 4, wire=w) for w in (False, True))
    assert diag_wire > 1.05 * diag_ideal
    assert abs(defl_wire / defl_ideal - 1.0) < 0.02


def test_hil_sim_wire_flag_quantises(tmp_path: Path) -> None:
    spreads = []
    for extra in ([], ["--wire"]):
        metrics = tmp_path / f"m{len(extra)}.json"
        args = ["sim", "--law", "paper-diag", "--duration", "0.05", "--metrics", str(metrics), *extra]
        assert hil_main(args) == 0
        spreads.append(json.loads(metrics.read_text())["peak_force_spread_N"])
    assert spreads[0] != spreads[1]


def test_the_json_a_run_writes_reads_back_to_the_same_section(tmp_path: Path) -> None:
    from hil.analysis.realtime import comparisons_from_json, comparisons_to_json
    from hil.analysis.tables import write_json

    comps = [
        LawComparison("none", 4231.0, 4231.0, (4224.0, 4242.0), (4224.0, 4240.0), [_run("none", 4229.0)]),
        LawComparison("paper-diag", 795.0, 874.0, (804.0, 1081.0), (784.0, 842.0), [_run("paper-diag", 900.0, 2)]),
    ]
    path = tmp_path / "realtime-vs-sim.json"
    write_json(path, {"laws": comparisons_to_json(comps)})
    back = comparisons_from_json(json.loads(path.read_text()))
    texts = [
        section_markdown(c, command="c", date="d", cpu_model="cpu", cores=2, latency_us=400.0) for c in (back, comps)
    ]
    assert texts[0] == texts[1]
    with pytest.raises(KeyError):
        comparisons_from_json({"runs": []})


def test_the_fd_layouts_positions_bring_paper_diag_back_to_its_ideal_feedback_spread() -> None:
    """``hil sim --wire --fd`` (0.1 um positions in FbForcePositionFd): paper-diag within 2 % of its ideal
    feedback spread, where the classic layout's 1 um puts it 5 % or more above; ``fd`` needs ``wire``."""
    ideal, classic, fd = (
        sim_peak_spread("paper-diag", 4, wire=w, fd=f) for w, f in ((False, False), (True, False), (True, True))
    )
    assert classic > 1.05 * ideal
    assert abs(fd / ideal - 1.0) < 0.02
    with pytest.raises(ValueError, match="needs wire"):
        sim_peak_spread("paper-diag", 4, wire=False, fd=True)


def _fd_comparisons() -> list[LawComparison]:
    diag = LawComparison(
        "paper-diag",
        795.0,
        874.0,
        (804.0, 1081.0),
        (784.0, 842.0),
        [_run("paper-diag", 900.0), _run("paper-diag", 880.0)],
        802.0,
        (784.0, 854.0),
        [
            dataclasses.replace(_run("paper-diag", 810.0), fd=True),
            dataclasses.replace(_run("paper-diag", 5e4, 9), fd=True),
        ],
    )
    defl = LawComparison("deflection", 824.0, 824.0, (815.0, 875.0), (815.0, 869.0), [_run("deflection", 827.0)])
    defl.sim_wire_fd_N, defl.sim_wire_fd_range_N = 824.0, (815.0, 875.0)
    return [diag, defl]


def test_the_fd_table_has_a_row_per_law_and_layout_and_the_rig_of_the_laws_run_both() -> None:
    text = section_markdown(_fd_comparisons(), command="c", date="d", cpu_model="cpu", cores=2, latency_us=400.0)
    rows = [line for line in text.splitlines() if line.startswith("| `")]
    fd_rows = [r for r in rows if "| classic |" in r or "| CAN FD |" in r]
    assert len(fd_rows) == 4
    diag_classic, diag_fd, defl_classic, defl_fd = fd_rows
    assert "| k_x = 425 | 20 ms | classic | 874 | 804-1081 | 890 [880-900] | 2 / 2 |" in diag_classic
    assert "| CAN FD | 802 | 784-854 | 810 [810-810] | 1 / 2 |" in diag_fd  # the stalled run left out
    assert "| k_deflection = 425 |" in defl_classic and defl_classic.endswith("| - | - | - |")  # no FD runs
    assert "| CAN FD | 824 | 815-875 | - | - | - |" in defl_fd
    assert "`paper-diag` 874 -> 802 N (-8.2 %)" in text and "`deflection` 874" not in text
    assert "`paper-diag`: median 890 N classic, 810 N over CAN FD (-9.0 %)" in text
    assert "0.1 um (`FbPosition`: 1 um)" in text


def test_the_fd_numbers_survive_the_json_and_an_older_file_has_none(tmp_path: Path) -> None:
    from hil.analysis.realtime import comparisons_from_json, comparisons_to_json

    comps = _fd_comparisons()
    data = json.loads(json.dumps({"laws": comparisons_to_json(comps)}))
    back = comparisons_from_json(data)
    assert back == comps
    for entry in data["laws"]:
        del entry["sim_wire_fd_N"], entry["sim_wire_fd_range_N"], entry["rig_fd"]
    old = comparisons_from_json(data)
    assert all(math.isnan(c.sim_wire_fd_N) and not c.rig_fd for c in old)
    text = section_markdown(old, command="c", date="d", cpu_model="cpu", cores=2, latency_us=400.0)
    assert "CAN FD" not in text
