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
from hil.params import RigParameters
from hil.runtime.health import HealthSettings, HealthState, ReferenceHealthMonitor
from hil.wire.codec import RxStatus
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


def _controller(channel: str, capacity: int = 4096) -> tuple[Any, Any]:
    """A realtime controller on an in-process channel of its own, with telemetry, and a bus that hears it."""
    from hil.runtime.controller_node import ControllerConfig, ControllerNode
    from hil.telemetry import TickBuffer, controller_schema
    from hil.wire.loopback import LoopbackBus
    from tests.runtime.conftest import law

    node = ControllerNode(
        LoopbackBus(channel),
        law("paper"),
        RigParameters.paper(),
        lambda t: 0.05 if t >= 0.01 else 0.0,
        ControllerConfig(duration_s=None, spin_s=0.0, max_rx_per_tick=5, health=HEALTH),
        telemetry=TickBuffer(controller_schema(), capacity=capacity),
        log=lambda s: None,
    )
    return node, LoopbackBus(channel)


@pytest.mark.parametrize("seed", range(3))
def test_the_one_call_realtime_tick_reads_every_frame_as_the_readable_receive_path(seed: int) -> None:
    """The realtime tick's one compiled call (frames, health, law, command) against the same controller reading
    through the codec's readable receive path (ReferenceRxPath, then controller_step), tick by tick on one
    stream of feedback frames with every kind of damage (bad CRC, repeated, skipped, bad length, unknown and
    mismatched identifiers, remote and error frames), a flood beyond the tick's budget included."""
    import random

    from hil.rig.clock import TickTiming
    from hil.rig.frames import ReferenceRxPath
    from tests.runtime.test_rx_path import _frames

    rnd = random.Random(seed)
    frames = _frames(seed, 900)
    fused, fused_ear = _controller(f"one-call-{seed}")
    readable, readable_ear = _controller(f"readable-{seed}")
    readable.rx = ReferenceRxPath(readable.codec)
    for node in (fused, readable):
        node.start_realtime()
    assert fused._tick_step is not None and readable._tick_step is None and readable._fused is not None
    k = 0
    while frames:
        size = rnd.choice([0, 1, 2, 3, 4, 8])
        batch, frames = frames[:size], frames[size:]
        for node in (fused, readable):
            node.io.queue.extend(batch)  # the same Message objects, receive times and all
            assert node.tick(TickTiming(k, k * 1e-3, 0.0, 0))
        k += 1
    assert fused.summary.rx_budget_exhausted == readable.summary.rx_budget_exhausted > 0
    assert fused.codec.counts == readable.codec.counts
    assert {s for s, n in fused.codec.counts.items() if n} >= {RxStatus.OK, RxStatus.BAD_CRC, RxStatus.NOT_DATA}
    sent = [[(m.arbitration_id, bytes(m.data)) for m in ear.queue] for ear in (fused_ear, readable_ear)]
    assert sent[0] == sent[1] and len(sent[0]) >= k
    assert fused.monitor.events == readable.monitor.events
    np.testing.assert_array_equal(fused.law.state_vector(), readable.law.state_vector())
    np.testing.assert_array_equal(fused.feedback.samples, readable.feedback.samples)
    np.testing.assert_array_equal(fused.feedback.status, readable.feedback.status)
    np.testing.assert_array_equal(fused.feedback.mode, readable.feedback.mode)
    assert fused.feedback.actuator_heartbeat == readable.feedback.actuator_heartbeat
    rows = [node.telemetry.drain() for node in (fused, readable)]
    np.testing.assert_array_equal(rows[0].ticks, rows[1].ticks)
    schema = fused.telemetry.schema
    timing = [schema.index(n) for n in ("wake_lateness", "compute_time", "io_time")]
    a, b = (np.delete(r.values, timing, axis=1) for r in rows)
    np.testing.assert_array_equal(a, b)  # every value of every tick but its timings
    for node in (fused, readable, fused_ear, readable_ear):
        bus = node if not hasattr(node, "bus") else node.bus
        bus.shutdown()


def test_an_array_the_one_call_cannot_view_in_place_is_refused_with_its_name() -> None:
    from hil.runtime.controller_node import TICK_ARRAYS, array_table

    arrays = [np.zeros((2, 3) if ndim == 2 else 4, dtype=dtype) for _, dtype, ndim in TICK_ARRAYS]
    table = array_table(tuple(arrays))
    assert table[0] == arrays[0].ctypes.data and table[3 * 1 + 1 : 3 * 1 + 3].tolist() == [2, 3]
    for k, bad in ((3, np.zeros(8)[::2]), (6, np.zeros((2, 3))), (11, np.zeros(4, dtype=np.float32))):
        name = TICK_ARRAYS[k][0]
        with pytest.raises(ValueError, match=name):
            array_table((*arrays[:k], bad, *arrays[k + 1 :]))
    frozen = np.zeros(4)
    frozen.flags.writeable = False
    with pytest.raises(ValueError, match="writeable False"):
        array_table((*arrays[:4], frozen, *arrays[5:]))
    with pytest.raises(ValueError, match="arrays for the"):
        array_table(tuple(arrays[:-1]))


def test_after_the_warm_up_a_realtime_controller_never_compiles() -> None:
    """The one-call tick's entry point is resolved at prepare for the node's own argument types: after
    ``hil.jit.warm_up`` neither that nor the first ticks add a signature to any kernel of the tick."""
    from hil import jit
    from hil.rig.clock import TickTiming, add_spans
    from hil.rig.frames import receive_frames
    from hil.runtime.controller_node import controller_step, controller_tick_at
    from tests.compiled import dispatcher

    node, ear = _controller("never-compiles")
    jit.warm_up()
    kernels = [dispatcher(k) for k in (controller_tick_at, controller_step, receive_frames, add_spans)]
    before = [len(k.signatures) for k in kernels]
    node.start_realtime()
    for k in range(3):
        assert node.tick(TickTiming(k, k * 1e-3, 0.0, 0))
    assert node._tick_step is not None and len(ear.queue) >= 3
    assert [len(k.signatures) for k in kernels] == before
    node.bus.shutdown()
    ear.shutdown()
