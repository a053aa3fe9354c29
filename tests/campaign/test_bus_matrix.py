"""The fault matrix's rows on the wire: bus faults on real lockstep runs of the loop, node kills, the E2E flood.

Every row here comes from the nodes' own code on in-process channels (:mod:`hil.campaign.bus_runs`: the
controller and the emulator in lockstep, the fault insertion unit's gateway between them), never from a
model of what they would do.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil.campaign import CampaignError, load_campaign
from hil.campaign.bus_runs import (
    DETECTION_BUDGET_TICKS,
    LockstepRun,
    bus_row,
    read_bus_case,
    run_lockstep_faulted,
)
from hil.campaign.execute import read_wire_results, run_campaign
from hil.campaign.report import fault_matrix_section
from hil.fiu.plan import FaultPlan
from hil.runtime.health import HealthState
from hil.wire.codec import FrameCodec

from .conftest import DATA

DURATION_S = 0.3
START_S = 0.2
CODEC = FrameCodec()


def run_case(table: dict[str, Any]) -> tuple[dict[str, Any], LockstepRun]:
    case = read_bus_case("test", "bus_fault[1]", {"name": "case", **table})
    run = run_lockstep_faulted(FaultPlan(case.faults, seed=case.seed), duration_s=DURATION_S)
    return bus_row(case, run, start_s=case.start_s), run


def test_a_burst_of_lost_force_frames_is_detected_by_the_feedback_timeout_within_the_budget() -> None:
    row, run = run_case({"kind": "drop", "message": "FbForce", "count": 3, "start_s": START_S})
    assert row["first_action_tick"] == 200 and row["actions"] == {"drop": 3}
    failed = [e for e in run.controller.summary.health_events if e.new is HealthState.FAILED]
    assert {e.channel for e in failed} == {1, 2, 3}
    assert all(e.reason == "no valid feedback for 3 ticks" for e in failed), [e.format() for e in failed]
    assert all(e.tick - row["first_action_tick"] <= DETECTION_BUDGET_TICKS for e in failed)
    assert row["latency_ticks"] is not None and row["latency_ticks"] <= DETECTION_BUDGET_TICKS
    assert row["within_budget"] and row["channels_failed"] == 3
    assert row["action"].startswith("channels 1, 2, 3 failed, damping")
    # the frames the fault took are the only ones missing: 3 force frames, nothing lost by the rig
    assert row["frames_sent"]["feedback"] - row["frames_delivered"]["feedback"] == 3
    assert row["frames_delivered"]["feedback"] == row["frames_read"]["feedback"]
    assert row["logged"] == row["log_expected"], "each node's bus log reads back every frame it sent and read"
    assert row["truth_rows"] == row["controller_ticks"] == 300


def test_a_bit_flip_is_counted_as_a_crc_rejection_and_its_value_never_used() -> None:
    """Force1's sign bit (payload bit 27) inverted in one FbForce frame: the controller rejects it for its CRC,
    and the loop runs exactly as if that frame had been lost (the same truth, to the bit, as a dropped frame).
    The same far-off force sent with a valid CRC and counter (a masquerade) is taken and moves the forces."""
    one_frame = {"message": "FbForce", "start_s": START_S, "end_s": 0.201}
    row, run = run_case({"kind": "bit_flip", "positions": [27], **one_frame})
    assert row["actions"] == {"bit_flip": 1}
    assert row["controller_frames"]["bad_crc"] == 1
    assert [n for n in run.controller_rx.noted if n[2] == "bad_crc"] == [(201, 0x110, "bad_crc")]
    assert row["monitor"] == "controller: E2E CRC" and row["latency_ticks"] == 1 and row["channels_failed"] == 0
    _, dropped = run_case({"kind": "drop", **one_frame})
    forces = ("theta", "F1", "F2", "F3", "i1", "i2", "i3")
    for key in forces:
        np.testing.assert_array_equal(run.truth[key], dropped.truth[key], err_msg=f"the flipped frame was used ({key})")
    far_off = CODEC.spec("FbForce").signal("Force1").minimum
    masq, masq_run = run_case({"kind": "masquerade", "values": {"Force1": far_off}, **one_frame})
    assert masq["controller_frames"].get("bad_crc", 0) == 0, "the masquerade passes E2E"
    applied = max(float(np.max(np.abs(masq_run.truth[f] - dropped.truth[f]))) for f in ("F1", "F2", "F3"))
    assert applied > 1e3, f"a -250 kN force taken moved the forces by only {applied:.0f} N"


def test_a_stale_counter_with_a_correct_crc_is_rejected_by_the_counter_check() -> None:
    row, run = run_case(
        {"kind": "masquerade", "message": "FbPosition", "counter_offset": -1, "start_s": START_S, "end_s": 0.201}
    )
    event = next(e for e in run.events if e["action"] == "masquerade")
    assert event["detail"]["data_id"] == CODEC.spec("FbPosition").data_id, "the CRC is FbPosition's own"
    assert row["controller_frames"].get("bad_crc", 0) == 0, "the CRC was right"
    assert row["controller_frames"]["repeated"] == 1
    assert [n[1:] for n in run.controller_rx.noted if n[2] != "skipped"] == [(0x111, "repeated")]
    assert row["monitor"] == "controller: E2E counter (repeated)" and row["within_budget"]
    assert "frames rejected (counted)" in row["action"]


def test_a_replay_that_passes_e2e_is_listed_as_undetected() -> None:
    row, _ = run_case(
        {
            "kind": "replay",
            "message": "FbPosition",
            "lag_frames": 15,
            "replace": True,
            "start_s": START_S,
            "end_s": 0.25,
        }
    )
    assert row["actions"]["replay"] == 50
    assert row["detected"] == "**no** (finding)" and row["latency_ticks"] is None
    assert sum(row["rejected"].values()) == 0


def test_lockstep_bus_runs_are_reproducible() -> None:
    table = {"kind": "delay", "message": "FbPosition", "jitter_s": 0.003, "start_s": START_S, "end_s": 0.25}
    (a, run_a), (b, run_b) = run_case(table), run_case(table)
    assert run_a.events == run_b.events
    for key in ("theta", "F1", "F2", "F3"):
        np.testing.assert_array_equal(run_a.truth[key], run_b.truth[key])
    drop = ("wall_s",)
    assert {k: v for k, v in a.items() if k not in drop} == {k: v for k, v in b.items() if k not in drop}


@pytest.fixture(scope="module")
def wire_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("fault-matrix-wire")
    run_campaign(load_campaign(DATA / "fault_matrix_wire_tiny.toml"), out, progress=False)
    return out


def test_one_campaign_run_makes_the_bus_kill_and_e2e_rows_and_the_section_shows_them(wire_dir: Path) -> None:
    wire = read_wire_results(wire_dir)
    assert set(wire) == {
        "bus/paper-diag/sine/fault-free",
        "bus/paper-diag/sine/drop-burst-3-FbForce",
        "bus/paper-diag/sine/replay-instead-FbPosition",
        "kill/paper-diag/sine",
        "e2e/paper-diag/sine/FbForce",
        "e2e/paper-diag/sine/CmdCurrent",
    }
    kills = {r["victim"]: r for r in wire["kill/paper-diag/sine"]["rows"]}
    assert kills["controller"]["latency_ticks"] == [3] and kills["emulator"]["latency_ticks"] == [3]
    for flood in ("FbForce", "CmdCurrent"):
        r = wire[f"e2e/paper-diag/sine/{flood}"]["rows"][0]
        assert r["frames"] == 20000 and sum(r["by_status"].values()) == 20000, "every random frame classified"
        assert r["crc_pass_rig"] == r["crc_pass_reference"], "the kernels' CRC agrees with autosar-e2e's"
        assert r["accepted"] <= r["crc_pass_reference"]
    text = fault_matrix_section(wire_dir)
    assert "### Bus faults" in text and "### Node kills" in text and "### E2E residual risk" in text
    assert "| bus | replay-instead-FbPosition | FbPosition | **no** (finding) |" in text
    assert "`replay-instead-FbPosition` (replay on FbPosition): not detected" in text
    assert "| bus | drop-burst-3-FbForce | FbForce | yes |" in text
    assert "not run here" not in text, "every class of this campaign is run"
    assert "command latency 400 us" in text


def test_a_resumed_campaign_keeps_the_wire_rows_it_has(wire_dir: Path) -> None:
    before = read_wire_results(wire_dir)
    run_campaign(load_campaign(DATA / "fault_matrix_wire_tiny.toml"), wire_dir, resume=True, progress=False)
    assert read_wire_results(wire_dir) == before


@pytest.mark.parametrize(
    ("table", "key", "reason"),
    [
        ('[[bus_fault]]\nname = "x"\nkind = "drop"\nmessage = "FbForce"\ncount = 0\n', "bus_fault[1].count", ">= 1"),
        ('[[bus_fault]]\nkind = "drop"\nmessage = "FbForce"\n', "bus_fault[1].name", "is required"),
        ('[[bus_fault]]\nname = "x"\nkind = "drop"\nmessage = "NoSuch"\n', "bus_fault[1].message", "NoSuch"),
        ('[node_kill]\nvictims = ["gateway"]\n', "node_kill.victims[1]", "must be one of"),
        ("[e2e_residual]\nframes_per_tick = 100\n", "e2e_residual.frames_per_tick", "<= 48"),
    ],
)
def test_a_bad_wire_table_names_the_campaign_file_and_the_key(
    tmp_path: Path, table: str, key: str, reason: str
) -> None:
    file = tmp_path / "c.toml"
    file.write_text('scenarios = ["sine"]\nlaws = ["paper-diag"]\n' + table)
    with pytest.raises(CampaignError) as info:
        load_campaign(file)
    assert info.value.key == key and reason in info.value.reason, (info.value.key, info.value.reason)


def test_the_packaged_fault_matrix_runs_every_fiu_fault_kind() -> None:
    from hil.fiu.plan import FAULT_KINDS

    campaign = load_campaign("fault_matrix")
    assert {c.kind for c in campaign.bus_faults} == set(FAULT_KINDS)
    assert campaign.node_kill_victims == ("controller", "emulator")
    assert campaign.e2e_residual_frames >= 1_000_000
