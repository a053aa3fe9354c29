"""The DBC's CAN FD frame layout (``--fd``): what it replaces, that it carries the classic signals at the
classic scalings on the classic ticks, round trips through the codec and the kernels, and that its broken
frames are counted rejections."""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator

import can
import cantools
import numpy as np
import pytest
from cantools.database.can import Database

from hil.rig.frames import FEEDBACK_ORDER, Commands, Feedback, NodeTx, RxPath, kernel_message
from hil.wire.codec import FrameCodec, MessageSpec, RxStatus
from hil.wire.database import dbc_path
from hil.wire.kernels import RX_STATUSES, FrameKernel
from hil.wire.schedule import (
    Schedule,
    fd_replaced,
    feedback_period_ticks,
    feedback_phase_ticks,
    layout_messages,
)

CODEC = FrameCodec()
FD_MESSAGES = sorted(name for name, spec in CODEC.specs.items() if spec.is_fd)


def test_the_fd_messages_are_marked_can_fd_as_cantools_reads_the_dbc() -> None:
    db = cantools.database.load_file(str(dbc_path()))
    assert isinstance(db, Database)
    assert sorted(m.name for m in db.messages if m.is_fd) == FD_MESSAGES == ["CmdCurrentFd", "FbForcePositionFd"]
    assert db.get_message_by_name("FbForcePositionFd").length == 16  # a CAN FD DLC step


def test_each_fd_message_replaces_the_classic_messages_whose_signals_it_carries() -> None:
    assert fd_replaced(CODEC) == {
        "CmdCurrent": "CmdCurrentFd",
        "FbForce": "FbForcePositionFd",
        "FbPosition": "FbForcePositionFd",
    }
    classic, fd = set(layout_messages(CODEC)), set(layout_messages(CODEC, fd=True))
    assert not classic & set(FD_MESSAGES) and set(FD_MESSAGES) <= fd
    assert classic - fd == set(fd_replaced(CODEC))
    assert classic & fd >= {"CmdMode", "FbRudder", "FbPressure", "FbSpoolStatus", "SimStep", "SimAck"}


FINER_IN_FD = {"FbForcePositionFd": {"Position1", "Position2", "Position3"}}
"""The FD signals the CAN FD layout carries at a finer resolution than the classic message they replace."""


@pytest.mark.parametrize("fd_name", FD_MESSAGES)
def test_fd_signals_have_the_classic_scalings_but_the_finer_positions(fd_name: str) -> None:
    """Every FD signal decodes as the classic one it replaces (scale, offset, range, raw range, SNA), except
    the piston positions: 0.1 um where FbPosition has 1 um, over the same range, the most negative raw value
    SNA as in every measured signal."""
    classic = [CODEC.spec(name) for name, by in fd_replaced(CODEC).items() if by == fd_name]
    fd_spec = CODEC.spec(fd_name)
    classic_signals = {sig.name: sig for spec in classic for sig in spec.signals}
    assert {sig.name for sig in fd_spec.signals} == set(classic_signals)
    finer = FINER_IN_FD.get(fd_name, set())
    for sig in fd_spec.signals:
        old = classic_signals[sig.name]
        if sig.name not in finer:
            assert sig == old, sig.name
            continue
        assert sig.resolution == pytest.approx(1e-7, rel=1e-12) and old.resolution == pytest.approx(1e-6, rel=1e-12)
        assert (sig.minimum, sig.maximum, sig.offset, sig.unit) == (old.minimum, old.maximum, old.offset, old.unit)
        assert sig.raw_min == sig.sna_raw == -(1 << 19) and sig.raw_max == (1 << 19) - 1  # 20 bits
        assert sig.raw_min * sig.scale <= sig.minimum and sig.raw_max * sig.scale >= sig.maximum  # +/- 50 mm fits
    assert fd_spec.data_id is not None
    assert fd_spec.data_id not in {spec.data_id for spec in CODEC.specs.values() if spec.name != fd_name}


