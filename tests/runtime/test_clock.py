"""Fixed-rate clock behaviour and the timing histogram (no performance assertions)."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import pytest

from hil.rig.clock import FixedRateClock, LatencyHistogram, LoopTiming


def test_histogram_percentiles_match_numpy_to_one_bin() -> None:
    rng = np.random.default_rng(3)
    samples = rng.exponential(100e-6, size=5000)
    h = LatencyHistogram()
    for s in samples:
        h.add(float(s))
    for q in (50, 90, 99):
        assert abs(h.percentile_s(q) - np.percentile(samples, q)) <= 1.5e-6
    assert h.max_s == pytest.approx(samples.max())
    assert h.count == 5000


def test_histogram_overflow_and_empty() -> None:
    h = LatencyHistogram(max_us=100)
    assert np.isnan(h.percentile_s(50))
    h.add(1.0)  # far past the last bin: lands in the overflow bin, max stays exact
    assert h.percentile_s(50) == pytest.approx(101e-6)
    assert h.max_s == 1.0


def test_deadlines_are_absolute_and_overruns_skip_instead_of_bursting() -> None:
    clock = FixedRateClock(2e-3, spin_s=0.0)
    clock.start()
    first = clock.wait_next()
    assert first.tick == 0 and first.skipped == 0
    time.sleep(0.012)  # miss about 5 deadlines
    late = clock.wait_next()
    assert late.skipped >= 3, late
    assert clock.overruns == 1 and clock.skipped_ticks == late.skipped
    # The tick number follows wall time: no backlog is replayed afterwards.
    nxt = clock.wait_next()
    assert nxt.tick == late.tick + 1 and nxt.skipped == 0
    assert nxt.deadline_s - first.deadline_s == pytest.approx(nxt.tick * 2e-3)


def test_bad_period_is_refused() -> None:
    with pytest.raises(ValueError, match="period"):
        FixedRateClock(0.0)


def test_a_phased_deadline_follows_the_peers_event_on_its_period_grid() -> None:
    from hil.rig.clock import phased_deadline

    assert phased_deadline(10.0, 150e-6, 1e-3, now_s=9.0) == 10.0 + 150e-6
    late = phased_deadline(10.0, 150e-6, 1e-3, now_s=10.0123)
    assert 10.0123 < late <= 10.0133
    assert (late - 10.000150) / 1e-3 == pytest.approx(round((late - 10.000150) / 1e-3), abs=1e-6)
    with pytest.raises(ValueError, match="period must be > 0"):
        phased_deadline(0.0, 0.0, 0.0, 0.0)


def test_the_controller_ticks_its_phase_after_the_actuators_feedback(rigs: Any) -> None:
    """Realtime on its own clock: tick 0's deadline is feedback_phase_s after the force feedback arrived
    (on the actuators' period grid), not wherever the controller happened to start."""
    import time

    from hil.rig.clock import TickTiming

    rig = rigs(lockstep=False, duration_s=None)
    rig.emulator.start_realtime()
    before_s = time.perf_counter()
    rig.emulator.realtime_tick(TickTiming(0, before_s, 0.0, 0))  # the feedback is sent in this tick
    after_s = time.perf_counter()
    clock = rig.controller.make_clock()
    clock.start()  # reads the feedback
    clock.begin()
    t0 = clock.fixed_rate._t0
    phase, period = rig.controller.config.feedback_phase_s, rig.controller.config.control_period_s
    assert phase is not None and t0 > after_s
    # The force frame's receive time (bus clock, wall) on perf_counter, as the node converts it.
    arrived_s = rig.controller.feedback.force_time_s - (time.time() - time.perf_counter())
    assert before_s - 1e-4 <= arrived_s <= after_s + 1e-4, (before_s, arrived_s, after_s)
    periods = (t0 - phase - arrived_s) / period  # tick 0 sits on the actuators' grid, a whole number of periods on
    assert periods > -1e-3 and abs(periods - round(periods)) < 0.1, periods


def test_merged_histograms_hold_both_sets_of_samples() -> None:
    a, b = LatencyHistogram(max_us=1000), LatencyHistogram(max_us=1000)
    for us in (100, 200, 300):
        a.add(us * 1e-6)
    for us in (400, 900):
        b.add(us * 1e-6)
    a.merge(b)
    assert a.count == 5 and a.max_s == 900e-6
    assert a.percentile_s(50) == pytest.approx(300e-6) and a.percentile_s(100) == pytest.approx(900e-6)
    with pytest.raises(ValueError, match="different ranges"):
        a.merge(LatencyHistogram(max_us=10))


def test_add_tick_counts_as_one_add_per_histogram() -> None:
    """The tick's one call gives each histogram what its own ``add`` gives (a NaN push: no push)."""
    rng = np.random.default_rng(7)
    fused, one_by_one = LoopTiming.new(), LoopTiming.new()
    for k in range(2000):
        spans = rng.exponential(30e-6, 5)
        spans[0] -= 20e-6  # some negative lateness
        spans[1] *= 1 + 3000 * (k % 500 == 0)  # some beyond the histogram's range
        push = math.nan if k % 3 == 0 else float(spans[4])
        lateness, io, compute, telemetry = spans[:4].tolist()
        fused.add_tick(lateness, io, compute, telemetry, push)
        one_by_one.ticks += 1
        for h, x in zip(
            (one_by_one.lateness, one_by_one.io, one_by_one.compute, one_by_one.telemetry),
            spans[:4].tolist(),
            strict=True,
        ):
            h.add(x)
        if push == push:
            one_by_one.telemetry_push.add(push)
    assert fused.summary() == one_by_one.summary()
    assert fused.telemetry_push.count == 1333


def test_a_loop_timing_of_separate_histograms_counts_as_the_compiled_block() -> None:
    """``LoopTiming.new`` counts in one compiled call over its block; one built from separate histograms takes
    the Python adds: the same summaries, and the histograms' own arrays hold the counts."""
    rng = np.random.default_rng(11)
    block = LoopTiming.new()
    separate = LoopTiming(*(LatencyHistogram() for _ in range(5)))  # type: ignore[arg-type]
    assert block._block is not None and separate._block is None
    for k in range(500):
        spans = rng.exponential(40e-6, 5).tolist()
        spans[4] = math.nan if k % 4 == 0 else spans[4]
        block.add_tick(*spans)
        separate.add_tick(*spans)
    assert block.summary() == separate.summary()
    assert block.ticks == 500 and block.telemetry_push.count == 375
    assert int(block._block[0][2].sum()) == block.compute.count == 500
