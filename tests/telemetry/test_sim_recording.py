"""``hil sim`` writes a Rerun recording next to its CSV, with every tick of both schemas."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hil.cli import main
from hil.telemetry import load_recording


def test_sim_records_every_tick_next_to_the_csv(tmp_path: Path) -> None:
    csv = tmp_path / "out.csv"
    assert main(["sim", "--scenario", "paper", "--law", "paper", "--duration", "0.05", "--csv", str(csv)]) == 0
    rec = load_recording([tmp_path / "out.rrd"])
    plant, ctrl = rec.scalars["/force/plant"], rec.scalars["/force/controller"]
    assert len(plant.ticks) == len(ctrl.ticks) == 51  # ticks 0..50 of a 50 ms run at 1 kHz
    np.testing.assert_array_equal(plant.ticks, np.arange(51))


def test_sim_without_a_csv_or_sink_records_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["sim", "--scenario", "paper", "--duration", "0.01"]) == 0
    assert not list(tmp_path.glob("*.rrd"))


def test_unknown_scenario_is_one_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--scenario", "no-such-scenario"]) == 2
    err = capsys.readouterr().err
    assert "no-such-scenario" in err and "known:" in err and "Traceback" not in err