def test_the_fine_positions_fit_the_16_byte_frame_with_its_header_and_the_forces() -> None:
    """0.1 um needs no longer frame: header, forces, flags and three 20-bit positions end at bit 124 of 128,
    no two fields overlapping (cantools' reading of the DBC)."""
    db = cantools.database.load_file(str(dbc_path()))
    assert isinstance(db, Database)
    message = db.get_message_by_name("FbForcePositionFd")
    fields = sorted((sig.start, sig.start + sig.length) for sig in message.signals)  # little-endian: bit ranges
    assert message.length == 16 and fields[-1][1] == 124
    assert all(end <= start for (_, end), (start, _) in itertools.pairwise(fields)), fields
    assert {sig.name: sig.length for sig in message.signals if sig.name.startswith("Position")} == {
        "Position1": 20,
        "Position2": 20,
        "Position3": 20,
    }


def test_a_sub_micrometre_position_survives_the_fd_frame_and_not_the_classic_one() -> None:
    """The codec and the compiled kernels both carry 0.1 um in FbForcePositionFd; FbPosition rounds to 1 um."""
    position = {"Position1": 1.23456e-3, "Position2": -0.0498766, "Position3": 3.3e-7}
    values = position | {f"Force{n}": 1234.0 for n in (1, 2, 3)} | {f"FailSafe{n}": 0.0 for n in (1, 2, 3)}
    tx, rx = FrameCodec(), FrameCodec()
    msg = tx.encode_message("FbForcePositionFd", values)
    result = rx.decode_message(msg)
    assert result.status is RxStatus.OK and result.values is not None
    got = [result.values[name] for name in position]
    np.testing.assert_allclose(got, [1.2346e-3, -0.0498766, 3e-7], rtol=0, atol=1e-12)
    kernel = FrameKernel(FrameCodec(), "FbForcePositionFd")
    assert bytes(kernel.frame(np.array([values[n] for n in kernel.names]))) == bytes(msg.data)
    out = np.zeros(len(kernel.names))
    assert RX_STATUSES[FrameKernel(FrameCodec(), "FbForcePositionFd").unpack(msg.data, out)] is RxStatus.OK
    np.testing.assert_array_equal([out[kernel.names.index(name)] for name in position], got)
    classic = rx.decode_message(tx.encode_message("FbPosition", position))
    assert classic.status is RxStatus.OK and classic.values is not None
    np.testing.assert_allclose(
        [classic.values[name] for name in position], [1.235e-3, -0.049877, 0.0], rtol=0, atol=1e-12
    )


def _signals_due(schedule: Schedule, tick: int) -> dict[str, set[str]]:
    due: dict[str, set[str]] = {}
    for entry in schedule.entries:
        if entry.due(tick):
            due.setdefault(entry.sender, set()).update(sig.name for sig in CODEC.spec(entry.name).signals)
    return due


def test_the_fd_layout_sends_the_same_signals_on_the_same_ticks_in_fewer_frames() -> None:
    """What makes a lockstep run over FD frames equal ``hil sim``: every quantity sampled on the classic ticks."""
    classic, fd = Schedule(CODEC, 1e-3), Schedule(CODEC, 1e-3, fd=True)
    classic_frames = fd_frames = 0
    for tick in range(math.lcm(*(e.period_ticks for e in classic.entries))):
        assert _signals_due(fd, tick) == _signals_due(classic, tick), tick
        classic_frames += sum(e.due(tick) for e in classic.entries)
        fd_frames += sum(e.due(tick) for e in fd.entries)
    assert fd_frames < classic_frames
    assert feedback_period_ticks(fd=True) == feedback_period_ticks()
    assert feedback_phase_ticks(fd=True) == feedback_phase_ticks()


def test_node_tx_switches_layout_and_every_tick_has_one_fd_feedback_frame() -> None:
    tx = NodeTx(FrameCodec(), "ACT", 1e-3)
    assert {"FbForce", "FbPosition"} <= set(tx.due(0)) and tx.current_command == "CmdCurrent"
    tx.use_layout(fd=True)
    assert all("FbForcePositionFd" in tx.due(k) and "FbForce" not in tx.due(k) for k in range(20))
    assert tx.current_command == "CmdCurrentFd"


