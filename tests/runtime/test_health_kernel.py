"""The compiled health monitor is its readable reference: same states, counters and events, tick by tick.

Both monitors get the same feedback and the same commands; after every tick their states, healthy masks,
skip counters and events (reason texts included) must be equal. Feedback is random near every threshold
(a check's tolerance, the same-period skew, the fail-safe grace, the timeout) and from fault scenarios
(a biased sensor, a stuck valve, dropouts, fail-safe and supply reports, re-admission).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from hil.params import RigParameters
from hil.rig.frames import Feedback
from hil.runtime.health import ChannelHealthMonitor, HealthSettings, HealthState, ReferenceHealthMonitor

PARAMS = RigParameters.paper()
R = PARAMS.rudder.lever_arm
K = np.array([c.stiffness for c in PARAMS.channels])
A = np.array([c.area for c in PARAMS.channels])
KV = np.array([c.k_valve for c in PARAMS.channels])
PERIOD_S = 1e-3

Step = tuple[Feedback, np.ndarray, list[int]]
"""One tick's feedback, the current command sent after it [A], channels re-enabled before it (1-based)."""


def consistent(theta: float, force: np.ndarray, current: np.ndarray, t_s: float) -> Feedback:
    fb = Feedback()
    fb.force_N[:] = force
    fb.position_m[:] = R * theta + force / K
    fb.pressure_Pa[:] = force / A
    fb.spool_m[:] = KV * current
    fb.rudder_angle_rad = theta
    fb.rudder_rate_rad_s = 0.0
    fb.force_time_s = fb.position_time_s = fb.rudder_time_s = fb.pressure_time_s = t_s
    return fb


def random_steps(seed: int, ticks: int) -> Iterator[Step]:
    """Feedback that wanders across every threshold: each field missing, off or skewed now and then."""
    rng = np.random.default_rng(seed)
    s = HealthSettings()
    theta, current = 0.0, np.zeros(3)
    rough = 1.0
    for tick in range(ticks):
        if tick % 100 == 0:  # calm and rough stretches: channels fail, recover and are re-admitted
            rough = float(rng.choice([0.0, 0.2, 1.0]))
        t_s = tick * PERIOD_S
        theta += rng.normal(0.0, 2e-4)
        if rng.random() < 0.2:
            current = rng.normal(0.0, 0.01, 3)
        force = rng.normal(0.0, 5e3, 3)
        fb = consistent(theta, force, current, t_s)
        fb.rudder_rate_rad_s = float(rng.normal(0.0, 0.3)) if rng.random() < 0.9 else math.nan
        for samples in (fb.force_N, fb.position_m, fb.pressure_Pa, fb.spool_m):
            samples[rng.random(3) < 0.08 * rough] = math.nan
        if rng.random() < 0.7:
            fb.spool_m[:] = math.nan  # the spool frame comes every 10th tick
        if rng.random() < 0.1 * rough:
            fb.rudder_angle_rad = math.nan
        # Errors around each check's tolerance, so both sides of every comparison are taken.
        fb.position_m += (rng.random(3) < 0.3 * rough) * rng.normal(0.0, s.position_tolerance_m, 3)
        fb.pressure_Pa += (rng.random(3) < 0.2 * rough) * rng.normal(0.0, s.force_tolerance_N, 3) / A
        fb.spool_m += (rng.random(3) < 0.3 * rough) * rng.normal(0.0, 2 * s.spool_tolerance_m, 3)
        for name in ("force_time_s", "position_time_s", "rudder_time_s", "pressure_time_s"):
            if rng.random() < 0.15 * rough:
                setattr(fb, name, t_s + rng.choice([-1.0, 1.0]) * rng.uniform(0.0, 1.5) * PERIOD_S)
            elif rng.random() < 0.05 * rough:
                setattr(fb, name, math.nan)
        fb.fail_safe[:] = rng.random(3) < (0.5 if tick < 30 else 0.01 * rough)
        fb.supply_low[:] = rng.random(3) < 0.01 * rough
        readmit = [n for n in (1, 2, 3) if rng.random() < 0.05]
        yield fb, current.copy(), readmit


def fault_steps(fault: str, ticks: int = 600) -> Iterator[Step]:
    """A rig that runs consistently, with one fault of channel 2 from tick 150 to 350, re-enabled at 400."""
    for tick in range(ticks):
        t_s = tick * PERIOD_S
        theta = 0.05 * math.sin(2 * math.pi * t_s)
        current = np.full(3, 0.004 * math.cos(2 * math.pi * t_s))
        fb = consistent(theta, np.full(3, 2e3), current, t_s)
        fb.rudder_rate_rad_s = 0.1 * math.pi * math.cos(2 * math.pi * t_s)
        if tick % 10:
            fb.spool_m[:] = math.nan
        fb.fail_safe[:] = tick < 5  # the start-up fail-safe, left on our first commands
        active = 150 <= tick < 350
        if active and fault == "position_bias":
            fb.position_m[1] += 2e-3
        elif active and fault == "pressure_off":
            fb.pressure_Pa[1] += 80e3 / A[1]  # beyond the 60 kN tolerance
        elif active and fault == "stuck_spool":
            if tick % 10 == 0:
                fb.spool_m[1] = 1e-3
        elif active and fault == "dropout":
            if tick % 7 < 4:
                fb.force_N[1] = math.nan
        elif active and fault == "fail_safe":
            fb.fail_safe[1] = True
        elif active and fault == "supply_low":
            fb.supply_low[1] = True
        elif active and fault == "late_angle":
            fb.rudder_time_s = t_s - 0.8 * PERIOD_S
            fb.rudder_angle_rad += 3e-3
        elif active and fault == "angle_lost":
            fb.rudder_angle_rad = math.nan
        yield fb, current, [2] if tick == 400 else []


