"""Metrics on hand-made signals."""

from __future__ import annotations

import numpy as np
import pytest

from hil.metrics import chattering, compute_metrics, force_spread, overshoot_pct, settling_time


def test_known_spread() -> None:
    t = np.linspace(0.0, 1.0, 101)
    force = np.zeros((101, 3))
    force[:, 0] = 100.0
    force[:, 2] = -50.0
    force[40, 1] = 400.0  # one spike: spread 450 N
    spread = force_spread(force)
    assert spread.max() == pytest.approx(450.0)
    m = compute_metrics(t, np.zeros(101), np.zeros(101), force, np.zeros((101, 3)))
    assert m["peak_force_spread_N"] == pytest.approx(450.0)
    assert m["final_force_spread_N"] == pytest.approx(150.0)
    assert m["rms_force_spread_N"] == pytest.approx(np.sqrt((100 * 150.0**2 + 450.0**2) / 101))


def test_spread_ignores_unhealthy_channels() -> None:
    force = np.array([[10.0, 500.0, 20.0]])
    assert force_spread(force, np.array([[True, False, True]]))[0] == pytest.approx(10.0)


def test_known_settling_time_and_overshoot() -> None:
    t = np.arange(0.0, 1.0, 1e-3)
    ref = np.where(t >= 0.1, 0.05, 0.0)
    tau = 0.05
    theta = np.where(t >= 0.1, 0.05 * (1 - np.exp(-(t - 0.1) / tau)), 0.0)
    # 1 % band of a first-order step: tau ln(100).
    assert settling_time(t, ref, theta) == pytest.approx(tau * np.log(100.0), abs=2e-3)
    assert overshoot_pct(ref, theta) == 0.0
    theta_over = theta.copy()
    theta_over[500] = 0.055
    assert overshoot_pct(ref, theta_over) == pytest.approx(10.0)
    # Never settles: None in the JSON-ready metrics.
    m = compute_metrics(t, ref, theta * 0.5, np.zeros((t.size, 3)), np.zeros((t.size, 3)))
    assert m["settling_time_s"] is None


def test_chattering_counts_sign_changes() -> None:
    t = np.arange(0.0, 1.0, 1e-3)  # 1000 samples over 0.999 s
    i = np.zeros((t.size, 3))
    i[:, 0] = np.where(np.arange(t.size) % 2 == 0, 0.1, -0.1)  # flips every sample
    rate, flips = chattering(t, i)
    assert flips == pytest.approx((t.size - 2) / 0.999 / 3)
    assert rate == pytest.approx(0.2 / 1e-3 * (t.size - 1) / (t.size - 1) / 3, rel=1e-6)
