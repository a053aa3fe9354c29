"""Compiled per-message encoders: byte for byte what FrameCodec.encode makes, errors and counters included."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.wire.codec import EncodeRangeError, FrameCodec, SignalSpec, UnknownMessageError

CODEC = FrameCodec()
MESSAGES = sorted(CODEC.specs)


def _edges(s: SignalSpec) -> list[float]:
    """Values on and just around the ends of the range and its half-step tolerance."""
    half = 0.5 * s.resolution
    out: list[float] = []
    for end in (s.minimum, s.maximum):
        for v in (end, end - half, end + half):
            out += [v, math.nextafter(v, -math.inf), math.nextafter(v, math.inf)]
    return out


def signal_value(s: SignalSpec) -> st.SearchStrategy[float]:
    """In range mostly; also NaN, infinities, far out of range, range edges, raw steps, ints, -0.0."""
    span = s.maximum - s.minimum
    steps = st.integers(min_value=s.raw_min, max_value=s.raw_max).map(lambda r: r * s.scale + s.offset)
    return st.one_of(
        st.floats(min_value=s.minimum, max_value=s.maximum, allow_nan=False),
        steps,
        steps.map(lambda v: v + 0.5 * s.scale),  # exactly half-way between two raw steps
        st.sampled_from(_edges(s)),
        st.floats(min_value=s.minimum - span, max_value=s.maximum + span, allow_nan=False),
        st.sampled_from([math.nan, math.inf, -math.inf, -0.0, 0.0]),
        st.integers(min_value=int(s.minimum) - 1, max_value=int(s.maximum) + 1).map(float),
    )


VALUES = {name: st.tuples(*(signal_value(s) for s in CODEC.spec(name).signals)).map(list) for name in MESSAGES}


def message_and_values() -> st.SearchStrategy[tuple[str, list[float]]]:
    return st.sampled_from(MESSAGES).flatmap(lambda name: st.tuples(st.just(name), VALUES[name]))


def _outcome(fn: Callable[..., bytes], *args: Any, **kwargs: Any) -> bytes | tuple[str, str]:
    """``fn(*args, **kwargs)``: its bytes, or the EncodeRangeError's text."""
    try:
        return fn(*args, **kwargs)
    except EncodeRangeError as exc:
        return ("EncodeRangeError", str(exc))


@pytest.mark.parametrize("compiled", [True, False], ids=["bit-layout", "cantools-fallback"])
@pytest.mark.parametrize("clip", [True, False], ids=["clip", "strict"])
@settings(max_examples=100, deadline=None)
@given(cases=st.lists(message_and_values(), min_size=1, max_size=20))
def test_encoder_equals_encode_byte_for_byte(compiled: bool, clip: bool, cases: list[tuple[str, list[float]]]) -> None:
    """Same bytes (or the same EncodeRangeError) as encode() for any values, counters stepping alike."""
    reference, fast = FrameCodec(compiled=compiled), FrameCodec(compiled=compiled)
    encoders = {name: fast.encoder(name, clip=clip) for name in MESSAGES}
    for name, values in cases:
        spec = reference.spec(name)
        assert encoders[name].names == tuple(s.name for s in spec.signals)  # the DBC's order by default
        expected = _outcome(reference.encode, name, dict(zip(encoders[name].names, values, strict=True)), clip=clip)
        got = _outcome(encoders[name].encode, values)
        assert got == expected, (name, values)
        assert fast._tx_counter == reference._tx_counter


@settings(max_examples=150, deadline=None)
@given(
    steps=st.lists(
        st.tuples(message_and_values(), st.sampled_from(["encode", "encoder", "message", "reordered"])),
        min_size=1,
        max_size=30,
    )
)
def test_both_paths_share_one_alive_counter(steps: list[tuple[tuple[str, list[float]], str]]) -> None:
    """Frames from encode() and from encoders interleave in one counter sequence per message."""
    reference, mixed = FrameCodec(), FrameCodec()
    for (name, values), path in steps:
        names = tuple(s.name for s in reference.spec(name).signals)
        by_name = dict(zip(names, values, strict=True))
        expected = _outcome(reference.encode, name, by_name, clip=True)
        if path == "encode":
            got = _outcome(mixed.encode, name, by_name, clip=True)
        elif path == "encoder":
            got = _outcome(mixed.encoder(name).encode, values)
        elif path == "message":
            got = _outcome(lambda e, v: bytes(e.message(v).data), mixed.encoder(name), values)
        else:
            order = names[::-1]
            got = _outcome(mixed.encoder(name, order=order).encode, [by_name[n] for n in order])
            if isinstance(expected, tuple):  # the error names the first bad value in *its* order
                assert isinstance(got, tuple), (name, values)
                continue
        assert got == expected, (name, path, values)


