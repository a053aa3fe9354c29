"""Channel health monitor: bounded failure detection, plausibility, re-admission."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.params import RigParameters
from hil.rig.frames import Feedback
from hil.runtime.health import ChannelHealthMonitor, HealthSettings, HealthState

PARAMS = RigParameters.paper()
R = PARAMS.rudder.lever_arm
K = PARAMS.channels[0].stiffness
A = PARAMS.channels[0].area


def consistent(theta: float = 0.01, force: float = 2000.0) -> Feedback:
    """Feedback that satisfies x = r theta + F/K and F = A P for every channel."""
    fb = Feedback()
    fb.force_N[:] = force
    fb.position_m[:] = R * theta + force / K
    fb.rudder_angle_rad = theta
    fb.pressure_Pa[:] = force / A
    return fb


def monitor(**kw: object) -> ChannelHealthMonitor:
    m = ChannelHealthMonitor(PARAMS, HealthSettings(startup_grace_ticks=0, **kw))  # type: ignore[arg-type]
    m.start(0)
    return m


def test_all_ok_on_consistent_feedback() -> None:
    m = monitor()
    for tick in range(50):
        assert m.update(tick, consistent()).all()
    assert m.events == []


@pytest.mark.parametrize("timeout", [1, 3, 5])
def test_missing_feedback_fails_the_channel_after_exactly_timeout_ticks(timeout: int) -> None:
    m = monitor(timeout_ticks=timeout)
    for tick in range(10):
        m.update(tick, consistent())
    last_valid = 9
    tick = last_valid
    while True:
        tick += 1
        fb = consistent()
        fb.force_N[1] = math.nan  # channel 2's load-cell slot is SNA / the frame was rejected
        healthy = m.update(tick, fb)
        if not healthy[1]:
            break
        assert tick - last_valid < timeout
    assert tick - last_valid == timeout
    assert healthy[0] and healthy[2]
    failed = [e for e in m.events if e.new is HealthState.FAILED]
    assert [(e.channel, e.tick) for e in failed] == [(2, last_valid + timeout)]


def test_start_up_fail_safe_is_allowed_for_the_grace_in_ticks_with_feedback() -> None:
    """Actuators start in fail-safe and leave it on our first commands: a channel may report it for
    ``startup_grace_ticks`` ticks of fresh feedback, however far the tick count jumped meanwhile (a
    controller stalled at start skips ticks; a stalled actuator sends nothing); then it fails."""
    grace = 5
    m = ChannelHealthMonitor(PARAMS, HealthSettings(startup_grace_ticks=grace, timeout_ticks=10**6))
    m.start(0)
    flagged = consistent()
    flagged.fail_safe[0] = True
    tick = 0
    for k in range(grace):
        tick = 40 * k  # far past the grace in ticks: only ticks with feedback count
        assert m.update(tick, flagged).all(), k
    silent = consistent()
    silent.force_N[:] = math.nan  # no FbForce this tick: its flags are only the last ones kept
    silent.fail_safe[0] = True
    for _ in range(20):
        tick += 1
        assert m.update(tick, silent).all()
    assert not m.update(tick + 1, flagged)[0], f"reported fail-safe in {grace + 1} ticks of feedback"
    failed = [e for e in m.events if e.new is HealthState.FAILED]
    assert [e.channel for e in failed] == [1] and "stays in fail-safe" in failed[0].reason
    assert m.update(tick + 2, consistent())[1:].all()


def test_a_fail_safe_report_after_leaving_it_fails_the_channel_at_once() -> None:
    m = ChannelHealthMonitor(PARAMS, HealthSettings(startup_grace_ticks=20))
    m.start(0)
    flagged = consistent()
    flagged.fail_safe[2] = True
    assert m.update(0, flagged).all()
    assert m.update(1, consistent()).all(), "left the start-up fail-safe"
    assert not m.update(2, flagged)[2]
    assert m.events[-1].reason == "actuator reports fail-safe damping"


def test_implausible_measurements_fail_after_the_count() -> None:
    m = monitor(implausible_count=3)
    for tick in range(3):
        fb = consistent()
        fb.position_m[2] += 2e-3  # LVDT disagrees with RVDT + load cell by 2 mm
        healthy = m.update(tick, fb)
    assert not healthy[2] and healthy[:2].all()
    assert m.events[-1].reason == (
        "implausible: position/angle/force disagree (x - r theta - F/K = 2 mm, 2 mm from the channels' 0 mm > 0.5 mm)"
    ), "the event carries the numbers"
    m2 = monitor(implausible_count=3)
    for tick in range(3):
        fb = consistent()
        fb.pressure_Pa[0] += 100e3 / A  # pressure says 100 kN more than the load cell
        healthy = m2.update(tick, fb)
    assert not healthy[0]
    assert m2.events[-1].reason == "implausible: force and pressure disagree (|F - A P| = 100 kN > 60 kN)"


def fail_channel(m: ChannelHealthMonitor, channel: int, ticks: range) -> None:
    """Channel ``channel`` (0-based) silent for ``ticks``: failed on timeout."""
    for tick in ticks:
        fb = consistent()
        fb.force_N[channel] = math.nan
        m.update(tick, fb)
    assert m.states[channel] == HealthState.FAILED


def one_channel_left(period: float) -> ChannelHealthMonitor:
    """A monitor at ``period`` whose channels 1 and 3 failed (silent): channel 2 has none to compare with."""
    m = ChannelHealthMonitor(PARAMS, HealthSettings(startup_grace_ticks=0, implausible_count=3), period)
    m.start(0)
    fail_channel(m, 0, range(0, 4))
    fail_channel(m, 2, range(4, 8))
    return m


@pytest.mark.parametrize("offset_mm", [8.07, 20.0, 193.0])
def test_an_angle_of_another_sample_fails_no_channel_but_is_counted(offset_mm: float) -> None:
    """Every frame carries all three channels, so an angle of another sample shifts every residual alike
    (seen in the VM: all three channels "implausible" at 8.07/8.07/8.08 mm): the channels agree with each
    other, the angle is what disagrees. Counted, and no channel failed for it."""
    m = monitor(implausible_count=3)
    for tick in range(10):
        fb = consistent()
        fb.position_m[:] += offset_mm * 1e-3
        assert m.update(tick, fb).all()
    assert m.events == [] and m.angle_disagreements == 10 and m.kinematic_checks_skipped == 0


@pytest.mark.parametrize("rate", [0.0, 1.0, 5.0])
def test_one_channel_off_the_others_fails_whatever_the_rudder_does(rate: float) -> None:
    """The rudder's travel between samples is common to the channels: it excuses no single channel."""
    period = 0.02
    m = ChannelHealthMonitor(PARAMS, HealthSettings(startup_grace_ticks=0, implausible_count=3), period)
    m.start(0)
    for tick in range(3):
        fb = consistent()
        fb.rudder_rate_rad_s = rate
        fb.position_m[:] += 2 * R * rate * period  # the angle is two periods older than the positions
        fb.position_m[1] += 0.6e-3
        healthy = m.update(tick, fb)
    assert not healthy[1] and healthy[0] and healthy[2]
    assert m.angle_disagreements == (3 if rate else 0), "beyond one period's travel (no receive times)"


