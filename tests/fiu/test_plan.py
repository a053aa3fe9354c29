"""Fault files: every packaged one reads; a bad one is a FaultFileError naming the file and the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.fiu.faults import Drop, Flood, Masquerade, Side, Silence
from hil.fiu.plan import FaultFileError, load_fault_plan, packaged_fault_plans, parse_fault_plan
from hil.scenario import ScenarioError
from hil.wire.codec import FrameCodec

CODEC = FrameCodec()


@pytest.mark.parametrize("name", packaged_fault_plans())
def test_every_packaged_fault_file_reads(name: str) -> None:
    plan = load_fault_plan(name)
    assert plan.faults and plan.description and plan.source.endswith(f"{name}.toml")


def test_a_file_reads_into_the_specs_it_says() -> None:
    plan = parse_fault_plan(
        """
        seed = 5
        [[fault]]
        kind = "drop"
        messages = ["FbForce", "FbPosition"]
        start_s = 0.1
        end_s = 0.3
        period_s = 0.05
        count = 2
        [[fault]]
        kind = "silence"
        sender = "ACT"
        start_s = 1.0
        end_s = 1.5
        [[fault]]
        kind = "flood"
        id = 0x010
        data = [1, 2, 3]
        side = "controller"
        starve = true
        [[fault]]
        kind = "masquerade"
        message = "FbForce"
        values = { Force2 = -500.0 }
        """,
        source="test.toml",
    )
    drop, silence, flood, masquerade = plan.faults
    assert plan.seed == 5
    assert drop == Drop(
        frozenset({CODEC.spec("FbForce").frame_id, CODEC.spec("FbPosition").frame_id}),
        start_s=0.1,
        end_s=0.3,
        count=2,
        period_s=0.05,
    )
    # a node's messages, without the lockstep handshake
    act = {s.frame_id for s in CODEC.specs.values() if "ACT" in s.senders and s.name != "SimAck"}
    assert isinstance(silence, Silence) and silence.targets == act and silence.restart
    assert isinstance(flood, Flood) and flood.flood_id == 0x10 and flood.payload == b"\x01\x02\x03"
    assert flood.sides == (Side.CONTROLLER,) and flood.starve
    assert isinstance(masquerade, Masquerade) and masquerade.values == (("Force2", -500.0),)


@pytest.mark.parametrize(
    ("text", "key", "reason"),
    [
        ('[[fault]]\nkind = "drop"', "fault[1].message", "a target is required"),
        ('[[fault]]\nkind = "smash"\nmessage = "FbForce"', "fault[1].kind", "must be one of"),
        ('[[fault]]\nkind = "drop"\nmessage = "FbFarce"', "fault[1].message", "unknown message 'FbFarce'"),
        ('[[fault]]\nkind = "drop"\nmessage = "FbForce"\ncuont = 3', "fault[1].cuont", "unknown key"),
        (
            '[[fault]]\nkind = "drop"\nmessage = "FbForce"\nstart_s = 2\nend_s = 1',
            "fault[1].end_s",
            "must be > start_s",
        ),
        ('[[fault]]\nkind = "drop"\nmessage = "FbForce"\ncount = 0', "fault[1].count", "must be >= 1"),
        ('[[fault]]\nkind = "drop"\nmessage = "FbForce"\nprobability = 1.5', "fault[1].probability", "(0, 1]"),
        ('[[fault]]\nkind = "dlc"\nmessage = "FbForce"\nlength = 9', "fault[1].length", "must be <= 8"),
        ('[[fault]]\nkind = "dlc"\nmessage = "FbForce"', "fault[1].length", "is required"),
        ('[[fault]]\nkind = "delay"\nmessage = "FbForce"', "fault[1].delay_s", "must be > 0"),
        ('[[fault]]\nkind = "delay"\nmessage = "FbForce"\ndelay_s = "1ms"', "fault[1].delay_s", "must be a number"),
        ('[[fault]]\nkind = "masquerade"\nmessage = "SimStep"\ncounter_offset = 1', "fault[1].message", "E2E"),
        ('[[fault]]\nkind = "masquerade"\nmessage = "FbForce"\nvalues = {Force9 = 1.0}', "fault[1].values", "Force9"),
        ('[[fault]]\nkind = "masquerade"\nmessage = "FbForce"', "fault[1].kind", "needs data_id"),
        ('[[fault]]\nkind = "id_swap"\nmessage = "FbForce"', "fault[1].to_message", "exactly one"),
        ('[[fault]]\nkind = "flood"\nmessage = "FbForce"', "fault[1].message", "frames of its own"),
        ('[[fault]]\nkind = "flood"\nside = "left"', "fault[1].side", "must be one of"),
        ('[[fault]]\nkind = "silence"\nsender = "GPS"', "fault[1].sender", "must be a DBC node"),
        ('[[fault]]\nkind = "bit_flip"\nmessage = "FbForce"\npositions = [64]', "fault[1].positions", "0..63"),
        ("fault = 3", "fault", "array of tables"),
        ("seed = -1", "seed", "must be >= 0"),
        ('colour = "red"', "colour", "unknown key"),
        ("[[fault]\n", "", "not valid TOML"),
    ],
)
def test_a_bad_file_names_the_file_the_key_and_the_reason(text: str, key: str, reason: str) -> None:
    with pytest.raises(FaultFileError) as info:
        parse_fault_plan(text, source="bad.toml")
    err = info.value
    assert isinstance(err, ScenarioError), "the scenario files' error family"
    assert (err.file, err.key) == ("bad.toml", key), str(err)
    assert reason in err.reason, str(err)


def test_a_missing_file_or_name_is_a_fault_file_error(tmp_path: Path) -> None:
    with pytest.raises(FaultFileError, match="cannot read"):
        load_fault_plan(tmp_path / "none.toml")
    with pytest.raises(FaultFileError, match="known: catalogue"):
        load_fault_plan("nonesuch")
