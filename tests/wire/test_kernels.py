"""Compiled frame kernels: bit for bit the codec's bytes, statuses and values, and cantools' layout.

The references are the codec's readable paths (:class:`MessageEncoder`, :meth:`FrameCodec.decode`)
and cantools' own pack/unpack, for every message of the rig's DBC.
"""

from __future__ import annotations

import math
from typing import Any

import cantools
import numpy as np
import pytest
from cantools.database.can import Database
from hypothesis import given, settings
from hypothesis import strategies as st

from hil import jit
from hil.wire import e2e, kernels
from hil.wire.codec import EncodeRangeError, FrameCodec, RxStatus, SignalSpec
from hil.wire.kernels import RX_STATUSES, FrameKernel
from tests.compiled import dispatcher

CODEC = FrameCodec()
MESSAGES = sorted(CODEC.specs)


def bits(values: Any) -> list[int]:
    """The IEEE-754 bit patterns of ``values``: equal floats, NaN included, compare equal."""
    return [int(b) for b in np.asarray(values, dtype=np.float64).view(np.int64)]


def signal_values(sig: SignalSpec) -> st.SearchStrategy[float]:
    """In range, half raw steps (the rounding ties), the clipping edges, out of range, NaN and infinities."""
    step = sig.resolution
    ties = st.integers(sig.raw_min, sig.raw_max).map(lambda raw: (raw + 0.5) * sig.scale + sig.offset)
    edges = st.sampled_from(
        [sig.minimum, sig.maximum, sig.minimum - 0.5 * step, sig.maximum + 0.5 * step, math.nan, math.inf, -math.inf]
    )
    return st.one_of(
        st.floats(sig.minimum, sig.maximum),
        ties,
        edges,
        st.floats(sig.minimum - 3 * step, sig.maximum + 3 * step),
        st.floats(),
    )


def value_rows(name: str, max_frames: int = 20) -> st.SearchStrategy[list[list[float]]]:
    row = st.tuples(*(signal_values(sig) for sig in CODEC.spec(name).signals)).map(list)
    return st.lists(row, min_size=1, max_size=max_frames)


@pytest.mark.parametrize("clip", [True, False])
@pytest.mark.parametrize("name", MESSAGES)
def test_pack_gives_the_encoders_bytes_or_its_error(name: str, clip: bool) -> None:
    @settings(max_examples=60, deadline=None)
    @given(rows=value_rows(name))
    def check(rows: list[list[float]]) -> None:
        encoder = FrameCodec().encoder(name, clip=clip)
        kernel = FrameKernel(CODEC, name, clip=clip)
        for row in rows:
            counter_before = kernel.tx_counter
            out = bytearray(b"\xa5" * kernel.spec.length)
            try:
                expected = encoder.frame(row)
            except EncodeRangeError as exc:
                with pytest.raises(EncodeRangeError) as raised:
                    kernel.pack(np.array(row), out)
                assert str(raised.value) == str(exc)
                assert out == bytearray(b"\xa5" * kernel.spec.length), "nothing written on an error"
                assert kernel.tx_counter == counter_before, "the counter stays on an error"
                continue
            kernel.pack(np.array(row), out)
            assert out == expected, (row, out.hex(), expected.hex())

    check()


@pytest.mark.parametrize("name", MESSAGES)
def test_pack_is_cantools_layout_and_unpack_is_cantools_scaling(name: str) -> None:
    message = CODEC.database.get_message_by_name(name)
    sna = {s.name: s.sna_raw for s in CODEC.spec(name).signals}

    @settings(max_examples=60, deadline=None)
    @given(rows=value_rows(name, max_frames=5))
    def check(rows: list[list[float]]) -> None:
        kernel = FrameKernel(CODEC, name)
        receiver = FrameKernel(CODEC, name)
        for row in rows:
            try:
                frame = kernel.frame(np.array(row))
            except EncodeRangeError:
                continue  # NaN for a signal without SNA: no frame (checked against the encoder above)
            raw = message.decode(bytes(frame), scaling=False, decode_choices=False)
            assert isinstance(raw, dict)
            assert message.encode(raw, scaling=False, padding=False, strict=False) == frame
            decoded = message.decode(bytes(frame), scaling=True, decode_choices=False)
            assert isinstance(decoded, dict)
            scaled = {n: v for n, v in decoded.items() if isinstance(v, (int, float))}  # no choices asked
            out = np.full(len(kernel.names), -1.0)
            assert RX_STATUSES[receiver.unpack(frame, out)].accepted
            cantools_values = [math.nan if raw[n] == sna[n] else float(scaled[n]) for n in kernel.names]
            assert bits(out) == bits(cantools_values)

    check()


