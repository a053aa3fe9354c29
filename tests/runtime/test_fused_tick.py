"""The controller's fused tick (one compiled call for health, law and the command frame) is its composed tick.

Two lockstep rigs play the same scenario, one with the fused tick (``controller_step``), one with the
composed tick (the monitor's call, then the law's, then the frame packed on sending: what the tick does
with any other monitor, law or transmit path). Their plants, frames, health events and counts must be
the same to the bit, with faults that fail and re-admit channels.
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np
import pytest

from hil.faults import FaultSet, SilentChannel, ValveJam
from hil.runtime.health import HealthSettings, HealthState, ReferenceHealthMonitor
from tests.runtime.conftest import Rig
from tests.runtime.test_nodes_virtual import truth

FAULTS = {
    "none": FaultSet.of(),
    "silent_then_back": FaultSet.of(SilentChannel(channel=1, start_s=0.1, end_s=0.15)),
    "valve_jam": FaultSet.of(ValveJam(channel=2, start_s=0.1)),
}
HEALTH = HealthSettings(auto_readmit=True, recovery_ticks=20, readmit_ticks=10)


def _frames_sent(rig: Rig) -> str:
    """A digest of every frame the controller sent (identifier and payload), in order, but the lockstep steps."""
    return rig.controller.summary.stop_reason + hashlib.sha256(b"".join(rig.sent)).hexdigest()  # type: ignore[attr-defined]


def _record_sends(rig: Rig) -> None:
    sent: list[bytes] = []
    send = rig.controller._send

    sim_step = rig.controller.codec.spec("SimStep").frame_id  # its reset carries a nonce of the run

    def recording(msg: Any) -> None:
        if msg.arbitration_id != sim_step:
            sent.append(msg.arbitration_id.to_bytes(4, "little") + bytes(msg.data))
        send(msg)

    rig.controller._send = recording  # type: ignore[method-assign]
    rig.sent = sent  # type: ignore[attr-defined]


@pytest.mark.parametrize("fault", list(FAULTS), ids=list(FAULTS))
def test_the_fused_tick_is_the_composed_tick_to_the_bit(rigs: Any, fault: str) -> None:
    fused, composed = (rigs(duration_s=0.3, faults=FAULTS[fault], health=HEALTH) for _ in range(2))
    composed.controller._fuse = lambda: None
    for rig in (fused, composed):
        _record_sends(rig)
        rig.run_lockstep()
    assert fused.controller._fused is not None and composed.controller._fused is None
    a, b = truth(fused), truth(composed)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert _frames_sent(fused) == _frames_sent(composed)
    # The law's state and last outputs to the bit too (the wire's quantisation could hide a small difference).
    la, lb = fused.controller.law, composed.controller.law
    np.testing.assert_array_equal(la.state_vector(), lb.state_vector())
    np.testing.assert_array_equal(la.tick_rows, lb.tick_rows)
    np.testing.assert_array_equal(la.outputs.current_unsaturated_A, lb.outputs.current_unsaturated_A)
    sa, sb = fused.controller.summary, composed.controller.summary
    assert sa.health_events == sb.health_events
    assert sa.frames == sb.frames and sa.ticks == sb.ticks == 300
    if fault == "silent_then_back":  # the fused tick took a channel out and back in
        assert {e.new for e in sa.health_events} >= {HealthState.FAILED, HealthState.READMITTING, HealthState.OK}


def test_a_reference_monitor_gets_the_composed_tick(rigs: Any) -> None:
    rig = rigs(duration_s=0.05)
    monitor = ReferenceHealthMonitor(rig.controller.params, rig.controller.config.health, 1e-3)
    monitor.share_healthy(rig.controller.inputs.healthy)
    rig.controller.monitor = monitor
    rig.run_lockstep()
    assert rig.controller._fused is None and rig.controller.summary.ticks == 50


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_the_command_frame_has_every_field_can_message_gives_it(rigs: Any, fd: bool) -> None:
    """The fused tick's current-command frame is built slot by slot; every slot equals what
    ``can.Message(arbitration_id=..., is_extended_id=..., data=...)`` with the DBC's frame format sets."""
    import can

    rig = rigs(duration_s=0.01)
    rig.controller.use_fd(fd)
    spec = rig.controller._current_kernel.spec
    payload = bytearray(range(spec.length))
    built = rig.controller._current_frame(payload)
    expected = can.Message(arbitration_id=spec.frame_id, is_extended_id=spec.is_extended_id, data=payload)
    expected.is_fd = expected.bitrate_switch = spec.is_fd
    assert spec.is_fd == fd
    for slot in can.Message.__slots__:
        if slot != "__weakref__":
            assert getattr(built, slot) == getattr(expected, slot), slot
    assert built.data is payload and built.equals(expected, timestamp_delta=None)
