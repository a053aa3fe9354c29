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
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.jit import kernel, register_warm_up
from hil.params import N_CHANNELS, RigParameters
from hil.rig.frames import (
    FB_ANGLE,
    FB_FORCE_TIME,
    FB_POSITION_TIME,
    FB_PRESSURE_TIME,
    FB_RATE,
    FB_RUDDER_TIME,
    Feedback,
)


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
class ReferenceHealthMonitor:
    """Per-channel health state machine (see module docstring), in readable Python.

    The specification of :class:`ChannelHealthMonitor` (its compiled copy, which the rig runs):
    ``tests/runtime/test_health_kernel.py`` holds the two to the same states, counters and events,
    tick by tick, on random and on fault-scenario feedback.
    """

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

    # ------------------------------------------------------------------ what the controller's tick calls
    def share_healthy(self, healthy: NDArray[np.bool_]) -> None:
        """Keep the healthy mask in ``healthy`` (bool, (3,)) from now on, e.g. the law's input mask, so the
        tick needs no copy of it; it takes the mask's present value."""
        healthy[:] = self.healthy
        self.healthy = healthy

    def update_for_law(
        self,
        tick: int,
        fb: Feedback,
        law_samples: NDArray[np.float64],
        sent_tick: int = -1,
        sent_current_A: NDArray[np.float64] | None = None,
    ) -> NDArray[np.bool_]:
        """:meth:`note_command` of the command sent at ``sent_tick`` (none when it is < 0), then :meth:`update`,
        and this tick's samples ``[force; position; pressure; spool]`` copied into ``law_samples`` ((4, 3), the
        law's inputs). Returns the healthy mask."""
        if sent_tick >= 0 and sent_current_A is not None:
            self.note_command(sent_tick, sent_current_A)
        healthy = self.update(tick, fb)
        np.copyto(law_samples[0], fb.force_N)
        np.copyto(law_samples[1], fb.position_m)
        np.copyto(law_samples[2], fb.pressure_Pa)
        np.copyto(law_samples[3], fb.spool_m)
        return healthy


# ---------------------------------------------------------------------- the compiled monitor
# Reason codes of the events the kernel writes (HealthEvent.reason is formatted from them in Python).
(
    R_FAIL_SAFE,
    R_STAYS_FAIL_SAFE,
    R_SUPPLY_LOW,
    R_NO_FEEDBACK,
    R_KINEMATICS,
    R_LOAD,
    R_VALVE,
    R_READMITTED,
    R_MISSING,
    R_VALID_AGAIN,
    R_RE_ENABLED,
) = range(11)

# The integer state, one flat int64 array (per-channel entries are 3 wide, the counts 3 x 3).
I_STATE, I_LAST_VALID, I_GOOD_STREAK, I_IMPLAUSIBLE = 0, 3, 6, 9
I_SINCE_READMIT, I_READMIT_REQUESTED, I_LEFT_FAIL_SAFE, I_FAIL_SAFE_TICKS = 18, 21, 24, 27
I_KINEMATIC_SKIPPED, I_ANGLE_DISAGREEMENTS, I_LOAD_SKIPPED = 30, 31, 32
I_TIMEOUT, I_IMPLAUSIBLE_COUNT, I_RECOVERY, I_READMIT_TICKS, I_AUTO_READMIT, I_GRACE, I_ENVELOPE = range(33, 40)
N_INTS = 40
"""Then the ring of the ticks of the last commands sent."""
# The float state: settings and parameters, then each channel's evidence of each check (4 numbers), then
# the ring of the last commands sent [A] (3 a command).
F_POSITION_TOL, F_FORCE_TOL, F_SPOOL_TOL, F_SAME_SAMPLE_S, F_PERIOD_S, F_LEVER = range(6)
F_AREA, F_STIFFNESS, F_VALVE_GAIN, F_EVIDENCE = 6, 9, 12, 15
N_EVIDENCE = 4
F_SCRATCH = F_EVIDENCE + N_CHANNELS * 3 * N_EVIDENCE
"""The tick's residuals, voters, envelope low and high (3 each): scratch, so the kernel allocates nothing."""
N_EVENT = 4 + N_EVIDENCE
"""An event row: channel index, old state, new state, reason code, its numbers."""
F_EVENTS = F_SCRATCH + 4 * N_CHANNELS
"""The tick's event rows (3 x :data:`N_EVENT`: a channel changes state at most once a tick)."""
N_FLOATS = F_EVENTS + N_CHANNELS * N_EVENT