# One step of a receive sequence: what happens to the next frame on the wire.
STEPS = st.one_of(
    st.tuples(st.just("send")),
    st.tuples(st.just("repeat")),  # the last frame again (a replay)
    st.tuples(st.just("drop"), st.integers(1, 6)),  # frames lost on the way
    st.tuples(st.just("flip"), st.integers(0, 63)),  # one bit flipped
    st.tuples(st.just("length"), st.integers(0, 9)),  # truncated or padded
    st.tuples(st.just("forge"), st.binary(min_size=8, max_size=8), st.integers(0, 15)),  # random payload, right CRC
    st.tuples(st.just("reset")),  # the receiver resynchronises
)


@pytest.mark.parametrize("name", MESSAGES)
def test_unpack_classifies_and_decodes_as_the_codec(name: str) -> None:
    spec = CODEC.spec(name)

    @settings(max_examples=80, deadline=None)
    @given(steps=st.lists(STEPS, min_size=1, max_size=40), seed=st.integers(0, 2**32 - 1))
    def check(steps: list[tuple[Any, ...]], seed: int) -> None:
        rng = np.random.default_rng(seed)
        sender, codec = FrameCodec(), FrameCodec()
        encoder = sender.encoder(name)
        kernel = FrameKernel(CODEC, name)
        last = bytearray(encoder.frame([s.minimum for s in spec.signals]))
        for step in steps:
            kind = step[0]
            if kind == "reset":
                codec.reset_receiver(name)
                kernel.reset_receiver()
                continue
            if kind == "drop":
                for _ in range(step[1]):
                    encoder.frame([0.0] * len(spec.signals))
            if kind in ("send", "drop", "flip", "length"):
                row = [
                    float(rng.uniform(s.minimum, s.maximum)) if rng.random() < 0.9 else math.nan for s in spec.signals
                ]
                row = [
                    v if not math.isnan(v) or s.sna_raw is not None else 0.0
                    for v, s in zip(row, spec.signals, strict=True)
                ]
                last = encoder.frame(row)
            data = bytearray(last)
            if kind == "flip":
                data[step[1] // 8 % len(data)] ^= 1 << (step[1] % 8)
            elif kind == "length":
                data = (data + bytearray(8))[: step[1]]
            elif kind == "forge":
                data = bytearray(step[1][: spec.length])
                if spec.data_id is not None:
                    data[1] = (data[1] & 0xF0) | step[2]
                    data[0] = e2e.p01_crc(data, spec.data_id)
            expected = codec.decode(spec.frame_id, bytes(data), is_extended_id=spec.is_extended_id)
            out = np.full(len(kernel.names), -7.0)
            status = RX_STATUSES[kernel.unpack(bytes(data), out)]
            assert status is expected.status, (kind, data.hex())
            assert kernel.rx_counter == expected.counter
            assert kernel.rx_lost == expected.lost
            if expected.values is not None:
                assert bits(out) == bits([expected.values[n] for n in kernel.names])
            else:
                assert bits(out) == bits([-7.0] * len(kernel.names)), "a rejected frame writes no values"

    check()


def test_every_buffer_type_gives_the_same_result() -> None:
    codec = FrameCodec()
    frame = codec.encode("FbPosition", {"Position1": 0.01, "Position2": math.nan, "Position3": -0.049})
    results = []
    for data in (bytes(frame), bytearray(frame), np.frombuffer(frame, dtype=np.uint8)):
        kernel = FrameKernel(codec, "FbPosition")
        out = np.zeros(3)
        results.append((kernel.unpack(data, out), bits(out)))
    assert results[0] == results[1] == results[2]
    assert RX_STATUSES[results[0][0]] is RxStatus.OK
    packed = []
    for out_bytes in (bytearray(8), np.zeros(8, dtype=np.uint8)):
        FrameKernel(codec, "FbPosition").pack(np.array([0.01, math.nan, -0.049]), out_bytes)
        packed.append(bytes(out_bytes))
    assert (
        packed[0]
        == packed[1]
        == FrameCodec().encode("FbPosition", {"Position1": 0.01, "Position2": math.nan, "Position3": -0.049})
    )


def test_order_of_values_follows_the_names_given() -> None:
    order = ("Force3", "FailSafe1", "Force1", "FailSafe3", "Force2", "FailSafe2")
    kernel = FrameKernel(CODEC, "FbForce", order=order)
    encoder = FrameCodec().encoder("FbForce", order=order)
    row = [-1234.0, 1.0, 55000.0, 0.0, math.nan, 1.0]
    assert kernel.frame(np.array(row)) == encoder.frame(row)
    out = np.zeros(6)
    assert RX_STATUSES[FrameKernel(CODEC, "FbForce", order=order).unpack(kernel.frame(np.array(row)), out)].accepted
    assert bits(out) == bits([-1230.0, 1.0, 55000.0, 0.0, math.nan, 1.0])


def test_counter_wraps_14_to_0_and_can_be_set() -> None:
    kernel = FrameKernel(CODEC, "CmdMode")
    counters = [kernel.frame(np.zeros(3))[1] & 0x0F for _ in range(17)]
    assert counters == [*range(15), 0, 1]
    kernel.tx_counter = 9
    assert kernel.frame(np.zeros(3))[1] & 0x0F == 9
    with pytest.raises(ValueError, match=r"0\.\.14"):
        kernel.tx_counter = 15


def test_bad_arguments_are_typed_errors() -> None:
    kernel = FrameKernel(CODEC, "CmdCurrent")
    with pytest.raises(EncodeRangeError, match="2 values given for its 3 signals"):
        kernel.pack(np.zeros(2), bytearray(8))
    with pytest.raises(ValueError, match="4 bytes given for its 8-byte payload"):
        kernel.pack(np.zeros(3), bytearray(4))
    with pytest.raises(ValueError, match="room for 2 values"):
        kernel.unpack(bytes(8), np.zeros(2))
    with pytest.raises(ValueError, match="order must name each"):
        FrameKernel(CODEC, "CmdCurrent", order=("ValveCurrent1",))
    with pytest.raises(ValueError, match="max_delta_counter"):
        FrameKernel(CODEC, "CmdCurrent", max_delta_counter=15)


def test_a_message_the_kernels_cannot_compile_is_refused_by_name() -> None:
    dbc = """VERSION ""
BS_:
BU_: A
BO_ 1 Motorola: 2 A
 SG_ Big : 7|16@0+ (1,0) [0|65535] "" A
BO_ 2 Long: 8 A
 SG_ Small : 0|8@1+ (1,0) [0|255] "" A
"""
    db = cantools.database.load_string(dbc, database_format="dbc")
    assert isinstance(db, Database)
    codec = FrameCodec(db)
    with pytest.raises(ValueError, match=r"Motorola: no compiled frame kernel \(signal Big is big-endian"):
        FrameKernel(codec, "Motorola")
    assert set(kernels.frame_kernels(codec)) == {"Long"}


def test_max_delta_counter_follows_the_codec() -> None:
    codec = FrameCodec(max_delta_counter=1)
    sender = FrameCodec().encoder("FbRudder")
    kernel = FrameKernel(codec, "FbRudder")
    out = np.zeros(2)
    assert RX_STATUSES[kernel.unpack(sender.frame([0.0, 0.0]), out)] is RxStatus.OK
    sender.frame([0.0, 0.0])  # lost
    assert RX_STATUSES[kernel.unpack(sender.frame([0.0, 0.0]), out)] is RxStatus.WRONG_SEQUENCE
    assert kernel.rx_lost == 1


def test_warm_up_compiles_the_buffer_types_the_nodes_pass() -> None:
    jit.warm_up()
    assert "hil.wire.kernels" in jit.registered()
    packed = {str(sig[-1]) for sig in dispatcher(kernels.pack_frame).signatures}
    unpacked = {str(sig[-2]) for sig in dispatcher(kernels.unpack_frame).signatures}
    assert any("bytearray" in s for s in packed) and any("array(uint8" in s for s in packed)
    assert any("bytes" in s for s in unpacked) and any("bytearray" in s for s in unpacked)


# One frame on a busy, hostile bus: any identifier of the DBC or not, either identifier
# type, remote/error flags, and a valid, stale, corrupted, re-lengthed or forged payload.
BUS_FRAMES = st.tuples(
    st.sampled_from([*(CODEC.spec(n).frame_id for n in MESSAGES), 0x3FF, 0x1FFFFFFF]),
    st.sampled_from(["fresh", "fresh", "fresh", "stale", "flip", "length", "forge"]),
    st.integers(0, 63),
    st.booleans(),  # extended identifier
    st.sampled_from(["data", "data", "data", "data", "remote", "error"]),
    st.binary(min_size=0, max_size=8),
)


@settings(max_examples=150, deadline=None)
@given(frames=st.lists(BUS_FRAMES, min_size=1, max_size=60), seed=st.integers(0, 2**32 - 1))
def test_receiver_classifies_and_counts_every_frame_as_the_codec(frames: list[tuple[Any, ...]], seed: int) -> None:
    rng = np.random.default_rng(seed)
    sender, codec = FrameCodec(), FrameCodec()
    receiver = kernels.KernelReceiver(CODEC)
    last: dict[int, bytes] = {}
    for frame_id, kind, bit, extended, flag, junk in frames:
        spec = CODEC.spec_by_id(frame_id)
        data = junk
        if spec is not None:
            if kind != "forge":
                values = {s.name: float(rng.uniform(s.minimum, s.maximum)) for s in spec.signals}
                fresh = sender.encode(spec.name, values)
                data = last.get(frame_id, fresh) if kind == "stale" else fresh
                last[frame_id] = fresh
            if kind == "flip":
                mutable = bytearray(data)
                mutable[bit // 8 % len(mutable)] ^= 1 << (bit % 8)
                data = bytes(mutable)
            elif kind == "length":
                data = (data + bytes(8))[: bit % 10]
            extended = extended and rng.random() < 0.2  # mostly the right identifier type
        expected = codec.decode(
            frame_id, data, is_extended_id=extended, is_remote_frame=flag == "remote", is_error_frame=flag == "error"
        )
        code = receiver.receive(
            frame_id, data, is_extended_id=extended, is_remote_frame=flag == "remote", is_error_frame=flag == "error"
        )
        assert RX_STATUSES[code] is expected.status, (frame_id, kind, data.hex())
        if expected.values is not None:
            names = receiver.by_id[frame_id].names
            assert bits(receiver.values[frame_id]) == bits([expected.values[n] for n in names])
    assert [int(n) for n in receiver.counts] == [codec.counts[status] for status in RX_STATUSES]


def test_receiver_takes_python_can_messages_and_resets_one_message() -> None:
    import can

    sender = FrameCodec()
    receiver = kernels.KernelReceiver(CODEC, orders={"FbRudder": ("RudderRate", "RudderAngle")})
    frame = sender.encoder("FbRudder").message([0.1, -2.0])
    assert RX_STATUSES[receiver.receive_message(frame)] is RxStatus.OK
    assert bits(receiver.values[frame.arbitration_id]) == bits([-2.0, 0.1])
    assert RX_STATUSES[receiver.receive_message(frame)] is RxStatus.REPEATED
    receiver.reset_receiver("FbForce")
    assert RX_STATUSES[receiver.receive_message(frame)] is RxStatus.REPEATED, "another message's reset"
    receiver.reset_receiver("FbRudder")
    assert RX_STATUSES[receiver.receive_message(frame)] is RxStatus.OK, "after a reset the frame is initial"
    remote = can.Message(arbitration_id=frame.arbitration_id, is_remote_frame=True, is_extended_id=False)
    assert RX_STATUSES[receiver.receive_message(remote)] is RxStatus.NOT_DATA
