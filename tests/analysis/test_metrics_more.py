"""Metrics not covered by tests/control/test_metrics.py: tracking error, peak current, final spread."""

from __future__ import annotations

import numpy as np
import pytest

from hil.metrics import compute_metrics, overshoot_pct, settling_time


def test_known_tracking_error_and_peak_current() -> None:
    t = np.arange(0.0, 1.0, 1e-3)
    ref = np.full(t.size, 0.05)
    theta = ref - 0.01  # constant 10 mrad lag
    theta[100] = ref[100] + 0.03  # one 30 mrad excursion
    current = np.zeros((t.size, 3))
    current[10, 2] = -0.4
    current[20, 0] = 0.3
    m = compute_metrics(t, ref, theta, np.zeros((t.size, 3)), current)
    assert m["tracking_max_rad"] == pytest.approx(0.03)
    assert m["tracking_rms_rad"] == pytest.approx(np.sqrt(((t.size - 1) * 0.01**2 + 0.03**2) / t.size))
    assert m["peak_current_A"] == pytest.approx(0.4)  # magnitude, negative sign included
    assert m["theta_final_rad"] == pytest.approx(0.04)


def test_final_spread_is_mean_over_last_five_percent_of_healthy_channels() -> None:
    n = 200
    t = np.linspace(0.0, 1.0, n)
    force = np.zeros((n, 3))
    force[:, 1] = np.linspace(0.0, 100.0, n)  # spread ramps 0 -> 100 N
    force[:, 2] = 1e6  # a failed channel far away, excluded
    healthy = np.ones((n, 3), dtype=bool)
    healthy[:, 2] = False
    m = compute_metrics(t, np.zeros(n), np.zeros(n), force, np.zeros((n, 3)), healthy)
    assert m["final_force_spread_N"] == pytest.approx(np.linspace(0.0, 100.0, n)[-10:].mean())
    assert m["peak_force_spread_N"] == pytest.approx(100.0)


def test_no_move_has_no_settling_time() -> None:
    t = np.arange(0.0, 0.1, 1e-3)
    assert np.isnan(settling_time(t, np.zeros(t.size), np.zeros(t.size)))
    assert overshoot_pct(np.zeros(t.size), np.ones(t.size)) == 0.0
