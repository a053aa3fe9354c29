"""The rig's in-process bus: python-can's bus semantics, one shared frame instead of copies."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import can
import pytest

from hil.wire.loopback import LoopbackBus, LoopbackIO
from hil.wire.raw_socketcan import BusIO, frame_io


@pytest.fixture
def pair() -> Iterator[tuple[LoopbackBus, LoopbackBus]]:
    channel = f"test-{time.monotonic_ns()}"
    a, b = LoopbackBus(channel), LoopbackBus(channel)
    yield a, b
    a.shutdown()
    b.shutdown()


def frame(n: int) -> can.Message:
    return can.Message(arbitration_id=0x100 + n, is_extended_id=False, data=bytes([n] * 8))


def test_frames_reach_the_other_buses_in_order_stamped_at_send(pair: tuple[LoopbackBus, LoopbackBus]) -> None:
    a, b = pair
    before = time.time()
    for n in range(5):
        a.send(frame(n))
    got = [b.recv(0.0) for _ in range(5)]
    assert [m.arbitration_id for m in got if m is not None] == [0x100 + n for n in range(5)]
    assert all(m is not None and before <= m.timestamp <= time.time() and m.channel == a.channel for m in got)
    assert b.recv(0.0) is None, "each frame once"
    assert a.recv(0.0) is None, "a bus does not receive its own frames unless asked"


def test_own_frames_on_request_and_channels_apart() -> None:
    me = LoopbackBus("own", receive_own_messages=True)
    other = LoopbackBus("elsewhere")
    try:
        me.send(frame(1))
        echoed = me.recv(0.0)
        assert echoed is not None and echoed.arbitration_id == 0x101
        assert other.recv(0.0) is None, "another channel hears nothing"
    finally:
        me.shutdown()
        other.shutdown()


def test_a_blocking_receive_wakes_on_a_frame_and_times_out_without_one(pair: tuple[LoopbackBus, LoopbackBus]) -> None:
    a, b = pair
    started = time.monotonic()
    assert b.recv(0.05) is None
    assert time.monotonic() - started >= 0.05
    sender = threading.Timer(0.05, lambda: a.send(frame(7)))
    sender.start()
    got = b.recv(5.0)
    sender.join()
    assert got is not None and got.arbitration_id == 0x107


def test_a_shut_down_bus_leaves_the_channel(pair: tuple[LoopbackBus, LoopbackBus]) -> None:
    a, b = pair
    b.shutdown()
    a.send(frame(2))
    assert not b.queue, "nothing is queued for a bus that left"


def test_frame_io_reads_the_queue_directly_unless_filters_apply(pair: tuple[LoopbackBus, LoopbackBus]) -> None:
    a, b = pair
    io = frame_io(b)
    assert isinstance(io, LoopbackIO)
    a.send(frame(3))
    a.send(frame(4))
    assert [m.arbitration_id for m in (io.poll(), io.poll()) if m is not None] == [0x103, 0x104]
    assert io.poll() is None
    b.set_filters([{"can_id": 0x104, "can_mask": 0x7FF}])
    filtered = frame_io(b)
    assert isinstance(filtered, BusIO), "filters go through python-can's recv"
    a.send(frame(3))
    a.send(frame(4))
    # python-can's zero-timeout recv gives up at a filtered-out frame: read until the queue is empty.
    got = [filtered.poll() for _ in range(3)]
    assert [m.arbitration_id for m in got if m is not None] == [0x104] and not b.queue


def test_no_frame_is_lost_between_a_sender_thread_and_a_blocking_receiver(
    pair: tuple[LoopbackBus, LoopbackBus],
) -> None:
    """The wake-up is taken only while a receiver waits: every frame still arrives, in order."""
    a, b = pair
    n = 2000

    def send_all() -> None:
        for k in range(n):
            a.send(can.Message(arbitration_id=k % 0x7FF, is_extended_id=False, data=k.to_bytes(4, "little")))
            if k % 7 == 0:
                time.sleep(0)  # let the receiver block now and then

    sender = threading.Thread(target=send_all)
    sender.start()
    got: list[int] = []
    while len(got) < n:
        msg = b.recv(5.0)
        assert msg is not None, f"a blocking recv missed its wake-up after {len(got)} frames"
        got.append(int.from_bytes(msg.data, "little"))
    sender.join()
    assert got == list(range(n))
