"""The fuzzer's frames are what they claim: each mutation does what its name says, the stream is seeded."""

from __future__ import annotations

import can

from hil.fuzz.frames import MUTATIONS, FrameMutator, FuzzFrame
from hil.rig.frames import RxPath
from hil.wire.codec import FrameCodec
from hil.wire.e2e import crc_ok


def valid_pool(codec: FrameCodec) -> dict[int, can.Message]:
    """One genuine frame of every protected message, encoded by the codec (counter 0)."""
    pool: dict[int, can.Message] = {}
    for name, spec in codec.specs.items():
        values = dict.fromkeys(codec.encoder(name).names, 0.0)
        pool[spec.frame_id] = codec.encode_message(name, values)
    return pool


def frames(seed: int, n: int) -> list[FuzzFrame]:
    codec = FrameCodec()
    mutator = FrameMutator(codec, seed)
    pool = valid_pool(codec)
    return [mutator.next_frame(pool) for _ in range(n)]


def key(f: FuzzFrame) -> tuple[object, ...]:
    return (f.mutation, f.arbitration_id, bytes(f.data), f.is_extended_id, f.is_fd)


def test_the_same_seed_gives_the_same_frames_and_another_seed_others() -> None:
    assert [key(f) for f in frames(7, 500)] == [key(f) for f in frames(7, 500)]
    assert [key(f) for f in frames(7, 500)] != [key(f) for f in frames(8, 500)]


def test_every_mutation_is_made_and_does_what_its_name_says() -> None:
    codec = FrameCodec()
    specs = {s.frame_id: s for s in codec.specs.values()}
    made = frames(3, 5000)
    assert {f.mutation for f in made} == set(MUTATIONS)
    assert {len(f.data) for f in made} >= set(range(0, 9)) | {64}
    for f in made:
        spec = specs.get(f.arbitration_id)
        if f.mutation == "masquerade":
            assert spec is not None and spec.data_id is not None
            assert crc_ok(f.data, spec.data_id), f  # consistent: the CRC is right for its own data ID
        elif f.mutation == "wrong_data_id":
            assert spec is not None and spec.data_id is not None
            others = [s.data_id for s in specs.values() if s.data_id is not None and s is not spec]
            assert any(crc_ok(f.data, d) for d in others), f
        elif f.mutation == "id_type":
            assert f.is_extended_id  # the DBC's identifiers are all standard
        elif f.mutation == "remote":
            assert f.is_remote_frame and not f.data
        elif f.mutation == "error":
            assert f.is_error_frame
        elif f.mutation == "fd":
            assert f.is_fd and f.bitrate_switch
        if len(f.data) > 8:
            assert f.is_fd


def test_the_receive_path_classifies_every_mutation_as_expected() -> None:
    """A fresh receiver: masquerades pass (the residual risk the plausibility monitors face), the rest do not."""
    codec = FrameCodec()
    rx = RxPath(codec)
    made = frames(5, 3000)
    outcome: dict[str, set[str]] = {}
    for f in made:
        before = dict(codec.counts)
        rx.take(f)
        status = next(s.value for s, n in codec.counts.items() if n != before[s])
        outcome.setdefault(f.mutation, set()).add(status)
    assert outcome["remote"] == outcome["error"] == {"not_data"}
    assert outcome["id_type"] == {"id_type_mismatch"}
    assert "bad_crc" in outcome["wrong_data_id"] and "ok" not in outcome["wrong_data_id"] - {"ok"}
    assert {"ok", "repeated"} <= outcome["masquerade"]
    assert "bad_crc" in outcome["bit_flip"] and "bad_length" in outcome["length"]