def test_every_message_nominal_values_and_counter_wrap() -> None:
    reference, fast = FrameCodec(), FrameCodec()
    for name in MESSAGES:
        spec = reference.spec(name)
        encoder = fast.encoder(name)
        values = [0.3 * s.minimum + 0.7 * s.maximum for s in spec.signals]
        for _ in range(2 * 15 + 1):  # past the wrap of the alive counter, twice
            assert encoder.encode(values) == reference.encode(name, dict(zip(encoder.names, values, strict=True)))


def test_nan_is_sna_and_out_of_range_clips_or_raises() -> None:
    reference, fast = FrameCodec(), FrameCodec()
    names = [s.name for s in reference.spec("FbForce").signals]
    values = [1000.0, math.nan, -3.0e6, 1.0, 0.0, 1.0]  # Force2 SNA, Force3 far below its range
    expected = reference.encode("FbForce", dict(zip(names, values, strict=True)), clip=True)
    assert fast.encoder("FbForce").encode(values) == expected
    strict = FrameCodec().encoder("FbForce", clip=False)
    with pytest.raises(EncodeRangeError, match=r"Force3 = -3e\+06 N is outside \[-250000, 250000\] N"):
        strict.encode(values)
    current = FrameCodec().encoder("CmdCurrent", clip=False)
    with pytest.raises(EncodeRangeError, match="ValveCurrent1: NaN given but the signal has no SNA value"):
        current.encode([math.nan, 0.0, 0.0])
    with pytest.raises(EncodeRangeError, match=r"ValveCurrent2 = 0.7 A is outside \[-0.5, 0.5\] A"):
        current.encode([0.0, 0.7, 0.0])


def test_a_failed_frame_does_not_advance_the_counter() -> None:
    codec = FrameCodec()
    encoder = codec.encoder("CmdCurrent", clip=False)
    with pytest.raises(EncodeRangeError):
        encoder.encode([0.0, 9.0, 0.0])
    assert codec._tx_counter["CmdCurrent"] == 0
    assert encoder.encode([0.0, 0.0, 0.0])[1] & 0x0F == 0


def test_wrong_number_of_values_order_and_unknown_message() -> None:
    codec = FrameCodec()
    with pytest.raises(EncodeRangeError, match=r"CmdCurrent: 2 values given for its 3 signals"):
        codec.encoder("CmdCurrent").encode([0.0, 0.0])
    with pytest.raises(EncodeRangeError, match=r"4 values given"):
        FrameCodec(compiled=False).encoder("CmdCurrent").encode([0.0] * 4)
    with pytest.raises(ValueError, match="order must name each of its signals once"):
        codec.encoder("CmdCurrent", order=("ValveCurrent1", "ValveCurrent1", "ValveCurrent2"))
    with pytest.raises(ValueError, match="order must name each of its signals once"):
        codec.encoder("CmdCurrent", order=("ValveCurrent1", "ValveCurrent2"))
    with pytest.raises(UnknownMessageError, match="unknown message 'NoSuch'"):
        codec.encoder("NoSuch")
    assert codec._tx_counter["CmdCurrent"] == 0


def test_message_carries_the_dbc_identifier_and_the_encoded_bytes() -> None:
    reference, fast = FrameCodec(), FrameCodec()
    for name in MESSAGES:
        spec = reference.spec(name)
        values = [0.5 * (s.minimum + s.maximum) for s in spec.signals]
        by_name = {s.name: v for s, v in zip(spec.signals, values, strict=True)}
        expected = reference.encode_message(name, by_name, clip=True)
        msg = fast.encoder(name).message(values)
        assert (msg.arbitration_id, msg.is_extended_id, msg.dlc, bytes(msg.data)) == (
            expected.arbitration_id,
            expected.is_extended_id,
            expected.dlc,
            bytes(expected.data),
        )
