"""Channel health monitor: decides, every tick, which channels the law may use.

A channel is *failed* when, for ``timeout_ticks`` ticks in a row, its every-tick
feedback (force and piston position) did not arrive valid (lost, bad CRC, stale
counter, SNA), when its actuator reports fail-safe damping, or when its measurements
contradict each other ``implausible_count`` checks in a row:

* kinematics: ``x_n = r theta + F_n / K`` (piston, rudder RVDT and load cell agree), judged
  *across the channels*, as triplex redundancy management votes: each channel's residual
  ``x_n - r theta - F_n / K`` against the mid value of the residuals of the channels in use
  (of two, the one nearer the RVDT). Each feedback frame carries all three channels, so an
  angle of another sample (a late tick, a stalled sender, FbRudder sent every 4th period at
  1 kHz) shifts every residual alike and cancels, while a sensor of one channel does not.
  A mid value itself beyond tolerance means the angle disagrees with every channel (its frame
  is of another sample, or the RVDT is wrong): counted in ``angle_disagreements``, no channel
  is failed for it. The positions and forces must still be of one period (FbPosition and
  FbForce received within half a period of each other: the force spread moves between
  periods). With fewer than two channels to compare, the residual is judged against zero,
  allowing the rudder's travel between the frames' receive times, and only when the angle
  too is of their period. Ticks not judged are counted in ``kinematic_checks_skipped``;
* load path: ``F_n ~ A P_n`` (load cell and pressure agree, up to friction and inertia), on
  FbForce and FbPressure of one period (received within half a period of each other; other
  ticks are counted in ``load_checks_skipped``);
* servo valve: the measured spool stays within the range ``k i`` of the commanded current
  swept over the last four valve time constants (a jammed or broken valve does not).

The actuator's own status also fails a channel at once: fail-safe damping (its commands
were lost) or low supply pressure. At start the actuators are in fail-safe until our first
commands reach them: a channel that has not yet reported leaving it is given
``startup_grace_ticks`` ticks *with fresh feedback* to do so (ticks skipped by a stalled
controller, or spent waiting for a stalled actuator, do not count), then fails as
"stays in fail-safe". Once it has left fail-safe, a fail-safe report fails it at once.

A failed channel is commanded to damping and leaves the synchronisation mean. It is
re-admitted only after its feedback has been valid for ``recovery_ticks`` and it has
been re-enabled (``readmit()`` or ``auto_readmit``); it then spends ``readmit_ticks`` in
READMITTING (already used by the law, which re-initialises it bumplessly) before OK.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from hil.params import N_CHANNELS, RigParameters
from hil.rig.frames import Feedback


class HealthState(enum.IntEnum):
    OK = 0
    SUSPECT = 1
    FAILED = 2
    READMITTING = 3


_OK, _SUSPECT, _FAILED, _READMITTING = (int(s) for s in HealthState)  # plain ints for the tick


def _mm(length_m: float) -> str:
    """A length for an event, in mm at the sensors' 1 um resolution (no -0, no 1e-16)."""
    return f"{round(length_m * 1e3, 3) + 0.0:.3g}"


@dataclass(frozen=True)
class HealthSettings:
    """Thresholds of the monitor (ticks are control periods)."""

    timeout_ticks: int = 3
    position_tolerance_m: float = 0.5e-3  # plus the rudder travel between the samples' receive times
    force_tolerance_N: float = 60e3
    spool_tolerance_m: float = 0.1e-3
    implausible_count: int = 3
    recovery_ticks: int = 100
    readmit_ticks: int = 50
    auto_readmit: bool = False
    startup_grace_ticks: int = 20
    """Ticks with fresh feedback a channel may still report its start-up fail-safe (it leaves it on our
    first commands); counted per channel until it first reports leaving it."""
    same_sample_fraction: float = 0.5
    """Frames received within this fraction of a period of each other hold one period's sample."""

    def __post_init__(self) -> None:
        for name in ("timeout_ticks", "implausible_count", "recovery_ticks", "readmit_ticks"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"HealthSettings.{name} must be >= 1, got {getattr(self, name)}")
        if not (self.position_tolerance_m > 0 and self.force_tolerance_N > 0 and self.spool_tolerance_m > 0):
            raise ValueError("HealthSettings tolerances must be > 0")
        if int(self.startup_grace_ticks) < 0:
            raise ValueError(f"HealthSettings.startup_grace_ticks must be >= 0, got {self.startup_grace_ticks}")
        if not 0 < self.same_sample_fraction < 1:
            raise ValueError(f"HealthSettings.same_sample_fraction must be in (0, 1), got {self.same_sample_fraction}")


