"""The gateway's frame handling: flags kept, error frames not forwarded, refused writes counted, lockstep ticks."""

from __future__ import annotations

from collections import deque

import can

from hil.fiu.faults import Drop, Frame, Wire
from hil.fiu.gateway import LockstepTicks, TickGateway, to_frame, to_message
from hil.fiu.injector import FaultInjector
from hil.wire.codec import FrameCodec


class End:
    """One side of the gateway in a test: frames to read, frames written (or a bus that refuses them)."""

    def __init__(self, *, refuse: bool = False) -> None:
        self.inbox: deque[can.Message] = deque()
        self.sent: list[can.Message] = []
        self.refuse = refuse

    def poll(self) -> can.Message | None:
        return self.inbox.popleft() if self.inbox else None

    def send(self, msg: can.Message) -> None:
        if self.refuse:
            raise can.CanOperationError("transmit buffer full")
        self.sent.append(msg)


def test_remote_fd_and_extended_frames_keep_their_flags_and_error_frames_stay_behind() -> None:
    ctrl, emu = End(), End()
    gateway = TickGateway(FaultInjector([]), ctrl, emu, period_s=1e-3)
    ctrl.inbox.extend(
        [
            can.Message(arbitration_id=0x123, is_remote_frame=True, dlc=4, is_extended_id=False),
            can.Message(arbitration_id=0x1ABCDE, data=bytes(range(8)), is_extended_id=True),
            can.Message(arbitration_id=0x55, data=bytes(range(12)), is_fd=True, is_extended_id=False),
            can.Message(is_error_frame=True),
        ]
    )
    gateway.pump(0)
    remote, extended, fd = emu.sent
    assert remote.is_remote_frame and remote.dlc == 4 and remote.arbitration_id == 0x123
    assert extended.is_extended_id and bytes(extended.data) == bytes(range(8))
    assert fd.is_fd and bytes(fd.data) == bytes(range(12))
    assert gateway.summary().received == {"controller": 3, "emulator": 0}


def test_a_refused_write_is_counted_and_the_gateway_goes_on() -> None:
    ctrl, emu = End(), End(refuse=True)
    gateway = TickGateway(FaultInjector([]), ctrl, emu, period_s=1e-3)
    ctrl.inbox.extend(can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False) for _ in range(3))
    gateway.pump(0)
    ctrl.inbox.append(can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False))
    gateway.pump(1)
    assert gateway.summary().tx_errors == 4


def test_the_pump_gives_the_faults_tick_times_period() -> None:
    codec = FrameCodec()
    force = codec.spec("FbForce").frame_id
    ctrl, emu = End(), End()
    gateway = TickGateway(FaultInjector([Drop(frozenset({force}), start_s=0.004)]), ctrl, emu, period_s=2e-3)
    values = {**{f"Force{n}": 0.0 for n in (1, 2, 3)}, **{f"FailSafe{n}": 0 for n in (1, 2, 3)}}
    for tick in range(4):
        emu.inbox.append(codec.encode_message("FbForce", values))
        gateway.pump(tick)
    assert len(ctrl.sent) == 3  # the frame of tick 2 (4 ms) lost
    assert [m.data[1] & 0x0F for m in ctrl.sent] == [0, 1, 3]


def test_lockstep_ticks_come_from_the_handshake_frames() -> None:
    codec = FrameCodec()
    ticks = LockstepTicks(Wire(codec))

    def step(tick: int, reset: bool = False) -> Frame:
        values = {"SimStepTick": tick, "SimScenarioId": 0, "SimReset": float(reset), "SimStop": 0}
        return to_frame(codec.encode_message("SimStep", values))

    def ack(tick: int, reset_done: bool = False) -> Frame:
        values = {"SimAckTick": tick, "SimAckScenarioId": 0, "SimCmdMissing": 0, "SimResetDone": float(reset_done)}
        return to_frame(codec.encode_message("SimAck", values))

    assert ticks.tick_of(step(41)) == 41 and ticks.tick_of(ack(42)) == 42
    assert ticks.tick_of(step(123456, reset=True)) == 0 and ticks.tick_of(ack(123456, reset_done=True)) == 0
    assert ticks.tick_of(Frame(0x110, bytes(8))) is None
    assert ticks.tick_of(Frame(0x7F0, bytes(3))) is None  # a cut handshake frame starts no tick
    assert to_frame(to_message(step(7))) == step(7)
