"""The lockstep loop over CAN FD frames on a real vcan0 (``--fd`` on both nodes) equals the offline sim,
as the classic one does (``test_two_process_loop``); the controller's bus log shows the frames were FD."""

from __future__ import annotations

import json
import signal
from pathlib import Path

import numpy as np
import pytest

from hil.wire.buslog import iter_log
from tests.vcan.test_two_process_loop import (
    TIMEOUT_S,
    _no_process_outlives_its_test,  # noqa: F401 - the autouse fixture: no node outlives the test
    announce,
    controller,
    emulator,
    finish,
    offline_sim_on_the_wire,
    read_csv,
)

pytestmark = [pytest.mark.vcan, pytest.mark.timeout(3 * TIMEOUT_S)]


def test_lockstep_over_fd_frames_equals_the_offline_sim(vcan_channel: str, tmp_path: Path) -> None:
    mtu = Path(f"/sys/class/net/{vcan_channel}/mtu").read_text().strip()
    print(f"[vcan tier] {vcan_channel} mtu {mtu} (72: it carries CAN FD frames)")
    assert mtu == "72"
    log = tmp_path / "controller-bus.log"
    emu = emulator(vcan_channel, tmp_path, "--lockstep", "--idle-exit", "30", "--fd")
    ctrl = controller(
        vcan_channel,
        tmp_path,
        "--lockstep",
        "--fd",
        "--scenario",
        "paper",
        "--law",
        "paper",
        "--startup-timeout",
        "120",
        # The FD frames go through python-can's send, slower in the emulated VM; a loaded host stalled the
        # VM for over the default 2 s once (a run stopped at tick 108): lockstep waits, it never races.
        "--lockstep-timeout",
        "60",
        "--log",
        str(log),
        design="paper-lockstep",
    )
    announce(vcan_channel, emulator=emu.pid, controller=ctrl.pid)
    sim = offline_sim_on_the_wire()
    finish(ctrl, "controller")
    emu.send_signal(signal.SIGTERM)
    finish(emu, "emulator")
    assert ctrl.returncode == 0
    summary = json.loads((tmp_path / "controller-summary.json").read_text())
    assert summary["ticks"] == 500 and summary["frames"]["bad_crc"] == 0

    frames = list(iter_log(log))
    sent, received = [m for m in frames if not m.is_rx], [m for m in frames if m.is_rx]
    assert len(sent) >= 1000 and len(received) >= 1000
    assert all(m.is_fd for m in frames), "a classic frame crossed the FD run"

    truth = read_csv(tmp_path / "truth.csv")
    n = len(truth["t"])
    assert n == 500
    np.testing.assert_allclose(truth["theta"], sim.theta[:n], rtol=0, atol=1e-12)
    for i in range(3):
        np.testing.assert_allclose(truth[f"F{i + 1}"], sim.force[:n, i], rtol=0, atol=1e-6)
        np.testing.assert_allclose(truth[f"i{i + 1}"], sim.current[:n, i], rtol=0, atol=1e-12)
    print(f"[vcan tier] lockstep over CAN FD: {n} ticks equal to hil sim, {len(frames)} FD frames logged")
