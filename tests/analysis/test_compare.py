"""``hil compare`` end to end on a short horizon, and the comparison bookkeeping."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from hil.analysis.compare import Comparison, LawRun, compare_laws, run_law, write_comparison
from hil.cli import main


def _png_ok(path: Path) -> None:
    assert path.exists(), path
    image = matplotlib.image.imread(path)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    assert np.ptp(image) > 0  # not a blank canvas


def test_compare_writes_tables_and_figures(tmp_path: Path) -> None:
    comparison = compare_laws("paper", ["none", "paper"], duration_s=0.05)
    paths = write_comparison(comparison, tmp_path)
    data = json.loads(paths["json"].read_text())
    assert set(data["laws"]) == {"none", "paper"}
    none, paper = data["laws"]["none"]["metrics"], data["laws"]["paper"]["metrics"]
    # the recorded signals back the tabulated numbers
    run = comparison.run("paper").result
    assert run is not None
    spread = run.force.max(axis=1) - run.force.min(axis=1)
    assert paper["peak_force_spread_N"] == pytest.approx(spread.max())
    assert data["ratio_none_over_paper_peak_spread"] == pytest.approx(
        none["peak_force_spread_N"] / paper["peak_force_spread_N"]
    )
    # synchronisation lowers the fight already in the first 50 ms
    assert paper["peak_force_spread_N"] < none["peak_force_spread_N"]
    table = paths["markdown"].read_text()
    assert "| none |" in table and "| paper |" in table and "peak spread (N)" in table
    for kind in ("forces", "spread", "tracking"):
        _png_ok(paths[kind])


def test_cli_compare(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["compare", "--laws", "none", "force-eq", "--duration", "0.03", "--out", str(tmp_path), "--no-figures"])
    assert rc == 0
    assert (tmp_path / "paper-compare.md").exists()
    data = json.loads((tmp_path / "paper-compare.json").read_text())
    assert set(data["laws"]) == {"none", "force-eq"}
    assert "best law" in capsys.readouterr().out


def test_refused_design_is_reported_not_dropped(tmp_path: Path) -> None:
    # k_deflection = 2000 makes the coupled loop unstable (docs/controller.md, sweep in docs/results.md)
    comparison = compare_laws("paper", ["deflection"], duration_s=0.02, overrides={"k_deflection": 2000.0})
    run = comparison.run("deflection")
    assert run.metrics is None and run.refused is not None and "unstable" in run.refused
    assert "refused" in comparison.markdown() and "k_deflection = 2000" in comparison.markdown()
    paths = write_comparison(comparison, tmp_path)
    assert json.loads(paths["json"].read_text())["laws"]["deflection"]["refused"].startswith("design refused")
    _png_ok(paths["forces"])


def test_silent_channel_is_failed_after_timeout_and_left_out() -> None:
    run = run_law("silent_channel", "none", duration_s=0.21)
    assert run.result is not None
    healthy = run.result.healthy
    t = run.result.t
    # channel 1 silent from 0.2 s: three missing ticks (0.200, 0.201, 0.202), failed from 0.202 s
    assert healthy[t < 0.2015].all()
    assert not healthy[t > 0.2025, 0].any() and healthy[:, 1:].all()
    assert run.notes and "channel 1" in run.notes[0]


def _fake(law: str, peak: float, settling: float | None) -> LawRun:
    return LawRun(law, None, {"peak_force_spread_N": peak, "settling_time_s": settling})


def test_best_law_prefers_settled_runs_and_ratio() -> None:
    comparison = Comparison(
        "x",
        "",
        1.0,
        [_fake("none", 1000.0, 0.2), _fake("paper", 250.0, 0.2), _fake("force-eq", 10.0, None)],
    )
    assert comparison.best_law() == "paper"  # force-eq is lower but never settles
    assert comparison.ratio("paper") == pytest.approx(4.0)
    assert comparison.ratio("missing") is None


def test_the_latency_plant_applies_each_command_late() -> None:
    from hil.analysis.compare import CommandLatencyPlant
    from hil.params import RigParameters
    from plant_emulator.model import ModelError, Plant

    params = RigParameters.paper()
    late = CommandLatencyPlant(params, latency_s=300e-6, period_s=1e-3)
    plain = Plant(params)
    late.reset()
    plain.reset()
    commands = [np.array([0.1, 0.12, 0.08]), np.array([-0.05, 0.0, 0.05]), np.array([0.2, 0.2, 0.2])]
    previous = np.zeros(3)
    for cmd in commands:
        late.step(cmd, 1e-3)
        plain.step(previous, 300e-6)  # the previous command until t_k + L, then this one
        plain.step(cmd, 700e-6)
        previous = cmd
        np.testing.assert_array_equal(late.state_vector(), plain.state_vector())
    # no latency: the plain plant
    zero = CommandLatencyPlant(params, latency_s=0.0, period_s=1e-3)
    zero.reset()
    again = Plant(params)
    again.reset()
    zero.step(commands[0], 1e-3)
    again.step(commands[0], 1e-3)
    np.testing.assert_array_equal(zero.state_vector(), again.state_vector())
    with pytest.raises(ModelError, match="whole number"):
        CommandLatencyPlant(params, latency_s=250e-6, period_s=1e-3)


def test_rows_state_whose_law_the_gains_and_the_prefilter() -> None:
    comparison = compare_laws("paper", ["none", "paper-diag"], duration_s=0.03, prefilter_variants=True)
    assert [(r.law, r.prefilter) for r in comparison.runs + comparison.variants] == [
        ("none", "20 ms"),
        ("paper-diag", "20 ms"),
        ("none", "none"),
        ("paper-diag", "none"),
    ]
    diag = comparison.run("paper-diag")
    assert "k = diag(0, 0, 475, 0, 0, 0)" in diag.gains and "diagonal k" in diag.label
    assert diag.latency_s == pytest.approx(300e-6)
    table = comparison.reproduction_markdown()
    assert table.count("| `paper-diag` |") == 2 and "ratio vs none" in table
    assert comparison.ratio("paper-diag", prefilter=False) != comparison.ratio("paper-diag")
