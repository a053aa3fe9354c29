"""The lockstep loop over the DBC's CAN FD frame layout on a real vcan0 (``--fd`` on both nodes) equals the
offline sim, as the classic one does (``test_two_process_loop``); the controller's bus log shows the layout:
the CAN FD messages as CAN FD frames with bit-rate switching, the classic messages they replace absent.
The offline sim is ``hil sim --wire --fd``: the FD layout's quantisation (piston positions at 0.1 um, not
FbPosition's 1 um), which the run's positions must carry for the two to agree.

``LOCKSTEP_TICKS`` ticks (the paper step is at t = 0: the run passes through it and its settling), not the
scenario's 500: the tier must stay cheap on a busy CI machine (500 ticks took 73 s in the VM under load).
"""

from __future__ import annotations

import json
import signal
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from hil.wire.buslog import iter_log
from hil.wire.codec import FrameCodec
from hil.wire.schedule import fd_replaced, layout_messages
from tests.vcan.test_two_process_loop import (
    LOCKSTEP_TICKS,
    TIMEOUT_S,
    _no_process_outlives_its_test,  # noqa: F401 - the autouse fixture: no node outlives the test
    announce,
    emulator,
    finish,
    lockstep_controller,
    offline_sim_on_the_wire,
    read_csv,
)

pytestmark = [pytest.mark.vcan, pytest.mark.timeout(3 * TIMEOUT_S)]

TICKS = LOCKSTEP_TICKS


def test_lockstep_over_fd_frames_equals_the_offline_sim(vcan_channel: str, tmp_path: Path) -> None:
    mtu = Path(f"/sys/class/net/{vcan_channel}/mtu").read_text().strip()
    print(f"[vcan tier] {vcan_channel} mtu {mtu} (72: it carries CAN FD frames)")
    assert mtu == "72"
    log = tmp_path / "controller-bus.log"
    emu = emulator(vcan_channel, tmp_path, "--lockstep", "--idle-exit", "30", "--fd")
    ctrl = lockstep_controller(
        vcan_channel,
        tmp_path,
        "--fd",
        # The FD frames go through python-can's send, slower in the emulated VM; a loaded host stalled the
        # VM for over the default 2 s once (a run stopped at tick 108): lockstep waits, it never races.
        "--lockstep-timeout",
        "60",
        "--log",
        str(log),
    )
    announce(vcan_channel, emulator=emu.pid, controller=ctrl.pid)
    started = time.monotonic()
    sim = offline_sim_on_the_wire(TICKS * 1e-3, fd=True)  # the FD layout's quantisation: 0.1 um positions
    sim_s = time.monotonic() - started
    finish(ctrl, "controller")
    nodes_s = time.monotonic() - started
    emu.send_signal(signal.SIGTERM)
    finish(emu, "emulator")
    assert ctrl.returncode == 0
    summary = json.loads((tmp_path / "controller-summary.json").read_text())
    assert summary["ticks"] == TICKS and summary["frames"]["bad_crc"] == 0

    codec = FrameCodec()
    frames = list(iter_log(log))
    by_name: Counter[str] = Counter()
    for msg in frames:
        spec = codec.spec_by_id(msg.arbitration_id)
        assert spec is not None, f"{msg}: not in the DBC"
        kind = "a CAN FD" if msg.is_fd else "a classic"
        assert msg.is_fd == spec.is_fd, f"{spec.name} crossed the FD run as {kind} frame"
        by_name[spec.name] += 1
    assert set(by_name) <= set(layout_messages(codec, fd=True)), by_name
    assert not set(by_name) & set(fd_replaced(codec)), "a classic message the FD layout replaces was sent"
    assert by_name["CmdCurrentFd"] >= TICKS and by_name["FbForcePositionFd"] >= TICKS, by_name

    truth = read_csv(tmp_path / "truth.csv")
    n = len(truth["t"])
    assert n == TICKS
    np.testing.assert_array_equal(truth["theta"], sim.theta[:n])
    for i in range(3):
        np.testing.assert_allclose(truth[f"F{i + 1}"], sim.force[:n, i], rtol=0, atol=1e-6)
        np.testing.assert_array_equal(truth[f"i{i + 1}"], sim.current[:n, i])
    fd_frames = sum(by_name[name] for name in by_name if codec.spec(name).is_fd)
    print(
        f"[vcan tier] lockstep over the CAN FD layout: {n} ticks equal to hil sim "
        f"(max |d theta| {np.abs(truth['theta'] - sim.theta[:n]).max():.2e} rad), "
        f"{len(frames)} frames logged, {fd_frames} of them CAN FD; offline sim {sim_s:.1f} s, "
        f"controller done after {nodes_s:.1f} s"
    )