@dataclass(frozen=True, slots=True)
class HealthEvent:
    tick: int
    channel: int
    """1-based channel number."""
    old: HealthState
    new: HealthState
    reason: str

    def format(self) -> str:
        return f"tick {self.tick}: channel {self.channel} {self.old.name} -> {self.new.name} ({self.reason})"


@dataclass
class ChannelHealthMonitor:
    """Per-channel health state machine (see module docstring)."""

    params: RigParameters
    settings: HealthSettings = field(default_factory=HealthSettings)
    control_period_s: float = 1e-3

    def __post_init__(self) -> None:
        self.states = np.full(N_CHANNELS, HealthState.OK, dtype=np.int64)
        self.healthy: NDArray[np.bool_] = np.ones(N_CHANNELS, dtype=bool)
        # Per-channel counters as Python ints: the tick touches them one by one, numpy would only slow it.
        self._last_valid = [0] * N_CHANNELS
        self._good_streak = [0] * N_CHANNELS
        self._implausible = [[0, 0, 0] for _ in range(N_CHANNELS)]  # kinematics, load path, valve
        self._evidence = [["", "", ""] for _ in range(N_CHANNELS)]  # the last failed check's numbers, for the event
        self._since_readmit = [0] * N_CHANNELS
        self._readmit_requested = [False] * N_CHANNELS
        self._left_fail_safe = [False] * N_CHANNELS  # seen out of the start-up fail-safe once
        self._fail_safe_ticks = [0] * N_CHANNELS  # ticks with fresh feedback still in start-up fail-safe
        self.kinematic_checks_skipped = 0
        """Ticks whose position and force frames (or, with fewer than two channels to compare, angle frame)
        came from different periods: not judged."""
        self.angle_disagreements = 0
        """Ticks whose rudder angle disagreed with every channel's position and force alike (one sample)."""
        self.load_checks_skipped = 0
        """Ticks whose force and pressure frames came from different periods: not judged."""
        self._same_sample_s = self.settings.same_sample_fraction * self.control_period_s
        self.events: list[HealthEvent] = []
        self._area_f = [c.area for c in self.params.channels]
        self._stiffness_f = [c.stiffness for c in self.params.channels]
        self._lever = self.params.rudder.lever_arm
        self._valve_gain = np.array([c.k_valve for c in self.params.channels])
        tau = max(c.tau_valve for c in self.params.channels)
        self._envelope_ticks = max(4, math.ceil(4.0 * tau / self.control_period_s))
        size = 2 * self._envelope_ticks
        self._cmd_ticks = np.full(size, -(10**9), dtype=np.int64)  # ring of the last commands sent
        self._cmd_current = np.zeros((size, N_CHANNELS))

    def start(self, tick: int = 0) -> None:
        """(Re)start supervision at ``tick``: every channel counts as seen then, and in its start-up
        fail-safe until it reports otherwise."""
        self._last_valid = [tick] * N_CHANNELS
        self._left_fail_safe = [False] * N_CHANNELS
        self._fail_safe_ticks = [0] * N_CHANNELS

    def readmit(self, channel: int) -> None:
        """Operator re-enable of ``channel`` (1-based): re-admitted once its feedback is good."""
        self._readmit_requested[channel - 1] = True

    def _set(self, tick: int, i: int, new: HealthState, reason: str) -> None:
        old = HealthState(int(self.states[i]))
        if old is new:
            return
        self.states[i] = new
        self.events.append(HealthEvent(tick, i + 1, old, new, reason))

    def note_command(self, tick: int, current_A: NDArray[np.float64]) -> None:
        """Record the current command sent at ``tick`` (for the servo-valve check)."""
        slot = tick % self._cmd_ticks.size
        self._cmd_ticks[slot] = tick
        self._cmd_current[slot] = current_A

    def _spool_envelope(self, tick: int) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """Range of ``k i`` over the commands of the last few valve time constants.

        The spool is a first-order lag of the current, so after ~4 tau it lies inside the
        range the command swept, whatever the transport delay or skipped ticks; a jammed
        spool leaves that range as soon as the command moves away from it.
        """
        recent = self._cmd_ticks >= tick - self._envelope_ticks
        if recent.sum() < self._cmd_ticks.size // 2:
            return None  # not enough history yet (start, or commands were not sent)
        spool = self._cmd_current[recent] * self._valve_gain
        return spool.min(axis=0), spool.max(axis=0)

    def _one_period(self, received_s: float, other_received_s: float) -> bool:
        """Two frames received at these times [s] hold one period's sample (NaN, no receive times: assumed)."""
        return not abs(received_s - other_received_s) > self._same_sample_s

    def _kinematic_residuals(
        self, fb: Feedback, forces: list[float], positions: list[float]
    ) -> tuple[list[float], float | None, float]:
        """This tick's kinematic residuals ``x_n - r theta - F_n / K`` [m] (NaN: not judged), the channels'
        value each is judged against [m] (None: zero, no channels to compare) and the tolerance [m]
        (see the module docstring)."""
        nan = math.nan
        angle = fb.rudder_angle_rad
        if angle != angle:
            return [nan] * N_CHANNELS, None, 0.0
        residuals = [
            positions[i] - self._lever * angle - forces[i] / self._stiffness_f[i]
            if forces[i] == forces[i] and positions[i] == positions[i]
            else nan
            for i in range(N_CHANNELS)
        ]
        voters = [r for i, r in enumerate(residuals) if r == r and self.states[i] != _FAILED]
        # The angle and the positions/forces may come from different samples (a late tick reads several
        # periods of frames; a drain can fall inside one burst). Within one period's sample the rudder
        # travels at most its rate times the frames' receive skew (one period when the bus gives no times).
        rate = fb.rudder_rate_rad_s
        one_sample = self._one_period(fb.position_time_s, fb.rudder_time_s) and self._one_period(
            fb.force_time_s, fb.rudder_time_s
        )
        skew = max(abs(fb.position_time_s - fb.rudder_time_s), abs(fb.force_time_s - fb.rudder_time_s))
        if skew != skew:
            skew = self.control_period_s
        travel = self._lever * abs(rate) * skew if rate == rate else 0.0
        travel_tolerance = self.settings.position_tolerance_m + travel
        if len(voters) >= 2:
            # Positions of one period, forces of another: the force spread moved in between.
            if not self._one_period(fb.position_time_s, fb.force_time_s):
                self.kinematic_checks_skipped += 1
                return [nan] * N_CHANNELS, None, 0.0
            # The mid value of three; of two, the one nearer the RVDT (which of two disagreeing channels is wrong
            # the pair cannot say; the angle can, when it is of their sample).
            reference = sorted(voters)[1] if len(voters) >= 3 else min(voters, key=abs)
            if one_sample and abs(reference) > travel_tolerance:
                self.angle_disagreements += 1
            return residuals, reference, self.settings.position_tolerance_m
        if not one_sample:
            if any(r == r for r in residuals):
                self.kinematic_checks_skipped += 1
            return [nan] * N_CHANNELS, None, 0.0
        return residuals, None, travel_tolerance

    def update(self, tick: int, fb: Feedback) -> NDArray[np.bool_]:
        """Advance to ``tick`` with the feedback received during it; returns the healthy mask."""
        s = self.settings
        forces, positions = fb.force_N.tolist(), fb.position_m.tolist()
        pressures, spools = fb.pressure_Pa.tolist(), fb.spool_m.tolist()
        # The spool arrives every 10th tick: only then is the command envelope worth computing.
        envelope = self._spool_envelope(tick) if any(x == x for x in spools) else None
        low, high = envelope if envelope is not None else (None, None)
        fail_safe, supply_low = fb.fail_safe.tolist(), fb.supply_low.tolist()
        residuals, reference, position_tolerance = self._kinematic_residuals(fb, forces, positions)
        judge_load = self._one_period(fb.pressure_time_s, fb.force_time_s)
        if not judge_load and any(p == p for p in pressures):
            self.load_checks_skipped += 1
        for i in range(N_CHANNELS):
            force, position = forces[i], positions[i]
            state = int(self.states[i])
            if force == force and position == position:  # both fresh and valid
                self._last_valid[i] = tick
                self._good_streak[i] += 1
                # Each check keeps its own count of consecutive failures (they run at different rates).
                bad = self._implausible[i]
                residual = residuals[i]
                if residual == residual:  # judged this tick
                    off = abs(residual - (reference or 0.0))
                    if off > position_tolerance:
                        bad[0] += 1
                        self._evidence[i][0] = (
                            f"|x - r theta - F/K| = {_mm(abs(residual))} mm > {_mm(position_tolerance)} mm"
                            if reference is None
                            else f"x - r theta - F/K = {_mm(residual)} mm, {_mm(off)} mm from the channels' "
                            f"{_mm(reference)} mm > {_mm(position_tolerance)} mm"
                        )
                    else:
                        bad[0] = 0
                pressure = pressures[i]
                if pressure == pressure and judge_load:
                    mismatch = abs(force - self._area_f[i] * pressure)
                    if mismatch > s.force_tolerance_N:
                        bad[1] += 1
                        self._evidence[i][1] = (
                            f"|F - A P| = {mismatch * 1e-3:.3g} kN > {s.force_tolerance_N * 1e-3:.3g} kN"
                        )
                    else:
                        bad[1] = 0
                spool = spools[i]
                if low is not None and high is not None and spool == spool:
                    outside = spool < low[i] - s.spool_tolerance_m or spool > high[i] + s.spool_tolerance_m
                    # A failed channel is commanded 0 A and centred by damping: its valve is not judged.
                    if outside and state != _FAILED:
                        bad[2] += 1
                        self._evidence[i][2] = (
                            f"spool {spool * 1e3:.3g} mm outside [{low[i] * 1e3:.3g}, {high[i] * 1e3:.3g}] mm"
                        )
                    else:
                        bad[2] = 0
                if bad[0] or bad[1] or bad[2]:
                    self._good_streak[i] = 0
            else:
                self._good_streak[i] = 0
            missing = tick - self._last_valid[i]
            if state != _FAILED:
                worst = max(self._implausible[i])
                if force == force and not self._left_fail_safe[i]:  # a fresh FbForce carries the flags
                    if fail_safe[i]:
                        self._fail_safe_ticks[i] += 1  # still in the start-up fail-safe
                    else:
                        self._left_fail_safe[i] = True
                if fail_safe[i] and self._left_fail_safe[i]:
                    self._set(tick, i, HealthState.FAILED, "actuator reports fail-safe damping")
                elif fail_safe[i] and self._fail_safe_ticks[i] > s.startup_grace_ticks:
                    ticks = self._fail_safe_ticks[i]
                    self._set(
                        tick,
                        i,
                        HealthState.FAILED,
                        f"actuator stays in fail-safe damping ({ticks} ticks of feedback since start)",
                    )
                elif supply_low[i]:
                    self._set(tick, i, HealthState.FAILED, "actuator reports low supply pressure")
                elif missing >= s.timeout_ticks:
                    self._set(tick, i, HealthState.FAILED, f"no valid feedback for {missing} ticks")
                elif worst >= s.implausible_count:
                    check = self._implausible[i].index(worst)
                    which = (
                        "position/angle/force disagree",
                        "force and pressure disagree",
                        "spool does not follow the current",
                    )[check]
                    self._set(tick, i, HealthState.FAILED, f"implausible: {which} ({self._evidence[i][check]})")
                elif state == _READMITTING:
                    self._since_readmit[i] += 1
                    if self._since_readmit[i] >= s.readmit_ticks:
                        self._set(tick, i, HealthState.OK, "re-admission complete")
                elif missing > 0:
                    if state != _SUSPECT:
                        self._set(tick, i, HealthState.SUSPECT, "feedback missing this tick")
                elif state != _OK:
                    self._set(tick, i, HealthState.OK, "feedback valid again")
            else:
                recovered = self._good_streak[i] >= s.recovery_ticks and not (fail_safe[i] or supply_low[i])
                if recovered and (s.auto_readmit or self._readmit_requested[i]):
                    self._readmit_requested[i] = False
                    self._since_readmit[i] = 0
                    self._implausible[i] = [0, 0, 0]
                    self._set(tick, i, HealthState.READMITTING, "feedback valid and channel re-enabled")
            self.healthy[i] = self.states[i] != _FAILED
        return self.healthy
