"""The node's receive and transmit paths: the compiled fast path, the drain and the readable reference agree.

Every frame kind a bus can deliver (valid, skipped, repeated, wrong sequence, bad CRC, bad length,
unknown identifier, standard/extended mismatch, remote and error frames) goes through
:meth:`RxPath.take`, :meth:`RxPath.drain` and :class:`ReferenceRxPath` (the codec's decode); the
statuses, the counts and the values must be the same.
"""

from __future__ import annotations

import random
from collections import deque
from collections.abc import Callable

import can
import numpy as np
import pytest

from hil.rig.frames import (
    COMMAND_ORDER,
    FEEDBACK_ORDER,
    FEEDBACK_TIMES,
    EncoderKernel,
    Feedback,
    NodeTx,
    ReferenceRxPath,
    RxFrame,
    RxPath,
    drain,
    kernel_message,
)
from hil.wire.codec import FrameCodec, RxStatus
from hil.wire.kernels import FrameKernel


def _frames(seed: int, n: int = 400) -> list[can.Message]:
    """A stream of the rig's frames with every kind of damage, reproducibly."""
    rnd = random.Random(seed)
    tx = FrameCodec()
    orders = {**FEEDBACK_ORDER, **COMMAND_ORDER}
    names = [name for name in tx.specs if name in orders]
    kernels = {name: FrameKernel(tx, name, order=orders[name]) for name in names}
    out: list[can.Message] = []
    last: dict[str, can.Message] = {}
    for _ in range(n):
        name = rnd.choice(names)
        kernel = kernels[name]
        spec = kernel.spec
        values = np.array([rnd.uniform(s.minimum, s.maximum) for s in spec.in_order(orders[name])])
        if rnd.random() < 0.1:
            values[rnd.randrange(len(values))] = np.nan  # SNA where the signal has one (else clipped... or refused)
            if any(s.sna_raw is None for s in spec.in_order(orders[name])):
                values = np.nan_to_num(values)
        if rnd.random() < 0.1:
            kernel.tx_counter = rnd.randrange(15)  # a jump: skipped or wrong sequence
        msg = kernel_message(kernel, values)
        kind = rnd.random()
        if kind < 0.05 and name in last:
            msg = last[name]  # repeated
        elif kind < 0.10:
            msg.data[rnd.randrange(1, len(msg.data))] ^= 1 << rnd.randrange(8)  # bad CRC
        elif kind < 0.13:
            msg = can.Message(arbitration_id=spec.frame_id, data=msg.data[:-1], is_extended_id=spec.is_extended_id)
        elif kind < 0.16:
            msg = can.Message(arbitration_id=0x7EF, data=msg.data, is_extended_id=False)  # unknown
        elif kind < 0.19:
            msg = can.Message(arbitration_id=spec.frame_id, data=msg.data, is_extended_id=not spec.is_extended_id)
        elif kind < 0.21:
            msg = can.Message(arbitration_id=spec.frame_id, is_remote_frame=True, is_extended_id=spec.is_extended_id)
        elif kind < 0.23:
            msg = can.Message(arbitration_id=spec.frame_id, is_error_frame=True, is_extended_id=spec.is_extended_id)
        msg.timestamp = rnd.random()
        last[name] = msg
        out.append(msg)
    return out


def _snapshot(frame: RxFrame | None) -> tuple[str, list[float]] | None:
    return None if frame is None else (frame[0], frame[1].tolist())


@pytest.mark.parametrize("seed", range(6))
def test_take_drain_and_the_codec_classify_and_count_every_frame_alike(seed: int) -> None:
    frames = _frames(seed)
    taken_codec, drained_codec, reference_codec = FrameCodec(), FrameCodec(), FrameCodec()
    taken, reference = RxPath(taken_codec), ReferenceRxPath(reference_codec)
    by_take = [_snapshot(taken.take(m)) for m in frames]
    by_reference = [_snapshot(reference.take(m)) for m in frames]
    drained = RxPath(drained_codec)
    queue = deque(frames)
    by_drain: list[tuple[str, list[float]] | None] = []
    seen = iter(range(len(frames)))

    def accept(frame: RxFrame, receive_time_s: float) -> bool:
        index = next(seen)
        while by_take[index] is None:  # the rejected frames are not handed over
            by_drain.append(None)
            index = next(seen)
        assert receive_time_s == frames[index].timestamp
        by_drain.append(_snapshot(frame))
        return True

    read = 0
    while queue:
        read += drain(lambda: queue.popleft() if queue else None, drained, accept, 7)
    ref_drained_codec = FrameCodec()
    ref_queue, by_ref_drain = deque(frames), []

    def keep(frame: RxFrame, receive_time_s: float) -> bool:
        by_ref_drain.append(_snapshot(frame))
        return True

    poll_ref = lambda: ref_queue.popleft() if ref_queue else None  # noqa: E731
    assert drain(poll_ref, ReferenceRxPath(ref_drained_codec), keep, len(frames) + 1) == len(frames)
    np.testing.assert_equal(by_ref_drain, [f for f in by_take if f is not None])  # NaN == NaN here
    assert ref_drained_codec.counts == taken_codec.counts
    by_drain += [None] * (len(frames) - len(by_drain))
    assert read == len(frames)
    np.testing.assert_equal(by_take, by_reference)
    np.testing.assert_equal(by_drain, by_take)
    assert taken_codec.counts == reference_codec.counts == drained_codec.counts
    kinds = {status for status, n in taken_codec.counts.items() if n}
    assert {RxStatus.OK, RxStatus.BAD_CRC, RxStatus.UNKNOWN_ID, RxStatus.NOT_DATA} <= kinds, kinds