@kernel
def _set_state(ints: Any, events: Any, n: int, i: int, new: int, reason: int, a: float, b: float) -> int:
    """``_set`` of the reference: channel ``i`` to ``new`` with an event row (numbers ``a``, ``b``); returns the
    events written so far."""
    old = ints[I_STATE + i]
    if old == new:
        return n
    ints[I_STATE + i] = new
    events[n, 0] = i
    events[n, 1] = old
    events[n, 2] = new
    events[n, 3] = reason
    events[n, 4] = a
    events[n, 5] = b
    return n + 1


@kernel
def _one_period(floats: Any, received_s: float, other_received_s: float) -> bool:
    return not abs(received_s - other_received_s) > floats[F_SAME_SAMPLE_S]


@kernel
def health_update(
    tick: int,
    sent_tick: int,
    scalars: Any,
    samples: Any,
    status: Any,
    ints: Any,
    floats: Any,
    law_samples: Any,
    sent_current: Any,
    healthy: Any,
) -> int:
    """:meth:`ReferenceHealthMonitor.update` over flat arrays; returns the number of event rows written.

    ``scalars`` (:attr:`Feedback.scalars`: the rudder's angle and rate, the frames' receive times),
    ``samples`` (4, 3) ``[force; position; pressure; spool]`` and ``status`` (>= 2, 3) bool ``[fail-safe;
    supply low]`` are the tick's feedback; ``ints`` / ``floats`` the monitor's state (``I_*`` / ``F_*``
    entries, then the command ring), the state changes written as event rows at ``F_EVENTS``; the
    samples are copied into ``law_samples`` (4, 3) and the verdict into ``healthy`` (3,) bool. First the
    command ``sent_current`` [A] sent at ``sent_tick`` (>= 0; else none) is noted, as ``note_command`` does.
    """
    events = floats[F_EVENTS:N_FLOATS].reshape(N_CHANNELS, N_EVENT)
    angle_rad, rate_rad_s = scalars[FB_ANGLE], scalars[FB_RATE]
    force_time_s, position_time_s = scalars[FB_FORCE_TIME], scalars[FB_POSITION_TIME]
    rudder_time_s, pressure_time_s = scalars[FB_RUDDER_TIME], scalars[FB_PRESSURE_TIME]
    nan = np.nan
    size = ints.shape[0] - N_INTS
    ring_ticks = ints[N_INTS:]
    ring_current = floats[N_FLOATS:].reshape(size, N_CHANNELS)
    if sent_tick >= 0:
        slot = sent_tick % size
        ring_ticks[slot] = sent_tick
        for i in range(N_CHANNELS):
            ring_current[slot, i] = sent_current[i]
    for row in range(4):
        for i in range(N_CHANNELS):
            law_samples[row, i] = samples[row, i]
    lever = floats[F_LEVER]
    position_tol = floats[F_POSITION_TOL]
    # --- the spool envelope, only on a tick with a spool sample
    any_spool = False
    for i in range(N_CHANNELS):
        if samples[3, i] == samples[3, i]:
            any_spool = True
    have_envelope = False
    residuals = floats[F_SCRATCH : F_SCRATCH + N_CHANNELS]
    voters = floats[F_SCRATCH + N_CHANNELS : F_SCRATCH + 2 * N_CHANNELS]
    low = floats[F_SCRATCH + 2 * N_CHANNELS : F_SCRATCH + 3 * N_CHANNELS]
    high = floats[F_SCRATCH + 3 * N_CHANNELS : F_SCRATCH + 4 * N_CHANNELS]
    if any_spool:
        oldest = tick - ints[I_ENVELOPE]
        recent = 0
        for j in range(size):
            if ring_ticks[j] >= oldest:
                recent += 1
        if recent >= size // 2:
            have_envelope = True
            for i in range(N_CHANNELS):
                gain = floats[F_VALVE_GAIN + i]
                lo = np.inf
                hi = -np.inf
                seen_nan = False
                for j in range(size):
                    if ring_ticks[j] >= oldest:
                        v = ring_current[j, i] * gain
                        if v != v:
                            seen_nan = True
                        else:
                            lo = min(lo, v)
                            hi = max(hi, v)
                low[i] = nan if seen_nan else lo  # numpy's min and max propagate NaN
                high[i] = nan if seen_nan else hi
    # --- the kinematic residuals (ReferenceHealthMonitor._kinematic_residuals)
    residuals[:] = nan
    reference = nan  # NaN: judged against zero (the reference's None)
    kin_tol = 0.0
    if angle_rad == angle_rad:
        n_voters = 0
        for i in range(N_CHANNELS):
            force, position = samples[0, i], samples[1, i]
            if force == force and position == position:
                residuals[i] = position - lever * angle_rad - force / floats[F_STIFFNESS + i]
                if ints[I_STATE + i] != _FAILED:
                    voters[n_voters] = residuals[i]
                    n_voters += 1
        one_sample = _one_period(floats, position_time_s, rudder_time_s) and _one_period(
            floats, force_time_s, rudder_time_s
        )
        a = abs(position_time_s - rudder_time_s)
        b = abs(force_time_s - rudder_time_s)
        skew = b if b > a else a  # Python's max(a, b): NaN when a is
        if skew != skew:
            skew = floats[F_PERIOD_S]
        travel = lever * abs(rate_rad_s) * skew if rate_rad_s == rate_rad_s else 0.0
        travel_tol = position_tol + travel
        if n_voters >= 2:
            if not _one_period(floats, position_time_s, force_time_s):
                ints[I_KINEMATIC_SKIPPED] += 1
                residuals[:] = nan
            else:
                if n_voters >= 3:
                    x, y, z = voters[0], voters[1], voters[2]
                    reference = max(min(x, y), min(max(x, y), z))  # sorted(...)[1]
                else:
                    reference = voters[1] if abs(voters[1]) < abs(voters[0]) else voters[0]  # min(key=abs)
                if one_sample and abs(reference) > travel_tol:
                    ints[I_ANGLE_DISAGREEMENTS] += 1
                kin_tol = position_tol
        elif not one_sample:
            judged = False
            for i in range(N_CHANNELS):
                if residuals[i] == residuals[i]:
                    judged = True
            if judged:
                ints[I_KINEMATIC_SKIPPED] += 1
            residuals[:] = nan
        else:
            kin_tol = travel_tol
    judge_load = _one_period(floats, pressure_time_s, force_time_s)
    if not judge_load:
        for i in range(N_CHANNELS):
            if samples[2, i] == samples[2, i]:
                ints[I_LOAD_SKIPPED] += 1
                break
    # --- each channel's state machine
    n_events = 0
    spool_tol = floats[F_SPOOL_TOL]
    for i in range(N_CHANNELS):
        force, position = samples[0, i], samples[1, i]
        state = ints[I_STATE + i]
        bad = I_IMPLAUSIBLE + 3 * i
        evidence = F_EVIDENCE + 3 * N_EVIDENCE * i
        if force == force and position == position:
            ints[I_LAST_VALID + i] = tick
            ints[I_GOOD_STREAK + i] += 1
            residual = residuals[i]
            if residual == residual:
                off = abs(residual - (0.0 if reference != reference else reference))
                if off > kin_tol:
                    ints[bad] += 1
                    floats[evidence] = residual
                    floats[evidence + 1] = off
                    floats[evidence + 2] = reference
                    floats[evidence + 3] = kin_tol
                else:
                    ints[bad] = 0
            pressure = samples[2, i]
            if pressure == pressure and judge_load:
                mismatch = abs(force - floats[F_AREA + i] * pressure)
                if mismatch > floats[F_FORCE_TOL]:
                    ints[bad + 1] += 1
                    floats[evidence + N_EVIDENCE] = mismatch
                else:
                    ints[bad + 1] = 0
            spool = samples[3, i]
            if have_envelope and spool == spool:
                outside = spool < low[i] - spool_tol or spool > high[i] + spool_tol
                if outside and state != _FAILED:
                    ints[bad + 2] += 1
                    floats[evidence + 2 * N_EVIDENCE] = spool
                    floats[evidence + 2 * N_EVIDENCE + 1] = low[i]
                    floats[evidence + 2 * N_EVIDENCE + 2] = high[i]
                else:
                    ints[bad + 2] = 0
            if ints[bad] or ints[bad + 1] or ints[bad + 2]:
                ints[I_GOOD_STREAK + i] = 0
        else:
            ints[I_GOOD_STREAK + i] = 0
        missing = tick - ints[I_LAST_VALID + i]
        fail_safe = status[0, i]
        supply_low = status[1, i]
        if state != _FAILED:
            worst = max(ints[bad], max(ints[bad + 1], ints[bad + 2]))
            if force == force and not ints[I_LEFT_FAIL_SAFE + i]:
                if fail_safe:
                    ints[I_FAIL_SAFE_TICKS + i] += 1
                else:
                    ints[I_LEFT_FAIL_SAFE + i] = 1
            if fail_safe and ints[I_LEFT_FAIL_SAFE + i]:
                n_events = _set_state(ints, events, n_events, i, _FAILED, R_FAIL_SAFE, nan, nan)
            elif fail_safe and ints[I_FAIL_SAFE_TICKS + i] > ints[I_GRACE]:
                n_events = _set_state(
                    ints, events, n_events, i, _FAILED, R_STAYS_FAIL_SAFE, float(ints[I_FAIL_SAFE_TICKS + i]), nan
                )
            elif supply_low:
                n_events = _set_state(ints, events, n_events, i, _FAILED, R_SUPPLY_LOW, nan, nan)
            elif missing >= ints[I_TIMEOUT]:
                n_events = _set_state(ints, events, n_events, i, _FAILED, R_NO_FEEDBACK, float(missing), nan)
            elif worst >= ints[I_IMPLAUSIBLE_COUNT]:
                check = 0 if ints[bad] == worst else (1 if ints[bad + 1] == worst else 2)
                written = _set_state(ints, events, n_events, i, _FAILED, R_KINEMATICS + check, nan, nan)
                if written > n_events:  # the check's evidence, for the event's text
                    for k in range(N_EVIDENCE):
                        events[n_events, 4 + k] = floats[evidence + check * N_EVIDENCE + k]
                n_events = written
            elif state == _READMITTING:
                ints[I_SINCE_READMIT + i] += 1
                if ints[I_SINCE_READMIT + i] >= ints[I_READMIT_TICKS]:
                    n_events = _set_state(ints, events, n_events, i, _OK, R_READMITTED, nan, nan)
            elif missing > 0:
                if state != _SUSPECT:
                    n_events = _set_state(ints, events, n_events, i, _SUSPECT, R_MISSING, nan, nan)
            elif state != _OK:
                n_events = _set_state(ints, events, n_events, i, _OK, R_VALID_AGAIN, nan, nan)
        else:
            recovered = ints[I_GOOD_STREAK + i] >= ints[I_RECOVERY] and not (fail_safe or supply_low)
            if recovered and (ints[I_AUTO_READMIT] or ints[I_READMIT_REQUESTED + i]):
                ints[I_READMIT_REQUESTED + i] = 0
                ints[I_SINCE_READMIT + i] = 0
                ints[bad] = 0
                ints[bad + 1] = 0
                ints[bad + 2] = 0
                n_events = _set_state(ints, events, n_events, i, _READMITTING, R_RE_ENABLED, nan, nan)
        healthy[i] = ints[I_STATE + i] != _FAILED
    return n_events


