"""Each bus fault over scripted frames: exact frames out, exact classification by a receiver's codec.

A stream of genuine FbForce frames (one a tick, counters 0, 1, 2...) goes through a
:class:`FaultInjector` on a scripted clock (tick k at k ms); what leaves is classified by a fresh
receiving :class:`FrameCodec`, the same checks both nodes run.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import pytest

from hil.fiu.faults import (
    BitFlip,
    BusFault,
    Delay,
    DlcChange,
    Drop,
    Duplicate,
    Flood,
    Frame,
    IdSwap,
    Masquerade,
    Reorder,
    Replay,
    Side,
    Silence,
)
from hil.fiu.injector import FaultInjector
from hil.wire import e2e
from hil.wire.codec import FrameCodec, RxResult, RxStatus

PERIOD_S = 1e-3
CODEC = FrameCodec()
FORCE = CODEC.spec("FbForce")
POSITION = CODEC.spec("FbPosition")
CMD = CODEC.spec("CmdCurrent")
FORCE_ID = FORCE.frame_id


def force_values(k: int) -> dict[str, float]:
    return {"Force1": 10.0 * k, "Force2": -10.0 * k, "Force3": 0.0, "FailSafe1": 0, "FailSafe2": 0, "FailSafe3": 0}


def force_stream(n: int) -> list[Frame]:
    """``n`` genuine FbForce frames (counters 0, 1, ... mod 15; Force1 = 10 N x k)."""
    codec = FrameCodec()
    return [Frame(FORCE_ID, codec.encode("FbForce", force_values(k))) for k in range(n)]


def run(
    faults: Sequence[BusFault], frames: Sequence[Frame], *, seed: int = 0, extra_ticks: int = 20
) -> tuple[list[tuple[int, Side, Frame]], FaultInjector]:
    """Frame k comes from the emulator at tick k; returns (tick, side, frame) of everything that left."""
    injector = FaultInjector(faults, seed=seed)
    out: list[tuple[int, Side, Frame]] = []
    for tick in range(len(frames) + extra_ticks):
        if tick < len(frames):
            injector.receive(Side.EMULATOR, frames[tick], tick, tick * PERIOD_S)
        out += [(tick, side, frame) for side, frame in injector.advance(tick, tick * PERIOD_S)]
    return out, injector


def received(out: Sequence[tuple[int, Side, Frame]]) -> list[RxResult]:
    codec = FrameCodec()
    return [codec.decode(f.arbitration_id, f.data, is_extended_id=f.is_extended_id) for _, _, f in out]


def statuses(out: Sequence[tuple[int, Side, Frame]]) -> list[RxStatus]:
    return [r.status for r in received(out)]


def force1(results: Sequence[RxResult]) -> list[float]:
    return [r.values["Force1"] for r in results if r.values is not None]


def targets(*specs: object) -> frozenset[int]:
    return frozenset(s.frame_id for s in specs)  # type: ignore[attr-defined]


def test_without_faults_every_frame_goes_through_unchanged_in_its_tick() -> None:
    frames = force_stream(30)
    out, injector = run([], frames)
    assert [(t, f) for t, _, f in out] == list(enumerate(frames))
    assert all(side is Side.CONTROLLER for _, side, _ in out)
    assert set(statuses(out)) == {RxStatus.OK}
    assert injector.received[Side.EMULATOR] == injector.released[Side.CONTROLLER] == 30


def test_single_drop_loses_exactly_one_frame_and_the_receiver_counts_the_gap() -> None:
    out, injector = run([Drop(targets(FORCE), start_s=0.005)], force_stream(20))
    assert [t for t, _, _ in out] == [k for k in range(20) if k != 5]
    assert statuses(out).count(RxStatus.SKIPPED) == 1 and statuses(out)[5] is RxStatus.SKIPPED
    events = injector.take_events()
    assert [(e.tick, e.time_s, e.action, e.message) for e in events] == [(5, 0.005, "drop", "FbForce")]


def test_a_burst_longer_than_the_counter_window_is_a_wrong_sequence_then_a_resync() -> None:
    out, _ = run([Drop(targets(FORCE), start_s=0.005, count=3)], force_stream(20))
    assert [t for t, _, _ in out] == [k for k in range(20) if k not in (5, 6, 7)]
    s = statuses(out)
    # counter 4 -> 8: a jump of 4 exceeds max_delta 3: rejected; the next frame resynchronises
    assert s[5] is RxStatus.WRONG_SEQUENCE and s[6] is RxStatus.OK
    assert s.count(RxStatus.WRONG_SEQUENCE) == 1


def test_periodic_drop_loses_one_frame_in_each_period() -> None:
    out, _ = run([Drop(targets(FORCE), start_s=0.0, period_s=0.010, end_s=0.045)], force_stream(60))
    lost = sorted(set(range(60)) - {t for t, _, _ in out})
    assert lost == [0, 10, 20, 30, 40]


def test_random_drop_is_reproducible_from_the_seed() -> None:
    fault = Drop(targets(FORCE), start_s=0.0, probability=0.3)
    a, ia = run([fault], force_stream(200), seed=4)
    b, _ = run([fault], force_stream(200), seed=4)
    c, _ = run([fault], force_stream(200), seed=5)
    assert a == b and a != c
    assert 200 - len(a) == ia.counts["drop"] == len(ia.take_events())


def test_untargeted_frames_pass_a_fault() -> None:
    codec = FrameCodec()
    frames = [Frame(POSITION.frame_id, codec.encode("FbPosition", {f"Position{n}": 0.0 for n in (1, 2, 3)}))] * 3
    out, _ = run([Drop(targets(FORCE), count=5), BitFlip(targets(FORCE))], frames)
    assert [f for _, _, f in out] == frames


def test_a_fault_that_never_met_a_frame_of_its_targets_is_named_idle() -> None:
    """An FbPosition fault on a stream of FbForce frames (as a classic message's fault on a CAN FD bus)
    did nothing: the injector names it; the FbForce fault that dropped a frame is not named."""
    faults = [Drop(targets(FORCE), start_s=0.005), BitFlip(targets(POSITION)), Drop(targets(FORCE), start_s=1.0)]
    _, injector = run(faults, force_stream(20))
    assert injector.acted == [1, 0, 0]
    assert injector.idle_faults() == ["#2 bit_flip on FbPosition", "#3 drop on FbForce"]


def test_delay_holds_each_frame_to_the_first_tick_at_or_after_its_release() -> None:
    out, _ = run([Delay(targets(FORCE), start_s=0.0, end_s=0.010, delay_s=0.0025)], force_stream(20))
    ticks = [t for t, _, _ in out]
    # frames 0..9 leave 2.5 ms later, at tick k + 3; after the window the queue drains in order
    # (10 and 11 leave behind 9, at tick 12), then frames pass undelayed
    assert ticks == [k + 3 for k in range(10)] + [12, 12, *range(12, 20)]
    assert [f for _, _, f in out] == force_stream(20)
    assert set(statuses(out)) == {RxStatus.OK}


def test_jitter_never_reorders_an_identifier_and_stays_within_its_bounds() -> None:
    frames = force_stream(100)
    out, injector = run([Delay(targets(FORCE), delay_s=0.001, jitter_s=0.004)], frames, seed=9)
    assert [f for _, _, f in out] == frames
    delays = [e.detail["delay_s"] for e in injector.take_events()]
    assert len(delays) == 100 and all(d >= 0.001 - 1e-12 for d in delays)
    # each leaves at the first tick at or after its release (own draw, or behind the frame before it)
    releases = [k * PERIOD_S + d for k, d in enumerate(delays)]
    assert all(b >= a for a, b in itertools.pairwise(releases))
    assert [t for t, _, _ in out] == [math.ceil(r / PERIOD_S - 1e-6) for r in releases]
    assert set(statuses(out)) == {RxStatus.OK}


def test_reorder_swaps_each_pair_and_the_receiver_rejects_the_late_one() -> None:
    frames = force_stream(10)
    out, _ = run([Reorder(targets(FORCE), start_s=0.0, end_s=0.004)], frames)
    sent = [frames.index(f) for _, _, f in out]
    assert sent == [1, 0, 3, 2, 4, 5, 6, 7, 8, 9]
    s = statuses(out)
    # 1 arrives first (initial), 0 is 14 behind: wrong sequence; 3 resyncs, 2 is behind it again
    assert s[:4] == [RxStatus.OK, RxStatus.WRONG_SEQUENCE, RxStatus.OK, RxStatus.WRONG_SEQUENCE]


def test_a_held_frame_leaves_after_max_hold_when_nothing_overtakes_it() -> None:
    frames = force_stream(1)
    out, injector = run([Reorder(targets(FORCE), max_hold_s=0.003)], frames)
    assert [(t, f) for t, _, f in out] == [(3, frames[0])]
    assert [e.action for e in injector.take_events()] == ["reorder_timeout"]


def test_duplicate_sends_the_same_bytes_again_and_the_receiver_sees_a_repeated_counter() -> None:
    frames = force_stream(10)
    out, _ = run([Duplicate(targets(FORCE), start_s=0.002, end_s=0.005, copies=2)], frames)
    assert len(out) == 16
    assert [f for t, _, f in out if t == 3] == [frames[3]] * 3
    s = statuses(out)
    assert s.count(RxStatus.REPEATED) == 6 and RxStatus.BAD_CRC not in s


def test_replay_with_the_counter_modulus_inserts_a_stale_frame_with_the_current_counter() -> None:
    frames = force_stream(40)
    out, _ = run([Replay(targets(FORCE), start_s=0.020, end_s=0.025)], frames)
    replayed = [f for t, _, f in out if t >= 20 and f != frames[t]]
    assert replayed == frames[5:10]
    s = statuses(out)
    assert s.count(RxStatus.REPEATED) == 5 and s.count(RxStatus.OK) == 40


def test_replay_instead_of_the_frame_passes_e2e_with_stale_values() -> None:
    frames = force_stream(40)
    out, _ = run([Replay(targets(FORCE), start_s=0.020, end_s=0.025, replace=True)], frames)
    results = received(out)
    assert all(r.status is RxStatus.OK for r in results), "E2E cannot see it: counters are the expected ones"
    forces = force1(results)
    assert forces[20:25] == [10.0 * k for k in range(5, 10)] and forces[25] == 250.0


def test_every_single_bit_flip_is_caught_by_the_crc() -> None:
    frames = force_stream(64)
    flipped: list[Frame] = []
    for bit in range(64):
        out, _ = run([BitFlip(targets(FORCE), positions=(bit,))], frames[bit : bit + 1])
        ((_, _, frame),) = out
        assert int.from_bytes(frame.data, "little") ^ int.from_bytes(frames[bit].data, "little") == 1 << bit
        flipped.append(frame)
    codec = FrameCodec()
    assert {codec.decode(f.arbitration_id, f.data).status for f in flipped} == {RxStatus.BAD_CRC}


def test_random_bit_flips_are_reproducible_and_rejected() -> None:
    fault = BitFlip(targets(FORCE), bits=3)
    a, ia = run([fault], force_stream(50), seed=2)
    b, _ = run([fault], force_stream(50), seed=2)
    assert a == b
    positions = [e.detail["positions"] for e in ia.take_events()]
    assert all(len(p) == 3 and len(set(p)) == 3 for p in positions)
    # 3-bit errors are not all within CRC-8's guarantee; in this seeded sample every one is caught
    assert set(statuses(a)) == {RxStatus.BAD_CRC}


def test_masquerade_with_a_wrong_data_id_is_a_bad_crc() -> None:
    out, _ = run([Masquerade(targets(FORCE), data_id=POSITION.data_id)], force_stream(10))
    assert set(statuses(out)) == {RxStatus.BAD_CRC}
    # and the CRC is the one of the other data ID: the position receiver's check would pass it
    assert all(e2e.crc_ok(f.data, POSITION.data_id or 0) for _, _, f in out)


def test_masquerade_with_a_stale_counter_and_a_valid_crc_fails_the_sequence_check() -> None:
    out, _ = run([Masquerade(targets(FORCE), start_s=0.005, end_s=0.006, counter_offset=-1)], force_stream(10))
    results = received(out)
    assert results[5].counter == 4 and results[5].status is RxStatus.REPEATED
    assert [r.status for r in results[6:]] == [RxStatus.SKIPPED] + [RxStatus.OK] * 3


def test_masquerade_values_pass_e2e_with_the_values_set() -> None:
    out, _ = run(
        [Masquerade(targets(FORCE), start_s=0.003, end_s=0.005, values=(("Force1", 1234.0),))], force_stream(8)
    )
    results = received(out)
    assert all(r.status is RxStatus.OK for r in results)
    assert force1(results) == [0.0, 10.0, 20.0, 1230.0, 1230.0, 50.0, 60.0, 70.0]  # 1234 N quantised to 10 N
    assert [r.counter for r in results] == list(range(8))


@pytest.mark.parametrize("length", [0, 4, 7])
def test_dlc_change_is_a_bad_length(length: int) -> None:
    out, _ = run([DlcChange(targets(FORCE), length=length)], force_stream(5))
    assert all(len(f.data) == length for _, _, f in out)
    assert set(statuses(out)) == {RxStatus.BAD_LENGTH}


def test_id_swap_onto_another_message_is_a_bad_crc_and_onto_a_free_id_unknown() -> None:
    out, _ = run([IdSwap(targets(FORCE), to_id=POSITION.frame_id)], force_stream(5))
    assert {f.arbitration_id for _, _, f in out} == {POSITION.frame_id}
    assert set(statuses(out)) == {RxStatus.BAD_CRC}
    out, _ = run([IdSwap(targets(FORCE), to_id=0x555)], force_stream(5))
    assert set(statuses(out)) == {RxStatus.UNKNOWN_ID}


def test_flood_sends_its_rate_onto_its_side_and_starves_lower_priorities() -> None:
    flood = Flood(frozenset(), start_s=0.002, end_s=0.012, rate_hz=2000.0, sides=(Side.CONTROLLER,), starve=True)
    out, injector = run([flood], force_stream(20))
    flood_frames = [(t, f) for t, side, f in out if f.arbitration_id == 0]
    # frame i is due at 2 ms + i x 0.5 ms: one at tick 2, two at each tick 3..11, the last (11.5 ms) at tick 12
    assert [t for t, _ in flood_frames] == [2, *sorted(2 * list(range(3, 12))), 12]
    assert [t for t, _, f in out if f.arbitration_id == FORCE_ID] == [0, 1, *range(12, 20)]
    assert injector.counts == {"flood": 11, "starve": 10}
    assert statuses(out).count(RxStatus.UNKNOWN_ID) == 20


def test_flood_onto_the_other_side_leaves_this_direction_alone() -> None:
    flood = Flood(frozenset(), start_s=0.0, end_s=0.005, rate_hz=1000.0, sides=(Side.EMULATOR,), starve=True)
    out, _ = run([flood], force_stream(10))
    assert [t for t, side, f in out if side is Side.CONTROLLER] == list(range(10))
    assert [t for t, side, f in out if side is Side.EMULATOR] == [0, 1, 2, 3, 4]


def test_silence_then_restart_with_the_counter_reinitialised() -> None:
    frames = force_stream(20)
    out, injector = run([Silence(targets(FORCE), start_s=0.005, end_s=0.010)], frames)
    assert [t for t, _, _ in out] == [0, 1, 2, 3, 4, *range(10, 20)]
    results = received(out)
    assert [r.counter for r in results] == [0, 1, 2, 3, 4, *range(10)]
    # 4 -> 0 after the silence: a jump of 11, rejected; the receiver resynchronises on the next one
    assert results[5].status is RxStatus.WRONG_SEQUENCE and {r.status for r in results[6:]} == {RxStatus.OK}
    assert force1(results[6:]) == [10.0 * k for k in range(11, 20)]
    actions = [e.action for e in injector.take_events()]
    assert actions == ["silence"] * 5 + ["restart"]


def test_silence_without_restart_leaves_the_counters_alone() -> None:
    frames = force_stream(20)
    out, _ = run([Silence(targets(FORCE), start_s=0.005, end_s=0.010, restart=False)], frames)
    assert [f for _, _, f in out] == frames[:5] + frames[10:]


def test_faults_apply_in_order_and_each_event_names_its_fault() -> None:
    faults = [Duplicate(targets(FORCE), end_s=0.001), DlcChange(targets(FORCE), end_s=0.001, length=2)]
    out, injector = run(faults, force_stream(3))
    assert [len(f.data) for _, _, f in out] == [2, 2, 8, 8]  # both copies of frame 0 cut
    events = injector.take_events()
    assert [(e.fault, e.kind, e.action) for e in events] == [
        (1, "duplicate", "duplicate"),
        (2, "dlc", "dlc"),
        (2, "dlc", "dlc"),
    ]


def test_commands_from_the_controller_go_to_the_emulator() -> None:
    codec = FrameCodec()
    frame = Frame(CMD.frame_id, codec.encode("CmdCurrent", {f"ValveCurrent{n}": 0.0 for n in (1, 2, 3)}))
    injector = FaultInjector([Drop(targets(FORCE))])
    injector.receive(Side.CONTROLLER, frame, 0, 0.0)
    assert injector.advance(0, 0.0) == [(Side.EMULATOR, frame)]