def _values(spec: MessageSpec, rng: np.random.Generator) -> Iterator[dict[str, float]]:
    """Each signal at its minimum, its maximum, zero-ish, SNA (where it has one), then random values."""
    yield {s.name: s.minimum for s in spec.signals}
    yield {s.name: s.maximum for s in spec.signals}
    yield {s.name: s.quantize(0.5 * (s.minimum + s.maximum) + s.resolution) for s in spec.signals}
    yield {s.name: math.nan if s.sna_raw is not None else s.minimum for s in spec.signals}
    for _ in range(50):
        yield {s.name: float(rng.uniform(s.minimum, s.maximum)) for s in spec.signals}


@pytest.mark.parametrize("name", FD_MESSAGES)
def test_every_fd_signal_round_trips_through_the_codec_and_the_kernels(name: str) -> None:
    rng = np.random.default_rng(16)
    tx, rx = FrameCodec(), FrameCodec()
    spec = tx.spec(name)
    kernel = FrameKernel(FrameCodec(), name)
    out = np.zeros(len(kernel.names))
    for values in _values(spec, rng):
        msg = tx.encode_message(name, values)
        assert msg.is_fd and msg.bitrate_switch and len(msg.data) == spec.length
        result = rx.decode_message(msg)
        assert result.status is RxStatus.OK and result.values is not None
        expected = tx.quantize(name, values)
        for signal, value in expected.items():
            got = result.values[signal]
            assert got == value or (math.isnan(got) and math.isnan(value)), signal
            assert abs(got - values[signal]) <= 0.5 * spec.signal(signal).resolution + 1e-12 or math.isnan(got)
        # The compiled receive path reads the same numbers from the same bytes.
        assert RX_STATUSES[kernel.unpack(msg.data, out)] is RxStatus.OK
        np.testing.assert_array_equal(out, [result.values[n] for n in kernel.names])


def test_signals_that_cross_a_64_bit_word_of_a_long_frame_pack_and_unpack_as_the_codec() -> None:
    """The rig's FD frames put no field across bit 64; the wide kernel path must still be right for one."""
    dbc = """VERSION ""
BS_:
BU_: A
BO_ 1 Wide: 24 A
 SG_ Wide_CRC : 0|8@1+ (1,0) [0|255] "" A
 SG_ Wide_Counter : 8|4@1+ (1,0) [0|14] "" A
 SG_ Across : 56|17@1- (0.5,-3) [-32000|32000] "" A
 SG_ Unsigned : 120|13@1+ (1,0) [0|8191] "" A
 SG_ Last : 178|12@1- (1,0) [-2048|2047] "" A
 SG_ Flag : 191|1@1+ (1,0) [0|1] "" A
BA_DEF_ BO_ "E2EDataID" INT 0 65535;
BA_DEF_DEF_ "E2EDataID" 0;
BA_ "E2EDataID" BO_ 1 4660;
VAL_ 1 Across -65536 "SNA" ;
"""
    db = cantools.database.load_string(dbc, database_format="dbc")
    assert isinstance(db, Database)
    tx, rx, sender = FrameCodec(db), FrameCodec(db), FrameCodec(db)
    kernel = FrameKernel(sender, "Wide", clip=False)
    receiver = FrameKernel(FrameCodec(db), "Wide")
    rng = np.random.default_rng(64)
    out = np.zeros(len(kernel.names))
    for values in _values(tx.spec("Wide"), rng):
        reference = tx.encode("Wide", values)
        packed = kernel.frame(np.array([values[n] for n in kernel.names]))
        assert bytes(packed) == reference
        result = rx.decode(1, reference)
        assert result.status is RxStatus.OK and result.values is not None
        scaled = db.decode_message(1, reference, decode_choices=False)  # cantools' own bit layout
        assert isinstance(scaled, dict)
        for signal, value in result.values.items():
            assert math.isnan(value) or scaled[signal] == value, signal
        assert RX_STATUSES[receiver.unpack(reference, out)] is RxStatus.OK
        np.testing.assert_array_equal(out, [result.values[n] for n in receiver.names])