def test_drain_counts_what_it_read_even_when_accept_raises() -> None:
    codec = FrameCodec()
    rx = RxPath(codec)
    frames = [m for m in _frames(1, 60) if RxPath(FrameCodec()).take(m) is not None][:3]
    queue = deque(frames)

    def accept(frame: RxFrame, receive_time_s: float) -> bool:
        raise RuntimeError("the consumer failed")

    with pytest.raises(RuntimeError):
        drain(lambda: queue.popleft() if queue else None, rx, accept, 10)
    assert sum(codec.counts.values()) == 1


def test_feedback_accept_takes_the_values_of_each_frame_into_its_channels() -> None:
    codec = FrameCodec()
    tx = NodeTx(codec, "ACT", 1e-3)
    rx = RxPath(FrameCodec())
    fb = Feedback()
    for k in range(3):  # the same buffers frame after frame: the cached views must follow them
        force = np.array([1000.0 * k + 10, -20.0, 30.0, 0.0, 1.0, float(k % 2)])
        spool = np.array([1e-4, -1e-4, 2e-4 * k, 0, 1, 2, 1, 0, 0, 0, 1, 1], dtype=float)
        for name, values in (("FbForce", force), ("FbSpoolStatus", spool)):
            frame = rx.take(kernel_message(tx.kernel(name), values))
            assert frame is not None
            assert fb.accept(frame, 0.5 + k)
        np.testing.assert_allclose(fb.force_N, force[:3], rtol=1e-3)
        assert fb.fail_safe.tolist() == [False, True, bool(k % 2)]
        np.testing.assert_allclose(fb.spool_m, spool[:3], atol=1e-6)
        assert fb.mode.tolist() == [0, 1, 2]
        assert fb.command_timeout.tolist() == [True, False, False]
        assert fb.supply_low.tolist() == [False, True, True]
        assert fb.force_time_s == 0.5 + k


def test_the_readable_transmit_path_sends_the_kernels_bytes() -> None:
    compiled, readable = NodeTx(FrameCodec(), "ACT", 1e-3), FrameCodec()
    for name, order in FEEDBACK_ORDER.items():
        kernel, encoder = compiled.kernel(name), EncoderKernel(readable, name, order)
        assert encoder.names == kernel.names
        for k in range(20):  # across the alive counter's wrap
            values = np.linspace(-1e9, 1e9, len(order)) * (k % 3)  # clipped to the signals' ranges
            a, b = kernel_message(kernel, values), kernel_message(encoder, values)
            assert (a.arbitration_id, bytes(a.data)) == (b.arbitration_id, bytes(b.data)), (name, k)


def _feedback_state(fb: Feedback) -> list[object]:
    return [
        fb.samples.tolist(),
        fb.status.tolist(),
        fb.scalars.tolist(),
        fb.mode.tolist(),
        fb.actuator_heartbeat,
        fb.sim_ack_tick,
        fb.sim_ack_values,
    ]


def _poller(frames: list[can.Message]) -> Callable[[], can.Message | None]:
    queue = deque(frames)
    return lambda: queue.popleft() if queue else None