def _event_reason(reason: int, numbers: list[float], settings: HealthSettings) -> str:
    """The text of a compiled event: the reference's reason strings, formatted from the kernel's numbers."""
    if reason == R_FAIL_SAFE:
        return "actuator reports fail-safe damping"
    if reason == R_STAYS_FAIL_SAFE:
        return f"actuator stays in fail-safe damping ({int(numbers[0])} ticks of feedback since start)"
    if reason == R_SUPPLY_LOW:
        return "actuator reports low supply pressure"
    if reason == R_NO_FEEDBACK:
        return f"no valid feedback for {int(numbers[0])} ticks"
    if reason == R_KINEMATICS:
        residual, off, reference, tolerance = numbers
        evidence = (
            f"|x - r theta - F/K| = {_mm(abs(residual))} mm > {_mm(tolerance)} mm"
            if reference != reference
            else f"x - r theta - F/K = {_mm(residual)} mm, {_mm(off)} mm from the channels' "
            f"{_mm(reference)} mm > {_mm(tolerance)} mm"
        )
        return f"implausible: position/angle/force disagree ({evidence})"
    if reason == R_LOAD:
        evidence = f"|F - A P| = {numbers[0] * 1e-3:.3g} kN > {settings.force_tolerance_N * 1e-3:.3g} kN"
        return f"implausible: force and pressure disagree ({evidence})"
    if reason == R_VALVE:
        spool, low, high = numbers[:3]
        evidence = f"spool {spool * 1e3:.3g} mm outside [{low * 1e3:.3g}, {high * 1e3:.3g}] mm"
        return f"implausible: spool does not follow the current ({evidence})"
    if reason == R_READMITTED:
        return "re-admission complete"
    if reason == R_MISSING:
        return "feedback missing this tick"
    if reason == R_VALID_AGAIN:
        return "feedback valid again"
    if reason == R_RE_ENABLED:
        return "feedback valid and channel re-enabled"
    raise ValueError(f"unknown health event reason code {reason}")