def assert_same_run(
    steps: Iterator[Step], settings: HealthSettings, *, notes_at_next_tick: bool = True
) -> tuple[ChannelHealthMonitor, int]:
    """Both monitors through ``steps``; equal after every tick. Returns the compiled one and the ticks run.

    The reference notes each command after its tick; the compiled one, as the controller does, in the next
    tick's ``update_for_law`` (or after its tick too, ``notes_at_next_tick`` False)."""
    compiled = ChannelHealthMonitor(PARAMS, settings, PERIOD_S)
    reference = ReferenceHealthMonitor(PARAMS, settings, PERIOD_S)
    law_samples = np.zeros((4, 3))
    for m in (compiled, reference):
        m.start(0)
    ticks = 0
    sent_tick, sent = -1, np.zeros(3)
    for tick, (fb, current, readmit) in enumerate(steps):
        for channel in readmit:
            compiled.readmit(channel)
            reference.readmit(channel)
        healthy = compiled.update_for_law(tick, fb, law_samples, sent_tick, sent)
        expected = reference.update(tick, fb).copy()
        np.testing.assert_array_equal(healthy, expected, err_msg=f"tick {tick}")
        np.testing.assert_array_equal(compiled.states, reference.states, err_msg=f"tick {tick}")
        np.testing.assert_array_equal(law_samples, fb.samples, err_msg=f"tick {tick}")
        assert compiled.events == reference.events, tick
        counters = ("kinematic_checks_skipped", "angle_disagreements", "load_checks_skipped")
        assert [getattr(compiled, c) for c in counters] == [getattr(reference, c) for c in counters], tick
        if notes_at_next_tick:
            sent_tick, sent = tick, current
        else:
            compiled.note_command(tick, current)
        reference.note_command(tick, current)
        ticks += 1
    return compiled, ticks


SETTINGS: dict[str, HealthSettings] = {
    "default": HealthSettings(),
    "quick": HealthSettings(timeout_ticks=1, implausible_count=1, recovery_ticks=5, readmit_ticks=3),
    "auto": HealthSettings(auto_readmit=True, recovery_ticks=20, readmit_ticks=10, startup_grace_ticks=3),
}


@pytest.mark.parametrize("settings", list(SETTINGS), ids=list(SETTINGS))
@pytest.mark.parametrize("seed", range(8))
def test_random_feedback_gives_the_references_states_and_events(seed: int, settings: str) -> None:
    monitor, _ = assert_same_run(random_steps(seed, 3000), SETTINGS[settings], notes_at_next_tick=seed % 2 == 0)
    # The run took the monitor through every state, so the comparison covered the state machine
    # (with a timeout of one tick a missing sample fails at once: no SUSPECT).
    seen = {e.new for e in monitor.events}
    assert seen == set(HealthState) - ({HealthState.SUSPECT} if SETTINGS[settings].timeout_ticks == 1 else set()), seen


FAULTS = (
    "position_bias",
    "pressure_off",
    "stuck_spool",
    "dropout",
    "fail_safe",
    "supply_low",
    "late_angle",
    "angle_lost",
)


@pytest.mark.parametrize("fault", FAULTS)
def test_fault_scenarios_give_the_references_states_and_events(fault: str) -> None:
    monitor, _ = assert_same_run(fault_steps(fault), HealthSettings(recovery_ticks=20, readmit_ticks=10))
    if fault not in ("late_angle", "angle_lost"):  # these two fail no channel: the vote cancels them
        assert [e.channel for e in monitor.events if e.new is HealthState.FAILED] == [2], monitor.events


def test_event_texts_carry_the_failed_checks_numbers() -> None:
    """The compiled events' reasons are formatted from the kernel's numbers as the reference formats them."""
    texts: dict[str, Callable[[str], bool]] = {
        "position_bias": lambda r: "position/angle/force disagree (x - r theta - F/K = " in r,
        "pressure_off": lambda r: "force and pressure disagree (|F - A P| = " in r,
        "stuck_spool": lambda r: "spool does not follow the current (spool 1 mm outside [" in r,
    }
    for fault, matches in texts.items():
        monitor, _ = assert_same_run(fault_steps(fault), HealthSettings())
        failed = [e for e in monitor.events if e.new is HealthState.FAILED]
        assert failed and matches(failed[0].reason), failed


def test_share_healthy_writes_the_verdict_into_the_given_mask() -> None:
    monitor = ChannelHealthMonitor(PARAMS, HealthSettings(timeout_ticks=1))
    mask = np.zeros(3, dtype=bool)
    monitor.share_healthy(mask)
    assert mask.all()  # the mask's present value taken over
    monitor.start(0)
    fb = consistent(0.0, np.full(3, 1e3), np.zeros(3), 0.0)
    fb.force_N[0] = math.nan
    monitor.update(1, fb)
    assert mask.tolist() == [False, True, True]
    with pytest.raises(ValueError, match="bool array"):
        monitor.share_healthy(np.zeros(3))  # type: ignore[arg-type]
