"""A real 2 s closed loop (`hil run`, in-process bus) leaves complete, aligned Rerun recordings.

One run (a subprocess, ~5-20 s on a shared 2-core host) is shared by the tests of this module.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil.telemetry import FRAME_CAUSES, Recording, controller_schema, load_recording, plant_schema

REPO = Path(__file__).resolve().parents[2]
DURATION_S = 2.0
PERIOD_S = 1e-3
TICKS = round(DURATION_S / PERIOD_S)

pytestmark = pytest.mark.slow


@dataclass(frozen=True)
class ClosedLoopRun:
    run_dir: Path
    recording: Recording
    summary: dict[str, Any]
    stdout: str


@pytest.fixture(scope="module")
def closed_loop(tmp_path_factory: pytest.TempPathFactory) -> ClosedLoopRun:
    run_dir = tmp_path_factory.mktemp("closed-loop")
    cmd = [
        sys.executable,
        "-m",
        "hil",
        "run",
        "--duration",
        str(DURATION_S),
        "--run-dir",
        str(run_dir),
        "--viewer",
        "no",
        "--transport",
        "virtual",
    ]
    proc = subprocess.run(
        cmd, cwd=REPO, capture_output=True, text=True, timeout=180, env={**os.environ, "PYTHONUNBUFFERED": "1"}
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((run_dir / "controller-summary.json").read_text())
    recording = load_recording([run_dir / "controller.rrd", run_dir / "plant.rrd"])
    return ClosedLoopRun(run_dir, recording, summary, proc.stdout)


def test_both_recordings_hold_every_entity_on_both_time_lines(closed_loop: ClosedLoopRun) -> None:
    rec = closed_loop.recording
    assert rec.application_id == "rudder-hil"
    assert rec.has_blueprint
    for schema in (controller_schema(), plant_schema()):
        expected = {g.entity_path for g in schema.groups} | {schema.drop_entity_path}
        missing = expected - set(rec.scalars)
        assert not missing, f"{schema.source}: entities not recorded: {sorted(missing)}"
        for group in schema.groups:
            got = rec.scalars[group.entity_path]
            assert {"tick", "sim_time"} <= got.timelines, group.entity_path
            assert got.values.shape[1] == len(group.columns), group.entity_path
            # sim_time is the tick's loop time: tick * period.
            np.testing.assert_allclose(
                got.sim_time_s, got.ticks * PERIOD_S, rtol=0, atol=1e-9, err_msg=group.entity_path
            )


def test_one_row_per_controller_tick_and_no_drops(closed_loop: ClosedLoopRun) -> None:
    rec, summary = closed_loop.recording, closed_loop.summary
    ticks_run = int(summary["ticks"])
    skipped = int(summary["timing"]["skipped_ticks"])
    for schema in (controller_schema(), plant_schema()):
        dropped = rec.scalars[schema.drop_entity_path].values[:, 0]
        assert dropped[-1] == 0 and not dropped.any(), f"{schema.source}: telemetry rows dropped: {dropped.max()}"
    ctrl = controller_schema()
    for group in ctrl.groups:
        ticks = rec.scalars[group.entity_path].ticks
        assert ticks.size == ticks_run, group.entity_path
        assert ticks[0] == 0 and ticks[-1] < TICKS and np.all(np.diff(ticks) > 0), group.entity_path
    reason = str(summary["stop_reason"])
    if reason.startswith("duration"):
        # Overruns skip ticks (never replayed); every tick that ran is recorded, no more.
        assert ticks_run == TICKS if skipped == 0 else ticks_run + skipped >= TICKS, (reason, ticks_run, skipped)
    else:
        # Ended early on purpose (e.g. every channel failed on a starved host): still one row per tick run.
        assert ticks_run + skipped < TICKS, (reason, ticks_run, skipped)
    # The last row's frame counters are the controller's end-of-run counts.
    frames = rec.scalars["/bus/frames/controller"].values[-1]
    assert dict(zip(FRAME_CAUSES, frames.tolist(), strict=True)) == {
        cause: float(summary["frames"].get(cause, 0)) for cause in FRAME_CAUSES
    }


def test_the_loop_ran_to_the_end_and_followed_the_step(closed_loop: ClosedLoopRun) -> None:
    """Behaviour, not rate: every period of the run is accounted for (run or skipped by an overrun,
    never lost), no channel was failed, and the rudder follows the 0.05 rad step. Skipped periods
    hold the command on one clock (no fail-safe), so a busy host must pass this too; how many
    ticks overran is the benchmark's business (``hil bench loop``), not this test's."""
    summary = closed_loop.summary
    assert str(summary["stop_reason"]).startswith("duration"), summary["stop_reason"]
    ticks_run, skipped = int(summary["ticks"]), int(summary["timing"]["skipped_ticks"])
    assert ticks_run + skipped == TICKS, (ticks_run, skipped)
    failed = [e for e in summary["health_events"] if e["to"] == "FAILED"]
    assert not failed, failed
    theta = closed_loop.recording.series(plant_schema(), "rudder_truth")[1]
    assert abs(theta[-1] - 0.05) < 0.05 * 0.05, f"rudder at {theta[-1]:.4f} rad, command 0.05 rad"


def test_plant_rows_share_the_controller_tick_labels(closed_loop: ClosedLoopRun) -> None:
    """Truth and estimate of one tick must land on the same `tick`, or the overlaid plots lie. The
    plant also has a row for each period an overrun made both skip (the emulator replays those)."""
    rec = closed_loop.recording
    ctrl_ticks = rec.scalars["/force/controller"].ticks
    plant_ticks = rec.scalars["/force/plant"].ticks
    plant = json.loads((closed_loop.run_dir / "plant-summary.json").read_text())
    assert np.all(np.diff(plant_ticks) > 0)
    missing = np.setdiff1d(ctrl_ticks, plant_ticks)
    assert missing.size == 0, (
        f"controller ticks {missing[:5]} have no plant row: after an overrun EmulatorNode.realtime_tick "
        "numbers a tick before adding the periods skipped *before* it (tt.skipped)"
    )
    assert plant_ticks.size == ctrl_ticks.size + plant["replayed_ticks"], "plant rows: ticks run + replayed"


def test_the_row_holds_the_laws_outputs_and_the_derived_series(closed_loop: ClosedLoopRun) -> None:
    """The tick hands over its working row (feedback and law outputs are views of it); the publisher
    derives the estimate, the spread and the error norms. Check each against what it must equal."""
    rec, schema = closed_loop.recording, controller_schema()

    def values(name: str) -> np.ndarray:
        return rec.series(schema, name)[1]

    for n in (1, 2, 3):
        current, unsat = values(f"current_{n}"), values(f"current_unsat_{n}")
        assert np.any(current != 0.0), f"current_{n} never left 0: the law's buffer is not in the row"
        clipped = current != unsat
        assert np.all(np.abs(current) <= np.abs(unsat) + 1e-15)
        if clipped.any():  # saturated ticks sit exactly on the current limit
            assert np.ptp(np.abs(current[clipped])) < 1e-12
        norms = values(f"error_norm_{n}")
        assert np.all(np.isfinite(norms)) and np.all(norms >= 0.0) and np.any(norms > 0.0)
    forces = np.column_stack([values(f"force_{n}") for n in (1, 2, 3)])
    received = np.isfinite(forces).any(axis=1)
    assert received.mean() > 0.9, "force frames arrive nearly every tick"
    spread = values("force_spread")
    np.testing.assert_allclose(
        spread[received], np.nanmax(forces[received], axis=1) - np.nanmin(forces[received], axis=1), rtol=0, atol=1e-9
    )
    measured, estimated = values("rudder_measured"), values("rudder_estimated")
    late = np.isfinite(measured) & (np.arange(measured.size) > measured.size // 2)
    assert np.median(np.abs(estimated[late] - measured[late])) < 1e-3, "the observers track the rudder"
