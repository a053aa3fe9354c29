"""Offline loop timing, hooks, CSV and the ``hil sim`` command."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from hil.cli import main
from hil.control.design import build_design
from hil.control.registry import make_law
from hil.params import RigParameters
from hil.reference import Step
from hil.sim import run_closed_loop


def _plant() -> Any:
    from plant_emulator.model import Plant

    plant = Plant(RigParameters.paper())
    plant.reset()
    return plant


DESIGN = build_design(RigParameters.paper(), 1e-3)


def test_row_j_is_state_at_tj_and_current_over_the_next_period() -> None:
    seen_ticks: list[int] = []

    def measurement_filter(m: Any, k: int) -> Any:
        seen_ticks.append(k)
        return m

    commands: list[np.ndarray] = []

    def command_filter(i: np.ndarray, k: int) -> np.ndarray:
        commands.append(i.copy())
        return i

    result = run_closed_loop(
        _plant(),
        make_law("paper", DESIGN),
        Step(0.05),
        duration_s=0.02,
        control_period_s=1e-3,
        measurement_filter=measurement_filter,
        command_filter=command_filter,
    )
    assert seen_ticks == list(range(21))
    np.testing.assert_array_equal(result.current, np.array(commands))
    # Replay the recorded currents open loop: the same states come out.
    replay = _plant()
    for j in range(result.t.size - 1):
        assert replay.state.theta_rad == result.theta[j]
        replay.step(result.current[j], 1e-3)
    np.testing.assert_array_equal(replay.state.force_N, result.force[-1])


def test_zero_command_filter_keeps_the_rudder_at_rest() -> None:
    result = run_closed_loop(
        _plant(),
        make_law("none", DESIGN),
        Step(0.05),
        duration_s=0.05,
        control_period_s=1e-3,
        command_filter=lambda i, k: np.zeros(3),
    )
    assert np.max(np.abs(result.theta)) < 1e-9


def test_hil_sim_writes_csv_and_metrics(tmp_path: Path) -> None:
    out_csv = tmp_path / "run.csv"
    out_json = tmp_path / "m.json"
    rc = main(
        [
            "sim",
            "--scenario",
            "paper",
            "--law",
            "force-eq",
            "--duration",
            "0.05",
            "--csv",
            str(out_csv),
            "--metrics",
            str(out_json),
            "--set",
            "k_s=5",
        ]
    )
    assert rc == 0
    with out_csv.open() as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    for col in ("t", "theta_ref", "theta", "F1", "F2", "F3", "i1", "i2", "i3"):
        assert col in header
    assert len(rows) == 1 + 51
    assert float(rows[2][header.index("t")]) == 1e-3
    metrics = json.loads(out_json.read_text())
    assert metrics["law"] == "force-eq" and metrics["peak_force_spread_N"] > 0.0
    assert main(["sim", "--set", "nonsense=1", "--duration", "0.01"]) == 2