@pytest.mark.parametrize(("skew_periods", "judged"), [(0.1, True), (0.6, False), (2.0, False)])
def test_positions_and_forces_of_different_periods_are_not_judged(skew_periods: float, judged: bool) -> None:
    """Forces of one period against positions of another: the force spread moved in between (seen in an
    overloaded VM: a 0.5 mm spread in a violent transient), so the tick is counted, not judged."""
    period = 0.02
    m = ChannelHealthMonitor(PARAMS, HealthSettings(startup_grace_ticks=0, implausible_count=3), period)
    m.start(0)
    for tick in range(3):
        fb = consistent()
        fb.rudder_time_s = fb.position_time_s = 100.0 + tick * period
        fb.force_time_s = fb.position_time_s + skew_periods * period
        fb.position_m[2] += 2e-3
        healthy = m.update(tick, fb)
    assert bool(healthy[2]) is not judged
    assert m.kinematic_checks_skipped == (0 if judged else 3)


@pytest.mark.parametrize(("skew_periods", "judged"), [(0.1, True), (0.6, False)])
def test_forces_and_pressures_of_different_periods_are_not_judged(skew_periods: float, judged: bool) -> None:
    """Seen in an overloaded VM: |F - A P| = 93 and 115 kN on two channels at once, from frames of two periods
    in a violent transient."""
    period = 0.02
    m = ChannelHealthMonitor(PARAMS, HealthSettings(startup_grace_ticks=0, implausible_count=3), period)
    m.start(0)
    for tick in range(3):
        fb = consistent()
        fb.force_time_s = fb.position_time_s = fb.rudder_time_s = 100.0 + tick * period
        fb.pressure_time_s = fb.force_time_s + skew_periods * period
        fb.pressure_Pa[0] += 100e3 / A
        healthy = m.update(tick, fb)
    assert bool(healthy[0]) is not judged
    assert m.load_checks_skipped == (0 if judged else 3)


def test_of_two_channels_the_one_nearer_the_angle_is_trusted() -> None:
    """Channel 1 failed (silent); of the two left, the one that also disagrees with the RVDT fails, and an
    angle of another sample (both alike) fails neither."""
    m = monitor(implausible_count=3, timeout_ticks=3)
    fail_channel(m, 0, range(0, 4))
    for tick in range(4, 14):
        fb = consistent()
        fb.force_N[0] = math.nan
        fb.position_m[1:] += 10e-3
        assert m.update(tick, fb)[1:].all()
    assert m.angle_disagreements == 10
    for tick in range(14, 17):
        fb = consistent()
        fb.force_N[0] = math.nan
        fb.position_m[2] += 2e-3
        healthy = m.update(tick, fb)
    assert healthy[1] and not healthy[2]
    assert "2 mm from the channels' 0 mm" in m.events[-1].reason


