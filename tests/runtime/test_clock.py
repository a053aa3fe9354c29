"""Fixed-rate clock behaviour and the timing histogram (no performance assertions)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from hil.rig.clock import FixedRateClock, LatencyHistogram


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
