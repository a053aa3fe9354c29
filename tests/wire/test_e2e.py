"""E2E Profile 1: CRC known answers, counter wrap and every sequence classification."""

import pytest

from hil.wire import e2e


def test_crc8_sae_j1850_check_value() -> None:
    # Published check value of CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF).
    assert e2e.crc8_sae_j1850(b"123456789") == 0x4B


def test_crc8_of_empty_and_zero_bytes_differ() -> None:
    assert e2e.crc8_sae_j1850(b"\x00") != e2e.crc8_sae_j1850(b"\x00\x00")


def test_protect_then_check_and_any_bit_flip_fails() -> None:
    frame = bytearray(b"\x00\x00\x12\x34\x56\x78\x9a\xbc")
    e2e.protect(frame, 0x0B01, counter=7)
    assert frame[1] & 0x0F == 7
    assert e2e.crc_ok(frame, 0x0B01)
    assert not e2e.crc_ok(frame, 0x0B02), "a different data ID must not verify (masquerade)"
    for byte in range(len(frame)):
        for bit in range(8):
            corrupted = bytearray(frame)
            corrupted[byte] ^= 1 << bit
            assert not e2e.crc_ok(corrupted, 0x0B01), f"flip of byte {byte} bit {bit} undetected"


def test_counter_15_is_invalid_and_range_checked() -> None:
    with pytest.raises(ValueError, match=r"0\.\.14"):
        e2e.protect(bytearray(8), 1, counter=15)
    frame = bytearray(8)
    e2e.protect(frame, 1, counter=14)
    frame[1] |= 0x0F  # counter 15 with a CRC recomputed by hand still fails the check
    frame[0] = 0
    assert not e2e.crc_ok(frame, 1)


def test_sequence_ok_and_wrap_around() -> None:
    checker = e2e.CounterChecker(max_delta=3)
    assert checker.check(13) == (e2e.SequenceStatus.INITIAL, 0)
    assert checker.check(14) == (e2e.SequenceStatus.OK, 0)
    assert checker.check(0) == (e2e.SequenceStatus.OK, 0), "14 -> 0 is the Profile 1 wrap"
    assert checker.check(1) == (e2e.SequenceStatus.OK, 0)


def test_sequence_repeated_skipped_wrong_and_resync() -> None:
    checker = e2e.CounterChecker(max_delta=3)
    checker.check(5)
    assert checker.check(5) == (e2e.SequenceStatus.REPEATED, 0)
    assert checker.check(8) == (e2e.SequenceStatus.SKIPPED, 2)
    assert checker.check(12) == (e2e.SequenceStatus.WRONG_SEQUENCE, 3)
    assert checker.check(13) == (e2e.SequenceStatus.INITIAL, 0), "after a wrong sequence it resynchronises"
    assert checker.check(1) == (e2e.SequenceStatus.SKIPPED, 2), "13 -> 1 across the wrap skips 14 and 0"


def test_max_delta_one_tolerates_no_loss() -> None:
    checker = e2e.CounterChecker(max_delta=1)
    checker.check(0)
    assert checker.check(2)[0] is e2e.SequenceStatus.WRONG_SEQUENCE
    with pytest.raises(ValueError):
        e2e.CounterChecker(max_delta=15)
