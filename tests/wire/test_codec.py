"""Codec: round trips through encode/protect/check/decode, errors, receive classifications."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.wire.codec import EncodeRangeError, FrameCodec, MessageSpec, RxStatus, UnknownMessageError
from hil.wire.database import DatabaseError, load_database_uncached

CODEC = FrameCodec()
MESSAGES = sorted(CODEC.specs)


def nominal_values(spec: MessageSpec) -> dict[str, float]:
    return {s.name: 0.5 * (s.minimum + s.maximum) for s in spec.signals}


@st.composite
def message_and_values(draw: st.DrawFn) -> tuple[str, dict[str, float]]:
    name = draw(st.sampled_from(MESSAGES))
    spec = CODEC.spec(name)
    values = {s.name: draw(st.floats(min_value=s.minimum, max_value=s.maximum, allow_nan=False)) for s in spec.signals}
    return name, values


@settings(max_examples=400, deadline=None)
@given(message_and_values())
def test_every_message_round_trips_within_one_resolution_step(case: tuple[str, dict[str, float]]) -> None:
    name, values = case
    tx, rx = FrameCodec(), FrameCodec()
    spec = tx.spec(name)
    data = tx.encode(name, values)
    assert len(data) == spec.length
    result = rx.decode(spec.frame_id, data, is_extended_id=spec.is_extended_id)
    assert result.status is RxStatus.OK, result
    assert result.values is not None
    for signal in spec.signals:
        assert abs(result.values[signal.name] - values[signal.name]) <= signal.resolution * 0.5 + 1e-12


@settings(max_examples=200, deadline=None)
@given(message_and_values())
def test_quantize_matches_the_wire(case: tuple[str, dict[str, float]]) -> None:
    name, values = case
    tx, rx = FrameCodec(), FrameCodec()
    spec = tx.spec(name)
    decoded = rx.decode(spec.frame_id, tx.encode(name, values)).values
    assert decoded == tx.quantize(name, values)


def test_out_of_range_names_the_signal_and_range(codec: FrameCodec) -> None:
    values = nominal_values(codec.spec("CmdCurrent"))
    values["ValveCurrent2"] = 0.7
    with pytest.raises(EncodeRangeError, match=r"ValveCurrent2 = 0.7 A is outside \[-0.5, 0.5\] A"):
        codec.encode("CmdCurrent", values)


def test_clip_only_when_asked(codec: FrameCodec, peer: FrameCodec) -> None:
    values = nominal_values(codec.spec("CmdCurrent"))
    values["ValveCurrent1"] = -3.0
    result = peer.decode(0x100, codec.encode("CmdCurrent", values, clip=True))
    assert result.values is not None and result.values["ValveCurrent1"] == pytest.approx(-0.5)


def test_missing_unknown_and_nan_without_sna(codec: FrameCodec) -> None:
    values = nominal_values(codec.spec("CmdCurrent"))
    del values["ValveCurrent3"]
    with pytest.raises(EncodeRangeError, match="no value given for signal ValveCurrent3"):
        codec.encode("CmdCurrent", values)
    values = {**nominal_values(codec.spec("CmdCurrent")), "Bogus": 1.0}
    with pytest.raises(EncodeRangeError, match=r"no signal.*Bogus"):
        codec.encode("CmdCurrent", values)
    values = {**nominal_values(codec.spec("CmdCurrent")), "ValveCurrent1": math.nan}
    with pytest.raises(EncodeRangeError, match="no SNA"):
        codec.encode("CmdCurrent", values)
    with pytest.raises(UnknownMessageError, match="unknown message 'NoSuch'"):
        codec.encode("NoSuch", {})


def test_nan_travels_as_sna(codec: FrameCodec, peer: FrameCodec) -> None:
    values = nominal_values(codec.spec("FbForce"))
    values["Force2"] = math.nan
    result = peer.decode(0x110, codec.encode("FbForce", values))
    assert result.status is RxStatus.OK and result.values is not None
    assert math.isnan(result.values["Force2"])
    assert not math.isnan(result.values["Force1"])


def test_each_receive_classification(codec: FrameCodec, peer: FrameCodec) -> None:
    values = nominal_values(codec.spec("FbPosition"))
    frames = [codec.encode("FbPosition", values) for _ in range(8)]
    assert peer.decode(0x111, frames[0]).status is RxStatus.OK
    assert peer.decode(0x111, frames[0]).status is RxStatus.REPEATED
    assert peer.decode(0x111, frames[1]).status is RxStatus.OK
    skipped = peer.decode(0x111, frames[3])
    assert skipped.status is RxStatus.SKIPPED and skipped.lost == 1
    wrong = peer.decode(0x111, frames[7])
    assert wrong.status is RxStatus.WRONG_SEQUENCE and wrong.lost == 3
    bad = bytearray(frames[4])
    bad[5] ^= 0x10
    assert peer.decode(0x111, bytes(bad)).status is RxStatus.BAD_CRC
    assert peer.decode(0x111, frames[4][:7]).status is RxStatus.BAD_LENGTH
    assert peer.decode(0x111, frames[4] + b"\x00").status is RxStatus.BAD_LENGTH
    assert peer.decode(0x555, frames[4]).status is RxStatus.UNKNOWN_ID
    assert peer.decode(0x111, frames[4], is_extended_id=True).status is RxStatus.ID_TYPE_MISMATCH
    assert peer.decode(0x111, b"", is_remote_frame=True).status is RxStatus.NOT_DATA
    assert peer.decode(0x111, frames[4], is_error_frame=True).status is RxStatus.NOT_DATA
    # Frames of another message with a valid CRC for *its* data ID do not pass as this one.
    other = codec.encode("FbForce", nominal_values(codec.spec("FbForce")))
    assert peer.decode(0x111, other).status is RxStatus.BAD_CRC
    assert sum(peer.counts.values()) == 13
    assert peer.counts[RxStatus.BAD_LENGTH] == 2


def test_unprotected_sim_frames_decode(codec: FrameCodec, peer: FrameCodec) -> None:
    data = codec.encode("SimStep", {"SimStepTick": 123456, "SimScenarioId": 7, "SimReset": 0, "SimStop": 0})
    result = peer.decode(0x7F0, data)
    assert result.status is RxStatus.OK and result.values is not None
    assert result.values["SimStepTick"] == 123456
    assert result.counter is None


def test_tx_counter_wraps_after_14(codec: FrameCodec) -> None:
    values = nominal_values(codec.spec("FbRudder"))
    counters = [codec.encode("FbRudder", values)[1] & 0x0F for _ in range(17)]
    assert counters == [*range(15), 0, 1]


def test_encode_message_builds_can_message(codec: FrameCodec) -> None:
    msg = codec.encode_message("CmdMode", {"ModeCmd1": 0, "ModeCmd2": 1, "ModeCmd3": 2})
    assert msg.arbitration_id == 0x101 and not msg.is_extended_id and msg.dlc == 3


def test_malformed_dbc_is_a_clear_error(tmp_path) -> None:  # type: ignore[no-untyped-def]
    bad = tmp_path / "bad.dbc"
    bad.write_text('VERSION ""\nBO_ 256 Broken: 8 CTRL\n SG_ X : 0|8@1+ (1,0) [0|255 "" ACT\n')
    with pytest.raises(DatabaseError, match=r"bad\.dbc: not a valid DBC"):
        load_database_uncached(bad)
    with pytest.raises(DatabaseError, match="no such file"):
        load_database_uncached(tmp_path / "missing.dbc")


@st.composite
def message_and_raw(draw: st.DrawFn) -> tuple[str, dict[str, int]]:
    name = draw(st.sampled_from(MESSAGES))
    message = CODEC.database.get_message_by_name(name)
    raw = {}
    for sig in message.signals:
        bits = sig.length
        lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if sig.is_signed else (0, (1 << bits) - 1)
        raw[sig.name] = draw(st.integers(min_value=lo, max_value=hi))
    return name, raw


@settings(max_examples=500, deadline=None)
@given(message_and_raw())
def test_compiled_bit_layout_equals_cantools_bit_for_bit(case: tuple[str, dict[str, int]]) -> None:
    """The codec packs with a compiled layout (faster); it must be exactly cantools' packing."""
    from hil.wire.codec import BitLayout

    name, raw = case
    message = CODEC.database.get_message_by_name(name)
    layout = BitLayout.of(message)
    assert layout is not None
    packed = layout.pack(raw)
    assert bytes(packed) == message.encode(raw, scaling=False, padding=False, strict=False)
    assert layout.unpack(packed) == message.decode(bytes(packed), decode_choices=False, scaling=False)


def test_decode_message_keeps_the_receive_time_and_decode_has_none() -> None:
    import can

    tx, rx = FrameCodec(), FrameCodec()
    msg = tx.encode_message("FbRudder", {"RudderAngle": 0.01, "RudderRate": 0.0})
    msg.timestamp = 1234.5678
    assert rx.decode_message(msg).timestamp_s == 1234.5678
    assert math.isnan(FrameCodec().decode(msg.arbitration_id, msg.data).timestamp_s)
    assert isinstance(msg, can.Message)
