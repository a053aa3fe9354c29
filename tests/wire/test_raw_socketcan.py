"""The raw SocketCAN frame path: python-can's bytes on the wire, python-can's Messages back.

The host has no SocketCAN, so the socket here is a real AF_UNIX SOCK_SEQPACKET pair (one datagram per
frame, like a CAN_RAW socket); the vcan tier runs the same class on vcan0 against python-can itself.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from typing import Any

import can
import pytest
from can.interfaces.socketcan.socketcan import build_can_frame, dissect_can_frame

from hil.wire.raw_socketcan import BusIO, RawSocketcanIO, frame_io, pack_classic_frame

MESSAGES = [
    can.Message(arbitration_id=0x110, data=bytes(range(8)), is_extended_id=False),
    can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False),
    can.Message(arbitration_id=0x121, data=b"\x01\x02\x03", is_extended_id=False),
    can.Message(arbitration_id=0x1ABCDEF0, data=b"\xff" * 6, is_extended_id=True),
]


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: f"{m.arbitration_id:x}/{m.dlc}")
def test_packed_frames_equal_python_cans(msg: can.Message) -> None:
    assert pack_classic_frame(msg) == build_can_frame(msg)


class _SocketOnly:
    """What RawSocketcanIO takes of a python-can SocketcanBus: its socket and channel."""

    def __init__(self, sock: socket.socket) -> None:
        self.socket, self.channel = sock, "vcanX"
        self.sent: list[can.Message] = []

    def send(self, msg: can.Message) -> None:  # python-can's path, for frames the raw path does not carry
        self.sent.append(msg)


@pytest.fixture
def pair() -> Iterator[tuple[RawSocketcanIO, RawSocketcanIO, Any]]:
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    tx_bus = _SocketOnly(a)
    yield RawSocketcanIO(tx_bus), RawSocketcanIO(_SocketOnly(b)), tx_bus  # type: ignore[arg-type]
    a.close()
    b.close()


def test_frames_come_back_as_python_can_would_read_them(pair: Any) -> None:
    tx, rx, _ = pair
    assert rx.poll() is None, "nothing waiting: None at once"
    before = time.time()
    for msg in MESSAGES:
        tx.send(msg)
    for msg in MESSAGES:
        got = rx.poll()
        assert got is not None and got.equals(msg, timestamp_delta=None, check_channel=False)
        _, dlc, _, data = dissect_can_frame(build_can_frame(msg))
        assert (got.dlc, got.data) == (dlc, data)
        assert got.channel == "vcanX" and got.is_rx
        assert before <= got.timestamp <= time.time() + 1e-3, "no kernel stamp here: the receive time"
    assert rx.poll() is None


def test_received_messages_have_every_field_python_can_would_give_them(pair: Any) -> None:
    """The Messages are filled slot by slot, not through ``Message.__init__``: every slot is set, to the value
    and type ``__init__`` gives it (data a bytearray: a compiled unpacker typed on bytes would recompile)."""
    tx, rx, _ = pair
    for msg in MESSAGES:
        tx.send(msg)
        got = rx.poll()
        assert got is not None
        expected = can.Message(
            timestamp=got.timestamp,
            channel="vcanX",
            arbitration_id=msg.arbitration_id,
            is_extended_id=msg.is_extended_id,
            is_rx=True,
            dlc=msg.dlc,
            data=bytes(msg.data),
        )
        for slot in (name for name in can.Message.__slots__ if name != "__weakref__"):
            value, want = getattr(got, slot), getattr(expected, slot)
            assert (type(value), value) == (type(want), want), slot


def test_a_full_queue_is_a_can_error_not_a_block(pair: Any) -> None:
    tx, _, _ = pair
    with pytest.raises(can.CanOperationError, match="Failed to transmit"):
        for _ in range(100_000):
            tx.send(MESSAGES[0])


def test_fd_and_remote_frames_go_through_python_can(pair: Any) -> None:
    tx, rx, bus = pair
    fd = can.Message(arbitration_id=0x100, data=bytes(12), is_fd=True)
    remote = can.Message(arbitration_id=0x100, is_remote_frame=True, dlc=2)
    tx.send(fd)
    tx.send(remote)
    assert bus.sent == [fd, remote] and rx.poll() is None


def test_other_buses_keep_python_cans_path() -> None:
    bus = can.Bus(interface="virtual", channel="raw-socketcan-test", receive_own_messages=True)
    try:
        io = frame_io(bus)
        assert isinstance(io, BusIO)
        io.send(MESSAGES[0])
        got = io.poll()
        assert got is not None and got.arbitration_id == 0x110 and io.poll() is None
    finally:
        bus.shutdown()