@dataclass
class ChannelHealthMonitor:
    """Per-channel health state machine (see module docstring): the rig's, compiled.

    :meth:`update` is one call of :func:`health_update` over the monitor's two flat state arrays;
    :class:`ReferenceHealthMonitor` is the readable specification it is held to (same interface,
    same states, counters and events). Events are formatted in Python, only when there are some.
    """

    params: RigParameters
    settings: HealthSettings = field(default_factory=HealthSettings)
    control_period_s: float = 1e-3

    def __post_init__(self) -> None:
        s, channels = self.settings, self.params.channels
        tau = max(c.tau_valve for c in channels)
        self._envelope_ticks = max(4, math.ceil(4.0 * tau / self.control_period_s))
        size = 2 * self._envelope_ticks
        self._ints = np.zeros(N_INTS + size, dtype=np.int64)
        self._floats = np.zeros(N_FLOATS + size * N_CHANNELS)
        ints, floats = self._ints, self._floats
        ints[I_TIMEOUT], ints[I_IMPLAUSIBLE_COUNT] = s.timeout_ticks, s.implausible_count
        ints[I_RECOVERY], ints[I_READMIT_TICKS] = s.recovery_ticks, s.readmit_ticks
        ints[I_AUTO_READMIT], ints[I_GRACE], ints[I_ENVELOPE] = (
            s.auto_readmit,
            s.startup_grace_ticks,
            self._envelope_ticks,
        )
        floats[F_POSITION_TOL], floats[F_FORCE_TOL], floats[F_SPOOL_TOL] = (
            s.position_tolerance_m,
            s.force_tolerance_N,
            s.spool_tolerance_m,
        )
        floats[F_SAME_SAMPLE_S] = s.same_sample_fraction * self.control_period_s
        floats[F_PERIOD_S] = self.control_period_s
        floats[F_LEVER] = self.params.rudder.lever_arm
        floats[F_AREA : F_AREA + N_CHANNELS] = [c.area for c in channels]
        floats[F_STIFFNESS : F_STIFFNESS + N_CHANNELS] = [c.stiffness for c in channels]
        floats[F_VALVE_GAIN : F_VALVE_GAIN + N_CHANNELS] = [c.k_valve for c in channels]
        floats[F_EVIDENCE:F_EVENTS] = np.nan
        self._states = ints[I_STATE : I_STATE + N_CHANNELS]
        self._states[:] = HealthState.OK
        self._cmd_ticks = ints[N_INTS:]  # ring of the last commands sent
        self._cmd_ticks[:] = -(10**9)
        self._cmd_current = floats[N_FLOATS:].reshape(size, N_CHANNELS)
        self.healthy: NDArray[np.bool_] = np.ones(N_CHANNELS, dtype=bool)
        self.events: list[HealthEvent] = []
        self._event_rows = floats[F_EVENTS:N_FLOATS].reshape(N_CHANNELS, N_EVENT)
        self._scratch_samples = np.zeros((4, N_CHANNELS))
        self._no_command = np.zeros(N_CHANNELS)
        self._same_sample_s = float(floats[F_SAME_SAMPLE_S])

    @property
    def states(self) -> NDArray[np.int64]:
        """:class:`HealthState` of each channel (a view of the state the kernel updates)."""
        return self._states

    @property
    def kinematic_checks_skipped(self) -> int:
        """Ticks whose position and force frames (or, with fewer than two channels to compare, angle frame)
        came from different periods: not judged."""
        return int(self._ints[I_KINEMATIC_SKIPPED])

    @property
    def angle_disagreements(self) -> int:
        """Ticks whose rudder angle disagreed with every channel's position and force alike (one sample)."""
        return int(self._ints[I_ANGLE_DISAGREEMENTS])

    @property
    def load_checks_skipped(self) -> int:
        """Ticks whose force and pressure frames came from different periods: not judged."""
        return int(self._ints[I_LOAD_SKIPPED])

    def start(self, tick: int = 0) -> None:
        """(Re)start supervision at ``tick``: every channel counts as seen then, and in its start-up
        fail-safe until it reports otherwise."""
        ints = self._ints
        ints[I_LAST_VALID : I_LAST_VALID + N_CHANNELS] = tick
        ints[I_LEFT_FAIL_SAFE : I_LEFT_FAIL_SAFE + N_CHANNELS] = 0
        ints[I_FAIL_SAFE_TICKS : I_FAIL_SAFE_TICKS + N_CHANNELS] = 0

    def readmit(self, channel: int) -> None:
        """Operator re-enable of ``channel`` (1-based): re-admitted once its feedback is good."""
        self._ints[I_READMIT_REQUESTED + channel - 1] = 1

    def note_command(self, tick: int, current_A: NDArray[np.float64]) -> None:
        """Record the current command sent at ``tick`` (for the servo-valve check)."""
        slot = tick % self._cmd_ticks.size
        self._cmd_ticks[slot] = tick
        self._cmd_current[slot] = current_A

    def share_healthy(self, healthy: NDArray[np.bool_]) -> None:
        """Keep the healthy mask in ``healthy`` (bool, (3,)) from now on, e.g. the law's input mask, so the
        tick needs no copy of it; it takes the mask's present value."""
        if healthy.shape != (N_CHANNELS,) or healthy.dtype != np.bool_:
            raise ValueError(
                f"the healthy mask must be a bool array of shape ({N_CHANNELS},), got {healthy.dtype} {healthy.shape}"
            )
        healthy[:] = self.healthy
        self.healthy = healthy

    def update(self, tick: int, fb: Feedback) -> NDArray[np.bool_]:
        """Advance to ``tick`` with the feedback received during it; returns the healthy mask."""
        return self.update_for_law(tick, fb, self._scratch_samples)

    def update_for_law(
        self,
        tick: int,
        fb: Feedback,
        law_samples: NDArray[np.float64],
        sent_tick: int = -1,
        sent_current_A: NDArray[np.float64] | None = None,
    ) -> NDArray[np.bool_]:
        """:meth:`note_command` of the command sent at ``sent_tick`` (none when it is < 0), then :meth:`update`,
        and this tick's samples ``[force; position; pressure; spool]`` copied into ``law_samples`` ((4, 3)
        float64, the law's inputs): one compiled call. Returns the healthy mask.

        The controller notes each tick's command here, at the next tick, not after sending it: the ring is
        read by the next update only, so it sees the same commands either way.
        """
        if sent_current_A is None:
            sent_tick, sent_current_A = -1, self._no_command
        n = health_update(
            tick,
            sent_tick,
            fb.scalars,
            fb.samples,
            fb.status,
            self._ints,
            self._floats,
            law_samples,
            sent_current_A,
            self.healthy,
        )
        if n:
            self.post_events(tick, n)
        return self.healthy

    def kernel_state(self) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """The two state arrays :func:`health_update` takes (for a caller that fuses it into its own kernel,
        which then calls :meth:`post_events`)."""
        return self._ints, self._floats

    def post_events(self, tick: int, n: int) -> None:
        """The ``n`` event rows :func:`health_update` wrote at ``tick``, as :class:`HealthEvent` (formatted only
        now: events are rare)."""
        for row in self._event_rows[:n].tolist():
            i, old, new, reason = (int(x) for x in row[:4])
            text = _event_reason(reason, row[4:], self.settings)
            self.events.append(HealthEvent(tick, i + 1, HealthState(old), HealthState(new), text))


@register_warm_up(__name__)
def _warm_up() -> None:
    """Compile the monitor's kernel for the arrays the nodes pass."""
    monitor = ChannelHealthMonitor(RigParameters.paper())
    monitor.start(0)
    monitor.update(0, Feedback())