def test_with_one_channel_left_a_moving_rudder_allows_one_period_of_travel() -> None:
    """No channel to compare with: the residual is judged against zero, allowing the rudder's travel
    between adjacent samples (at 20 ms and 1 rad/s: r * 20 mrad)."""
    period, rate = 0.02, 1.0
    travel = R * rate * period
    for offset, expect_ok in ((0.5e-3 + 0.9 * travel, True), (0.5e-3 + 1.1 * travel, False)):
        m = one_channel_left(period)
        for tick in range(8, 11):
            fb = consistent()
            fb.force_N[[0, 2]] = math.nan
            fb.rudder_rate_rad_s = rate
            fb.position_m[1] += offset
            healthy = m.update(tick, fb)
        assert bool(healthy[1]) is expect_ok, (offset, travel)


def test_with_one_channel_left_the_allowance_follows_the_measured_skew() -> None:
    """With receive times the travel allowance is the rudder's motion between the frames' arrivals:
    frames of one burst (skew 0) get none, frames a fifth of a period apart get that travel."""
    period, rate = 0.02, 1.0
    travel = R * rate * period
    for skew_periods, offset, expect_ok in (
        (0, 0.5e-3 + 0.1 * travel, False),
        (0.2, 0.5e-3 + 0.15 * travel, True),
        (0.2, 0.5e-3 + 0.25 * travel, False),
    ):
        m = one_channel_left(period)
        for tick in range(8, 11):
            fb = consistent()
            fb.force_N[[0, 2]] = math.nan
            fb.rudder_rate_rad_s = rate
            fb.rudder_time_s = 100.0 + tick * period
            fb.force_time_s = fb.position_time_s = fb.rudder_time_s + skew_periods * period
            fb.position_m[1] += offset
            healthy = m.update(tick, fb)
        assert bool(healthy[1]) is expect_ok, (skew_periods, offset / travel)
        assert m.kinematic_checks_skipped == 0


@pytest.mark.parametrize("skew_periods", [0.6, 1.0, 3.0])
def test_with_one_channel_left_samples_of_different_periods_are_not_compared_but_counted(skew_periods: float) -> None:
    """A late tick reads frames of several periods; during a step neither angle nor force of one period
    says what they were in another. With channels to compare this cancels; with one left it is skipped."""
    period = 0.02
    m = one_channel_left(period)
    for tick in range(8, 18):
        fb = consistent()
        fb.force_N[[0, 2]] = math.nan
        fb.rudder_rate_rad_s = 1.0
        fb.rudder_time_s = 100.0 + tick * period
        fb.force_time_s = fb.position_time_s = fb.rudder_time_s + skew_periods * period
        fb.position_m[1] += 20e-3  # would be implausible if these were one sample
        assert m.update(tick, fb)[1]
    assert m.kinematic_checks_skipped == 10
    fb = consistent()
    fb.force_N[[0, 2]] = math.nan
    fb.rudder_time_s = fb.force_time_s = fb.position_time_s = 200.0
    fb.position_m[1] += 20e-3
    for tick in range(18, 21):
        healthy = m.update(tick, fb)
    assert not healthy[1], "one sample again: compared, and failed after the count"


def test_small_position_bias_is_not_a_failure() -> None:
    m = monitor()
    for tick in range(100):
        fb = consistent()
        fb.position_m[0] += 10e-6
        assert m.update(tick, fb).all()


def test_readmission_needs_recovery_and_re_enable_then_passes_through_readmitting() -> None:
    m = monitor(timeout_ticks=3, recovery_ticks=10, readmit_ticks=5)
    tick = 0
    for tick in range(5):
        fb = consistent()
        fb.force_N[0] = math.nan
        m.update(tick, fb)
    assert m.states[0] == HealthState.FAILED
    for _ in range(30):  # feedback is good again, but nobody re-enabled the channel
        tick += 1
        assert not m.update(tick, consistent())[0]
    m.readmit(1)
    tick += 1
    assert m.update(tick, consistent())[0]
    assert m.states[0] == HealthState.READMITTING
    for _ in range(5):
        tick += 1
        m.update(tick, consistent())
    assert m.states[0] == HealthState.OK
    assert [e.new for e in m.events if e.channel == 1][-2:] == [HealthState.READMITTING, HealthState.OK]


def test_auto_readmit() -> None:
    m = monitor(timeout_ticks=2, recovery_ticks=4, auto_readmit=True)
    for tick in range(3):
        fb = consistent()
        fb.position_m[1] = math.nan
        m.update(tick, fb)
    assert m.states[1] == HealthState.FAILED
    for tick in range(3, 8):
        m.update(tick, consistent())
    assert m.states[1] == HealthState.READMITTING


def test_settings_are_validated() -> None:
    with pytest.raises(ValueError, match="timeout_ticks"):
        HealthSettings(timeout_ticks=0)
    assert np.all(monitor().healthy)
