"""Random frames through the receive path: nothing escapes, everything is classified."""

from __future__ import annotations

import random

import can

from hil.wire.codec import FrameCodec, RxStatus


def test_random_frames_never_raise_and_are_all_classified() -> None:
    rng = random.Random(20261213)
    codec = FrameCodec()
    known_ids = [spec.frame_id for spec in codec.specs.values()]
    n_frames = 20_000
    for i in range(n_frames):
        extended = rng.random() < 0.2
        # Mostly known IDs, to reach the E2E and decode paths and not only unknown-ID.
        frame_id = rng.choice(known_ids) if rng.random() < 0.6 else rng.getrandbits(29 if extended else 11)
        is_fd = rng.random() < 0.3
        length = rng.randint(0, 64 if is_fd else 8)
        data = bytes(rng.getrandbits(8) for _ in range(length))
        msg = can.Message(
            arbitration_id=frame_id,
            is_extended_id=extended,
            is_fd=is_fd,
            data=data,
            is_remote_frame=(not is_fd and i % 997 == 0),
            is_error_frame=(i % 1499 == 0),
            check=False,
        )
        result = codec.decode_message(msg)
        assert isinstance(result.status, RxStatus)
    assert sum(codec.counts.values()) == n_frames
    # The fuzzer reached every rejection path that random bytes can reach.
    for status in (
        RxStatus.UNKNOWN_ID,
        RxStatus.BAD_LENGTH,
        RxStatus.BAD_CRC,
        RxStatus.ID_TYPE_MISMATCH,
        RxStatus.NOT_DATA,
    ):
        assert codec.counts[status] > 0, status


def test_random_payloads_with_valid_crc_are_counter_checked() -> None:
    """Frames forged with a correct CRC but random counters exercise the sequence checks."""
    from hil.wire import e2e

    rng = random.Random(7)
    codec = FrameCodec()
    spec = codec.spec("FbForce")
    assert spec.data_id is not None
    for _ in range(5_000):
        frame = bytearray(rng.getrandbits(8) for _ in range(spec.length))
        e2e.protect(frame, spec.data_id, rng.randrange(15))
        assert codec.decode(spec.frame_id, bytes(frame)).status in {
            RxStatus.OK,
            RxStatus.SKIPPED,
            RxStatus.REPEATED,
            RxStatus.WRONG_SEQUENCE,
        }
    assert codec.counts[RxStatus.REPEATED] > 0 and codec.counts[RxStatus.WRONG_SEQUENCE] > 0