@pytest.mark.parametrize("seed", range(6))
def test_drain_feedback_stores_what_accept_stores_and_counts_the_same(seed: int) -> None:
    """The compiled feedback receive (one call a batch) against drain + Feedback.accept and the readable path,
    in batches of a few frames as ticks read them, each batch on a cleared Feedback."""
    frames = _frames(seed, 600)
    codecs = {name: FrameCodec() for name in ("compiled", "accept", "reference")}
    compiled, by_accept = RxPath(codecs["compiled"]), RxPath(codecs["accept"])
    feedback_ids = {i for i, k in compiled.receiver.by_id.items() if k.spec.name in FEEDBACK_TIMES}
    reference = ReferenceRxPath(codecs["reference"])
    feedbacks = {name: Feedback() for name in codecs}
    rnd = random.Random(seed)
    batches_with_fused_frames = 0
    while frames:
        batch = frames[: rnd.randint(1, 6)]
        frames = frames[len(batch) :]
        for fb in feedbacks.values():
            fb.clear()
        assert compiled.drain_feedback(_poller(batch), feedbacks["compiled"], len(batch)) == len(batch)
        assert by_accept.drain(_poller(batch), feedbacks["accept"].accept, len(batch)) == len(batch)
        assert reference.drain_feedback(_poller(batch), feedbacks["reference"], len(batch)) == len(batch)
        states = {name: _feedback_state(fb) for name, fb in feedbacks.items()}
        np.testing.assert_equal(states["compiled"], states["accept"])  # NaN == NaN here
        np.testing.assert_equal(states["compiled"], states["reference"])
        batches_with_fused_frames += any(m.arbitration_id in feedback_ids for m in batch)
    assert codecs["compiled"].counts == codecs["accept"].counts == codecs["reference"].counts
    assert batches_with_fused_frames > 50


def test_a_subclass_that_watches_every_frame_sees_them_through_drain_feedback() -> None:
    """A receive path that overrides ``take`` (campaigns tally every frame there) is not bypassed."""
    seen: list[int] = []

    class Watching(RxPath):
        def take(self, msg: can.Message) -> RxFrame | None:
            seen.append(msg.arbitration_id)
            return super().take(msg)

        def drain(
            self, poll: Callable[[], can.Message | None], accept: Callable[[RxFrame, float], bool], budget: int
        ) -> int:
            return self.drain_each(poll, accept, budget)

    frames = _frames(3, 50)
    fb, plain_fb = Feedback(), Feedback()
    assert Watching(FrameCodec()).drain_feedback(_poller(frames), fb, 100) == 50
    assert seen == [m.arbitration_id for m in frames]
    RxPath(FrameCodec()).drain_feedback(_poller(frames), plain_fb, 100)
    np.testing.assert_equal(_feedback_state(fb), _feedback_state(plain_fb))


def test_odd_messages_are_classified_as_the_codec_classifies_them_and_never_raise() -> None:
    """Messages no python-can bus gives but a caller may build: a payload longer than any frame (on a known and
    an unknown identifier), a memoryview or list payload, no receive time. The batch receive records and
    classifies them as the readable path does."""
    tx = NodeTx(FrameCodec(), "ACT", 1e-3)
    good = kernel_message(tx.kernel("FbPosition"), np.array([1e-3, 2e-3, 3e-3]))
    position = good.arbitration_id
    odd = [
        can.Message(arbitration_id=position, data=bytes(72), is_extended_id=False, is_fd=True),
        can.Message(arbitration_id=0x7EE, data=bytes(72), is_extended_id=False, is_fd=True),
        can.Message(arbitration_id=position, data=bytes(good.data[:-1]), is_extended_id=False),
        good,
    ]
    as_view = kernel_message(tx.kernel("FbPosition"), np.array([4e-3, 5e-3, 6e-3]))
    as_view.data = memoryview(bytes(as_view.data))  # type: ignore[assignment]
    as_list = kernel_message(tx.kernel("FbPosition"), np.array([7e-3, 8e-3, 9e-3]))
    as_list.data = list(as_list.data)  # type: ignore[assignment]
    as_list.timestamp = None  # type: ignore[assignment]
    odd += [as_view, as_list]
    compiled_codec, reference_codec = FrameCodec(), FrameCodec()
    compiled, reference = RxPath(compiled_codec), ReferenceRxPath(reference_codec)
    fb, ref_fb = Feedback(), Feedback()
    assert compiled.drain_feedback(_poller(odd), fb, 100) == len(odd)
    assert reference.drain_feedback(_poller(odd), ref_fb, 100) == len(odd)
    assert compiled_codec.counts == reference_codec.counts
    assert compiled_codec.counts[RxStatus.BAD_LENGTH] == 2 and compiled_codec.counts[RxStatus.UNKNOWN_ID] == 1
    np.testing.assert_allclose(fb.position_m, [7e-3, 8e-3, 9e-3], atol=1e-6)
    np.testing.assert_equal(fb.position_m, ref_fb.position_m)


def test_collect_reads_at_most_its_budget_and_leaves_the_rest_waiting() -> None:
    frames = _frames(2, 30)
    queue = deque(frames)
    rx = RxPath(FrameCodec(), capacity=4)
    assert rx.collect(lambda: None, 10, queue) == 10 and len(queue) == 20  # grows its records for the budget
    assert len(rx.records) >= 10 * 96
    assert rx.collect(_poller(list(queue)), 50) == 20