def _fd_frames(name: str, n: int) -> list[can.Message]:
    tx = FrameCodec()
    values = {s.name: s.quantize(0.3 * s.maximum) for s in tx.spec(name).signals}
    return [tx.encode_message(name, values) for _ in range(n)]


def test_broken_fd_frames_are_counted_rejections_and_never_raise() -> None:
    codec = FrameCodec()
    rx = RxPath(codec)
    good = _fd_frames("FbForcePositionFd", 6)
    assert rx.take(good[0]) is not None

    def variant(msg: can.Message, data: bytes | bytearray) -> can.Message:
        return can.Message(
            arbitration_id=msg.arbitration_id, is_extended_id=False, data=data, is_fd=True, bitrate_switch=True
        )

    last = bytearray(good[1].data)
    last[15] ^= 0x01  # a bit of the last byte: the CRC covers all 16 bytes, not the first 8
    counter_15 = bytearray(good[1].data)
    counter_15[1] |= 0x0F
    classic_image = FrameCodec().encode("FbForce", {s.name: 0.0 for s in codec.spec("FbForce").signals})
    broken = [
        variant(good[1], good[1].data[:15]),  # one byte short
        variant(good[1], bytes(good[1].data) + bytes(4)),  # the next FD length, 20 bytes
        variant(good[1], good[1].data[:8]),  # the classic length
        variant(good[1], last),
        variant(good[1], counter_15),
        variant(good[1], classic_image + classic_image),  # another message's E2E: CRC of the wrong data ID
        good[0],  # the same frame again: repeated
    ]
    assert all(rx.take(msg) is None for msg in broken)
    assert codec.counts[RxStatus.BAD_LENGTH] == 3
    assert codec.counts[RxStatus.BAD_CRC] == 3
    assert codec.counts[RxStatus.REPEATED] == 1
    assert rx.take(good[1]) is not None  # the stream goes on
    short_command = _fd_frames("CmdCurrentFd", 1)[0]
    assert rx.take(variant(short_command, short_command.data[:7])) is None
    assert codec.counts[RxStatus.BAD_LENGTH] == 4


def test_the_controller_and_the_emulator_take_the_fd_frames_into_their_views() -> None:
    codec = FrameCodec()
    rx = RxPath(codec)
    tx = NodeTx(FrameCodec(), "ACT", 1e-3, fd=True)
    order = FEEDBACK_ORDER["FbForcePositionFd"]
    force, fail_safe, position = [1e3, -2e3, math.nan], [0.0, 1.0, 0.0], [1e-3, -2e-3, 3e-3]
    kernel = tx.kernel("FbForcePositionFd")  # the layout's frame, packed as the emulator packs it
    frame = kernel_message(kernel, np.array(force + fail_safe + position))
    assert frame.is_fd and frame.bitrate_switch and frame.arbitration_id == kernel.spec.frame_id
    assert kernel.names == order
    frame.timestamp = 12.5
    fb = Feedback()
    taken = rx.take(frame)
    assert taken is not None and fb.accept(taken, frame.timestamp)
    np.testing.assert_array_equal(fb.force_N, force)
    np.testing.assert_array_equal(fb.position_m, position)
    assert fb.fail_safe.tolist() == [False, True, False]
    assert fb.force_time_s == fb.position_time_s == 12.5
    command = FrameCodec().encode_message(
        "CmdCurrentFd", {"ValveCurrent1": 0.1, "ValveCurrent2": -0.2, "ValveCurrent3": 0.0}
    )
    commands = Commands()
    taken = rx.take(command)
    assert taken is not None and commands.accept(taken, 0.0) and commands.take_fresh()
    np.testing.assert_array_equal(commands.current_A, [0.1, -0.2, 0.0])
