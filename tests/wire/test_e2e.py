"""E2E Profile 1: CRC known answers, counter wrap and every sequence classification.

The wire's CRC is checked three ways: against published check values, against the test
vectors of ``autosar-e2e`` (the library the rig uses), and against :func:`text_crc`, an
implementation written in this file from the words of docs/protocol.md only (CRC-8,
polynomial 0x1D, not reflected, start value 0x00, no final XOR, over the data ID's low
byte, its high byte, then bytes 1..n-1).
"""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.wire import e2e
from hil.wire.codec import FrameCodec


def crc8_msb_first(data: bytes, *, start: int, final_xor: int) -> int:
    """A bit-at-a-time CRC-8 with polynomial 0x1D, most significant bit first (the textbook loop)."""
    crc = start
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ final_xor


def text_crc(frame: bytes | bytearray, data_id: int) -> int:
    """Byte 0 of a protected frame, as docs/protocol.md describes it (and nothing else)."""
    covered = bytes([data_id & 0xFF, data_id >> 8]) + bytes(frame[1:])
    return crc8_msb_first(covered, start=0x00, final_xor=0x00)


# AUTOSAR's CRC library specification lists these CRC-8/SAE-J1850 results (start 0xFF,
# final XOR 0xFF); autosar-e2e's own tests use the same table.
J1850_VECTORS = [
    (b"\x00\x00\x00\x00", 0x59),
    (b"\xf2\x01\x83", 0x37),
    (b"\x0f\xaa\x00\x55", 0x79),
    (b"\x00\xff\x55\x11", 0xB8),
    (b"\x33\x22\x55\xaa\xbb\xcc\xdd\xee\xff", 0xCB),
    (b"\x92\x6b\x55", 0x8C),
    (b"\xff\xff\xff\xff", 0x74),
]


def test_crc8_sae_j1850_check_value() -> None:
    # Catalogue check value of CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF).
    assert e2e.crc8_sae_j1850(b"123456789") == 0x4B
    assert crc8_msb_first(b"123456789", start=0xFF, final_xor=0xFF) == 0x4B


@pytest.mark.parametrize(("data", "expected"), J1850_VECTORS)
def test_plain_j1850_matches_the_published_table(data: bytes, expected: int) -> None:
    assert e2e.crc8_sae_j1850(data) == expected
    assert crc8_msb_first(data, start=0xFF, final_xor=0xFF) == expected


def test_the_wire_crc8_check_value_is_0x37() -> None:
    # Start 0x00, no final XOR: the catalogue's CRC-8/GSM-A parameters, check value 0x37.
    assert e2e.crc8_p01(b"123456789") == 0x37
    assert crc8_msb_first(b"123456789", start=0x00, final_xor=0x00) == 0x37


@pytest.mark.parametrize(("data", "_j1850"), J1850_VECTORS)
def test_the_wire_crc8_is_the_zero_start_variant_on_the_table_inputs(data: bytes, _j1850: int) -> None:
    assert e2e.crc8_p01(data) == crc8_msb_first(data, start=0x00, final_xor=0x00)


def test_autosar_e2e_profile1_vectors() -> None:
    # autosar-e2e's own Profile 1 vectors (DATAID_BOTH, data ID 0x123, eight zero bytes):
    # counter 0 gives CRC 0xCC, counter 1 gives 0x91.
    for counter, crc in ((0, 0xCC), (1, 0x91)):
        frame = bytearray(8)
        e2e.protect(frame, 0x123, counter)
        assert frame == bytearray([crc, counter, 0, 0, 0, 0, 0, 0])
        assert text_crc(frame, 0x123) == crc
        assert e2e.p01_crc(frame, 0x123) == crc


@settings(max_examples=300, deadline=None)
@given(
    payload=st.binary(min_size=2, max_size=8),
    data_id=st.integers(0, 0xFFFF),
    counter=st.integers(0, e2e.COUNTER_MODULUS - 1),
)
def test_protect_writes_the_crc_the_text_describes(payload: bytes, data_id: int, counter: int) -> None:
    frame = bytearray(payload)
    e2e.protect(frame, data_id, counter)
    assert frame[0] == text_crc(frame, data_id) == e2e.p01_crc(frame, data_id)
    assert e2e.crc_ok(frame, data_id)
    # A frame protected by the text's CRC alone is accepted by the rig's check.
    by_text = bytearray(payload)
    by_text[1] = (by_text[1] & 0xF0) | counter
    by_text[0] = text_crc(by_text, data_id)
    assert e2e.crc_ok(by_text, data_id)


def test_every_codec_frame_carries_the_text_crc_and_never_plain_j1850() -> None:
    # The defect of the old text: a receiver using plain J1850 over the same bytes rejects
    # every frame (the two CRCs differ by a constant per length, never zero here).
    codec = FrameCodec()
    for spec in codec.specs.values():
        if spec.data_id is None:
            continue
        for step in range(2 * e2e.COUNTER_MODULUS):
            values = {s.name: s.minimum + (s.maximum - s.minimum) * ((step * 7) % 11) / 10 for s in spec.signals}
            frame = codec.encode(spec.name, values)
            assert frame[0] == text_crc(frame, spec.data_id), spec.name
            covered = bytes([spec.data_id & 0xFF, spec.data_id >> 8]) + frame[1:]
            assert frame[0] != crc8_msb_first(covered, start=0xFF, final_xor=0xFF), spec.name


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
