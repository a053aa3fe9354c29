"""NodeTx: the precomputed schedule and the encoder-backed frames equal the plain codec's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.rig.frames import (
    CURRENT_SIGNALS,
    MODE_CMD_SIGNALS,
    NodeTx,
    current_values,
    heartbeat_values,
    mode_values,
)
from hil.wire.codec import EncodeRangeError, FrameCodec, UnknownMessageError


@pytest.mark.parametrize("period", [1e-3, 2e-3, 3e-3, 7e-4, 0.02, 0.1])
@pytest.mark.parametrize("sender", ["CTRL", "ACT"])
def test_due_equals_the_schedule_tick_by_tick(period: float, sender: str) -> None:
    tx = NodeTx(FrameCodec(), sender, period)
    cycle = math.lcm(*(e.period_ticks for e in tx.entries))
    for tick in [*range(-3, 3 * cycle + 5), 10**9 + 7, 2**40 + 3]:
        assert tx.due(tick) == [e.name for e in tx.entries if e.due(tick)], tick


def test_due_without_a_table_and_after_the_entries_change() -> None:
    codec = FrameCodec()
    tx = NodeTx(codec, "ACT", 1e-3)
    tx.MAX_DUE_TABLE = 1  # longer cycles: computed per tick
    assert [tx.due(k) for k in range(250)] == [[e.name for e in tx.entries if e.due(k)] for k in range(250)]
    tx = NodeTx(codec, "ACT", 1e-3)
    assert tx.due(0) == ["FbForce", "FbPosition"]
    tx.entries = tuple(e for e in tx.entries if e.name != "FbPosition")
    assert tx.due(0) == ["FbForce"]
    tx.entries = ()
    assert tx.due(0) == []


def test_message_is_the_codecs_message() -> None:
    reference, codec = FrameCodec(), FrameCodec()
    tx = NodeTx(codec, "CTRL", 1e-3)
    for k in range(20):
        values = current_values(np.array([0.01 * k, -0.2, 0.7]))  # 0.7 A clips, as NodeTx always did
        expected = reference.encode_message("CmdCurrent", values, clip=True)
        msg = tx.message("CmdCurrent", values)
        assert (msg.arbitration_id, msg.is_extended_id, bytes(msg.data)) == (
            expected.arbitration_id,
            expected.is_extended_id,
            bytes(expected.data),
        )
        heartbeat = heartbeat_values("Ctrl", 1, 0, codec)
        assert bytes(tx.message("HeartbeatCtrl", heartbeat).data) == reference.encode(
            "HeartbeatCtrl", heartbeat, clip=True
        )
    with pytest.raises(EncodeRangeError, match="outside"):
        tx.message("CmdCurrent", current_values(np.array([0.0, 0.9, 0.0])), clip=False)
    assert codec._tx_counter == reference._tx_counter


def test_message_errors_are_the_codecs() -> None:
    tx = NodeTx(FrameCodec(), "CTRL", 1e-3)
    values = dict(zip(CURRENT_SIGNALS, [0.0, 0.0, 0.0], strict=True))
    with pytest.raises(EncodeRangeError, match="no value given for signal ValveCurrent3"):
        tx.message("CmdCurrent", {k: v for k, v in values.items() if k != "ValveCurrent3"})
    with pytest.raises(EncodeRangeError, match="no value given for signal ValveCurrent3"):
        tx.message("CmdCurrent", {"ValveCurrent1": 0.0, "ValveCurrent2": 0.0, "Bogus": 0.0})
    with pytest.raises(EncodeRangeError, match=r"no signal\(s\) Bogus"):
        tx.message("CmdCurrent", {**values, "Bogus": 0.0})
    with pytest.raises(UnknownMessageError, match="unknown message 'NoSuch'"):
        tx.message("NoSuch", {})
    assert tx.codec._tx_counter["CmdCurrent"] == 0


def test_encoder_is_cached_per_name_clip_and_order() -> None:
    tx = NodeTx(FrameCodec(), "ACT", 1e-3)
    assert tx.encoder("FbRudder") is tx.encoder("FbRudder")
    assert tx.encoder("FbRudder") is not tx.encoder("FbRudder", clip=False)
    reordered = tx.encoder("FbRudder", order=["RudderRate", "RudderAngle"])
    assert reordered is tx.encoder("FbRudder", order=("RudderRate", "RudderAngle"))
    assert reordered.names == ("RudderRate", "RudderAngle")


def test_value_helpers_take_arrays_and_lists() -> None:
    for currents in (np.array([0.1, -0.2, 0.3]), [0.1, -0.2, 0.3], np.array([0.1, -0.2, 0.3], dtype=np.float32)):
        values = current_values(currents)  # type: ignore[arg-type]
        assert list(values) == list(CURRENT_SIGNALS)
        assert values == {s: float(currents[i]) for i, s in enumerate(CURRENT_SIGNALS)}
        assert all(type(v) is float for v in values.values())
    for modes in (np.array([0, 1, 2]), [0, 1, 2]):
        values = mode_values(modes)
        assert values == dict(zip(MODE_CMD_SIGNALS, [0.0, 1.0, 2.0], strict=True))
        assert all(type(v) is float for v in values.values())
