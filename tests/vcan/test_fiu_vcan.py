"""``hil fiu`` on real SocketCAN: the controller on vcan0, the emulator on vcan1, the gateway between them.

Three OS processes (forked from the preloaded interpreter, as in ``test_two_process_loop``): the
controller and the emulator in lockstep, and ``hil fiu --clock lockstep`` with the packaged
catalogue (one of every bus fault). Both nodes must count what it did, cause by cause, and the loop
must run to its end with no channel failed. The VM creates vcan1 beside vcan0 (``hil.vcan.runner``).
"""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path
from typing import Any

import pytest

from hil.vcan import native_vcan_available
from tests.vcan.test_two_process_loop import (
    TIMEOUT_S,
    _no_process_outlives_its_test,  # noqa: F401 - the autouse fixture: no node outlives the test
    controller,
    emulator,
    finish,
    spawn,
)

EMULATOR_CHANNEL = "vcan1"
FEEDBACK = {"FbForce", "FbPosition", "FbRudder", "FbPressure", "FbSpoolStatus", "HeartbeatAct"}
pytestmark = [pytest.mark.vcan, pytest.mark.timeout(3 * TIMEOUT_S)]


@pytest.fixture
def emulator_channel() -> str:
    """vcan1, the emulator's bus (the tier's VM creates it; a native host must have it up)."""
    if not native_vcan_available(EMULATOR_CHANNEL):
        reason = f"no SocketCAN {EMULATOR_CHANNEL} here: the FIU test needs a second interface"
        if os.environ.get("CI", "").strip().lower() in {"true", "1", "yes"}:
            pytest.fail(f"CI=true and {reason}", pytrace=False)
        pytest.skip(reason)
    return EMULATOR_CHANNEL


def injected(events: list[dict[str, Any]], action: str, messages: set[str]) -> int:
    return sum(1 for e in events if e["action"] == action and e["message"] in messages)


def flood_frames(events: list[dict[str, Any]], side: str) -> int:
    return sum(e["detail"]["frames"] for e in events if e["action"] == "flood" and side in e["detail"]["sides"])


def test_hil_fiu_between_vcan0_and_vcan1_both_nodes_count_and_survive(
    vcan_channel: str, emulator_channel: str, tmp_path: Path
) -> None:
    from hil.fiu.plan import load_fault_plan
    from hil.wire.codec import FrameCodec

    events_path, fiu_summary = tmp_path / "fiu-events.jsonl", tmp_path / "fiu-summary.json"
    fiu = spawn(
        [
            "-m",
            "hil",
            "fiu",
            "--faults",
            "catalogue",
            "--clock",
            "lockstep",
            "--idle-exit",
            "60",
            "--events",
            str(events_path),
            "--summary-json",
            str(fiu_summary),
            "--rerun",
            "none",
            "--ctrl-interface",
            "socketcan",
            "--ctrl-channel",
            vcan_channel,
            "--emu-interface",
            "socketcan",
            "--emu-channel",
            emulator_channel,
        ]
    )
    emu = emulator(emulator_channel, tmp_path, "--lockstep", "--idle-exit", "30")
    ctrl = controller(
        vcan_channel,
        tmp_path,
        "--lockstep",
        "--scenario",
        "paper",
        "--law",
        "paper",
        "--startup-timeout",
        "120",
        # As tests/vcan/test_two_process_loop.py's lockstep runs: a stalled VM is waited for, not raced.
        "--lockstep-timeout",
        "20",
        design="paper-lockstep",
    )
    kernel = os.environ.get("HIL_VCAN_KERNEL") or os.uname().release
    print(
        f"[vcan tier] kernel {kernel}: controller pid {ctrl.pid} on socketcan/{vcan_channel}, emulator pid "
        f"{emu.pid} on socketcan/{emulator_channel}, hil fiu pid {fiu.pid} between them"
    )
    finish(ctrl, "controller")
    emu.send_signal(signal.SIGTERM)
    finish(emu, "emulator")
    fiu.send_signal(signal.SIGTERM)
    finish(fiu, "hil fiu", 120)
    assert ctrl.returncode == 0 and fiu.returncode == 0

    ctrl_summary = json.loads((tmp_path / "controller-summary.json").read_text())
    emu_summary = json.loads((tmp_path / "plant-summary.json").read_text())
    gateway = json.loads(fiu_summary.read_text())
    events = [json.loads(line) for line in events_path.read_text().splitlines()]
    plan = load_fault_plan("catalogue")

    # the loop ran to its end through the gateway, and survived every fault
    assert ctrl_summary["ticks"] == 500 and ctrl_summary["stop_reason"] == "duration 0.5 s reached", ctrl_summary
    assert not [e for e in ctrl_summary["health_events"] if e["to"] == "FAILED"], ctrl_summary["health_events"]
    assert emu_summary["failsafe_entries"] == 0
    assert gateway["tx_errors"] == 0 and gateway["held_at_end"] == 0
    # every fault acted, and at the tick its window says (the lockstep clock: tick x period)
    for number, fault in enumerate(plan.faults, start=1):
        ticks = [e["tick"] for e in events if e["fault"] == number]
        assert ticks and min(ticks) >= round(fault.start_s * 1e3), (fault.kind, ticks)

    # each node counted what the gateway did, cause by cause
    codec = FrameCodec()
    wrong_data_id = sum(
        1 for e in events if e["action"] == "masquerade" and e["detail"]["data_id"] != codec.spec(e["message"]).data_id
    )
    ctrl_frames, emu_frames = ctrl_summary["frames"], emu_summary["frames"]
    bad_crc = injected(events, "bit_flip", FEEDBACK) + injected(events, "id_swap", FEEDBACK) + wrong_data_id
    assert ctrl_frames["bad_crc"] == bad_crc > 0
    assert ctrl_frames["bad_length"] == injected(events, "dlc", FEEDBACK) > 0
    assert ctrl_frames["unknown_id"] == flood_frames(events, "controller") > 0
    assert emu_frames["unknown_id"] == flood_frames(events, "emulator") > 0
    assert emu_frames["repeated"] >= injected(events, "duplicate", {"CmdCurrent"}) > 0
    assert ctrl_frames["repeated"] >= injected(events, "replay", FEEDBACK) > 0
    assert ctrl_frames["wrong_sequence"] > 0
    print(
        f"[vcan tier] hil fiu: {len(events)} events from {len(plan.faults)} faults; controller rejected "
        f"{ {k: v for k, v in ctrl_frames.items() if v and k not in ('ok', 'skipped')} }, emulator "
        f"{ {k: v for k, v in emu_frames.items() if v and k not in ('ok', 'skipped')} }; gateway {gateway['actions']}"
    )
