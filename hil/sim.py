"""Offline closed loop: the same laws, plant and health monitor in one process, no CAN.

Timing is that of a CAN node loop: at tick ``k`` the plant state is sampled
(sensors), the controller's :class:`~hil.rig.frames.Feedback` is filled with the
signals due on tick ``k`` under the DBC's feedback schedule (force and position
every tick, rudder and pressure every 4, spool every 10 at 1 kHz; the others NaN,
exactly as on the bus; a silenced channel's samples NaN, as the emulator sends
them), each received at the sample time. The rig's
:class:`~hil.runtime.health.ChannelHealthMonitor` judges that feedback, the law
computes currents from it, failed channels are commanded to damping (as the
controller's ``CmdMode`` does), and the plant integrates one control period. With a command
latency of ``L`` substeps (``command_latency_substeps``, the realtime rig's measured latency,
:data:`hil.params.DEFAULT_COMMAND_LATENCY_S`) substeps ``0..L-1`` of period ``k`` hold the current
computed from sample ``k-1`` and substeps ``L..`` the one computed from sample ``k``; ``L = 0``
holds the new current over the whole period (no latency). Modes change at the period's start.
Commands are never lost in process, so the actuator's command-timeout
fail-safe (``FailSafeN``) stays clear; its low-supply flag is reported as the emulator does.

Hooks let the wire layer be applied in process: ``measurement_filter(m, k)``
(quantisation/availability of the codec), ``command_filter(i, k)`` (current
command codec) and ``on_tick(record)`` for telemetry.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.arrays import BoolArray, FloatArray
from hil.control.design import ControllerDesign
from hil.control.laws import ControlLaw, LawOutputs
from hil.control.registry import design_law, make_law, settings_for_law
from hil.faults import Fault, FaultSet, SensorBias
from hil.metrics import compute_metrics
from hil.params import N_CHANNELS, RigParameters
from hil.reference import Reference, from_command
from hil.rig.frames import MODE_ACTIVE, MODE_DAMPING, MODE_OFF, Feedback
from hil.runtime.health import ChannelHealthMonitor, HealthEvent, HealthSettings, HealthState
from hil.scenario import DEFAULT_LAW, Scenario, load_scenario
from plant_emulator.model import ChannelMode, Plant, PlantState
from plant_emulator.node import EmulatorConfig
from plant_emulator.sensors import Measurement, SensorModel

MeasureFn = Callable[[PlantState, float], Measurement]
"""``measure(state, t_s) -> Measurement``: a sensor model."""
MeasurementFilter = Callable[[Measurement, int], Measurement]
"""``f(measurement, tick) -> measurement`` (e.g. the CAN codec's quantisation)."""
CommandFilter = Callable[[FloatArray, int], FloatArray]
"""``f(current_A, tick) -> current_A`` applied before the plant."""
HealthyOverride = Callable[[int], BoolArray]
"""``healthy(tick) -> (3,) bool``: channels taken out of the law's use on top of the monitor (tests)."""

_RAW_MODE = {ChannelMode.ACTIVE: MODE_ACTIVE, ChannelMode.DAMPING: MODE_DAMPING, ChannelMode.OFF: MODE_OFF}
"""The DBC's raw value of each plant channel mode (what ``FbSpoolStatus.ChannelModeN`` carries)."""


class SimError(RuntimeError):
    """The closed loop could not be run (bad scenario, diverging plant, no DBC schedule, ...)."""


def ideal_measure(faults: FaultSet | None = None) -> MeasureFn:
    """Measurement function returning the plant state, plus any active ``SensorBias`` faults.

    Parameters
    ----------
    faults : FaultSet, optional
        Only its ``SensorBias`` entries are applied (the full sensor model lives in
        ``plant_emulator.sensors``).
    """
    biases = [f for f in faults if isinstance(f, SensorBias)] if faults is not None else []
    channel_fields = {"force": 0, "position": 1, "pressure": 2, "spool": 3}

    def measure(state: PlantState, t_s: float) -> Measurement:
        arrays = [
            np.array(state.force_N, dtype=float),
            np.array(state.position_m, dtype=float),
            np.array(state.load_pressure_Pa, dtype=float),
            np.array(state.spool_m, dtype=float),
        ]
        angle, rate = float(state.theta_rad), float(state.theta_dot_rad_s)
        for f in biases:
            if not f.is_active(t_s):
                continue
            if f.sensor == "rudder_angle":
                angle += f.bias
            elif f.sensor == "rudder_rate":
                rate += f.bias
            else:
                arrays[channel_fields[f.sensor]][f.channel] += f.bias
        return Measurement(t_s, arrays[0], arrays[1], arrays[2], arrays[3], angle, rate)

    return measure


def feedback_schedule(control_period_s: float) -> tuple[dict[str, int], dict[str, int]]:
    """``(period_ticks, phase_ticks)`` per feedback group, from the DBC's cycle times.

    Raises
    ------
    SimError
        If the DBC cannot be read or has no schedule for a feedback group (the offline loop
        has no second copy of the schedule to fall back on).
    """
    from hil.wire.database import DatabaseError
    from hil.wire.schedule import feedback_period_ticks, feedback_phase_ticks

    try:
        return feedback_period_ticks(control_period_s), feedback_phase_ticks(control_period_s)
    except (DatabaseError, KeyError, ValueError, OSError) as exc:
        raise SimError(f"no feedback schedule from the DBC at a {control_period_s} s control period: {exc}") from exc


@dataclass(frozen=True)
class TickRecord:
    """One tick of the offline loop, for ``on_tick`` (telemetry).

    Attributes
    ----------
    tick : int
    t_s : float
        Sample time [s].
    theta_ref_rad : float
        Command [rad].
    state : PlantState
        The plant's state at ``t_s`` (not stepped yet).
    measurement : Measurement
        The sensors' reading (after ``measurement_filter``), due or not.
    feedback : Feedback
        What the controller received this tick (NaN: not due / silent); the loop's own object,
        refilled on the next tick (read it during the call).
    health_states : ndarray (3,) of int
        :class:`~hil.runtime.health.HealthState` per channel after this tick's update.
    outputs : LawOutputs
    current_A : ndarray (3,)
        The current applied over the next period [A].
    law : ControlLaw
    plant : Plant
    """

    tick: int
    t_s: float
    theta_ref_rad: float
    state: PlantState
    measurement: Measurement
    feedback: Feedback
    health_states: NDArray[np.int64]
    outputs: LawOutputs
    current_A: FloatArray
    law: ControlLaw
    plant: Plant


@dataclass
class SimResult:
    """Sampled closed-loop signals; row ``j``: state at ``t_j``, the current computed from it (applied over
    ``[t_j, t_j+1)``, or from ``L`` substeps after ``t_j`` with a command latency).

    Attributes
    ----------
    law, scenario : str
        Names for reports.
    period_s : float
        Control period [s].
    t, theta_ref, theta, theta_dot : ndarray (N,)
        Time [s], command [rad], rudder angle [rad] and rate [rad/s].
    force, position, pressure, spool, current : ndarray (N, 3)
        Force [N], piston position [m], load pressure [Pa], spool [m], applied current [A].
    healthy : ndarray (N, 3) of bool
        Channels the law commanded (the health monitor's verdict of each tick).
    health_events : list of HealthEvent
        The monitor's state changes, in tick order (none on a healthy run).
    """

    law: str
    scenario: str
    period_s: float
    t: FloatArray
    theta_ref: FloatArray
    theta: FloatArray
    theta_dot: FloatArray
    force: FloatArray
    position: FloatArray
    pressure: FloatArray
    spool: FloatArray
    current: FloatArray
    healthy: BoolArray
    health_events: list[HealthEvent] = field(default_factory=list)

    @property
    def failed_channels(self) -> list[int]:
        """1-based channels the health monitor failed during the run (in the order they failed)."""
        failed: list[int] = []
        for e in self.health_events:
            if e.new is HealthState.FAILED and e.channel not in failed:
                failed.append(e.channel)
        return failed

    def health_notes(self) -> list[str]:
        """One line per health event, with its time: ``"t = 0.103 s: tick 103: channel 2 OK -> FAILED (...)"``."""
        return [f"t = {self.t[0] + e.tick * self.period_s:.3f} s: {e.format()}" for e in self.health_events]

    def metrics(self) -> dict[str, Any]:
        """Metrics of :func:`hil.metrics.compute_metrics`, plus ``law``, ``scenario``, the channels the
        health monitor failed (``failed_channels``, 1-based) and its events (``health_events``)."""
        m = compute_metrics(self.t, self.theta_ref, self.theta, self.force, self.current, self.healthy)
        return {
            "law": self.law,
            "scenario": self.scenario,
            **m,
            "failed_channels": self.failed_channels,
            "health_events": self.health_notes(),
        }

    def write_csv(self, path: str | Path) -> None:
        """Write ``t, theta_ref, theta, theta_dot, F1..3, i1..3, x1..3, p1..3, xv1..3, healthy1..3`` (SI)."""
        header = ["t", "theta_ref", "theta", "theta_dot"]
        blocks = [
            ("F", self.force),
            ("i", self.current),
            ("x", self.position),
            ("p", self.pressure),
            ("xv", self.spool),
            ("healthy", self.healthy.astype(int)),
        ]
        for prefix, _ in blocks:
            header += [f"{prefix}{n + 1}" for n in range(N_CHANNELS)]
        columns = [self.t, self.theta_ref, self.theta, self.theta_dot]
        for _, arr in blocks:
            columns += [arr[:, n] for n in range(N_CHANNELS)]
        with Path(path).open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(header)
            for row in zip(*columns, strict=True):
                writer.writerow([repr(float(v)) if not isinstance(v, (int, np.integer)) else int(v) for v in row])


class FeedbackSampler:
    """Fills the controller's :class:`~hil.rig.frames.Feedback` from one sensor reading as its receive path would.

    Only the groups due on the tick under the schedule carry values, each received at the sample time (so the
    health monitor's same-period checks judge them as one sample); a silent channel's samples are NaN, as the
    emulator sends them (SNA); ``FbSpoolStatus`` also carries the channel modes and the low-supply flags.
    For a batch of rigs: one :class:`Feedback` and one monitor per rig, one sampler for all.

    Parameters
    ----------
    periods, phases : dict
        Ticks per feedback group (:func:`feedback_schedule`).
    supply_low_Pa : float
        ``SupplyLowN`` is reported below this supply pressure [Pa].
    """

    def __init__(self, periods: Mapping[str, int], phases: Mapping[str, int], supply_low_Pa: float) -> None:
        self.periods, self.phases = dict(periods), dict(phases)
        self.supply_low_Pa = supply_low_Pa

    def due(self, group: str, tick: int) -> bool:
        """``group`` ("force", "position", "rudder", "pressure", "spool") is sent on ``tick``."""
        return tick % self.periods[group] == self.phases[group] % self.periods[group]

    def __call__(
        self, fb: Feedback, tick: int, t_s: float, m: Measurement, state: PlantState, silent: frozenset[int]
    ) -> None:
        """Clear ``fb`` and store the due groups of ``m`` (taken at ``t_s`` [s]); ``silent``: 0-based channels."""

        def heard(values: FloatArray) -> FloatArray:
            if not silent:
                return values
            out = np.array(values, dtype=float)
            out[sorted(silent)] = math.nan
            return out

        fb.clear()
        if self.due("force", tick):
            fb.force_N[:] = heard(m.force_N)
            fb.force_time_s = t_s
        if self.due("position", tick):
            fb.position_m[:] = heard(m.position_m)
            fb.position_time_s = t_s
        if self.due("pressure", tick):
            fb.pressure_Pa[:] = heard(m.pressure_Pa)
            fb.pressure_time_s = t_s
        if self.due("spool", tick):
            fb.spool_m[:] = heard(m.spool_m)
            fb.mode[:] = [_RAW_MODE[mode] for mode in state.mode]
            np.less(state.supply_pressure_Pa, self.supply_low_Pa, out=fb.supply_low)
        if self.due("rudder", tick):
            fb.rudder_angle_rad = float(m.rudder_angle_rad)
            fb.rudder_rate_rad_s = float(m.rudder_rate_rad_s)
            fb.rudder_time_s = t_s


def run_closed_loop(
    plant: Plant,
    law: ControlLaw,
    reference: Reference,
    *,
    duration_s: float,
    control_period_s: float,
    measure: MeasureFn | None = None,
    measurement_filter: MeasurementFilter | None = None,
    command_filter: CommandFilter | None = None,
    on_tick: Callable[[TickRecord], None] | None = None,
    health: HealthSettings | None = None,
    healthy: HealthyOverride | None = None,
    schedule: bool = True,
    supply_low_Pa: float = EmulatorConfig.supply_low_Pa,
    scenario_name: str = "",
    command_latency_substeps: int = 0,
) -> SimResult:
    """Run ``law`` against ``plant`` for ``duration_s`` with the node loop's timing and health monitor.

    Parameters
    ----------
    plant : Plant
        Reset by the caller; ``plant.state`` is sampled, ``plant.step(i, T)`` advances; its faults
        (``plant.faults``) also silence channels' feedback.
    law : ControlLaw
        Reset here before the first tick.
    reference : callable
        ``theta_ref = reference(t)`` [rad].
    duration_s, control_period_s : float
        Run length and control period [s].
    measure : callable, optional
        ``measure(state, t) -> Measurement``; noise-free state (plus sensor biases) by default.
    measurement_filter : callable, optional
        ``f(measurement, tick) -> measurement`` (e.g. the CAN codec's quantisation).
    command_filter : callable, optional
        ``f(current_A, tick) -> current_A`` applied before the plant.
    on_tick : callable, optional
        ``on_tick(record)`` with this tick's :class:`TickRecord` (telemetry).
    health : HealthSettings, optional
        Thresholds of the health monitor (the controller's defaults by default).
    healthy : callable, optional
        ``healthy(tick) -> (3,) bool``: channels also taken out of the law's use this tick (on top of
        the monitor's verdict; not commanded to damping).
    schedule : bool
        Blank (NaN) the signals not due this tick under the DBC's feedback schedule.
    supply_low_Pa : float
        ``FbSpoolStatus.SupplyLowN`` is reported below this supply pressure [Pa] (the emulator's threshold).
    scenario_name : str
        Recorded in the result.
    command_latency_substeps : int
        Plant substeps from a sample to the command computed from it being applied (``0 <= L <``
        substeps per period): period ``k`` holds the previous command over its first ``L`` substeps
        (docs/model.md, "Command latency"). 0: the whole period holds the new command.

    Raises
    ------
    SimError
        If the plant state becomes non-finite, the DBC gives no feedback schedule, or the command
        latency is not a whole number of substeps inside one period.
    """
    n_ticks = round(duration_s / control_period_s)
    if n_ticks < 1:
        raise SimError(f"duration {duration_s} s is shorter than one control period {control_period_s} s")
    latency = command_latency_substeps
    per_period = _substeps_per_period(plant, control_period_s)
    if isinstance(latency, bool) or not isinstance(latency, int) or not 0 <= latency < per_period:
        raise SimError(
            f"command latency must be a whole number of substeps in 0..{per_period - 1} (one period is "
            f"{per_period} substeps of {plant.substep_s * 1e6:g} us), got {latency!r}"
        )
    # Period k: [command of sample k-1, command of sample k] from substeps [0, L].
    segments = np.zeros((2, N_CHANNELS))
    switch_at = np.array([0, latency], dtype=np.int64)
    measure = measure or ideal_measure(plant.faults)
    if schedule:
        periods, phases = feedback_schedule(control_period_s)
    else:
        periods = dict.fromkeys(("force", "position", "rudder", "pressure", "spool"), 1)
        phases = dict.fromkeys(periods, 0)
    receive = FeedbackSampler(periods, phases, supply_low_Pa)
    monitor = ChannelHealthMonitor(plant.params, health or HealthSettings(), control_period_s)
    monitor.start(0)
    fb = Feedback()
    n = n_ticks + 1
    t = np.zeros(n)
    theta_ref = np.zeros(n)
    theta = np.zeros(n)
    theta_dot = np.zeros(n)
    force = np.zeros((n, N_CHANNELS))
    position = np.zeros((n, N_CHANNELS))
    pressure = np.zeros((n, N_CHANNELS))
    spool = np.zeros((n, N_CHANNELS))
    current = np.zeros((n, N_CHANNELS))
    health_mask = np.zeros((n, N_CHANNELS), dtype=bool)
    law.reset()
    inp = law.inputs
    t0 = float(plant.time_s)

    for k in range(n):
        tk = t0 + k * control_period_s
        state = plant.state
        if not math.isfinite(state.theta_rad):
            raise SimError(f"plant state became non-finite at t = {tk:.4f} s (law {law.name})")
        m = measure(state, tk)
        if measurement_filter is not None:
            m = measurement_filter(m, k)
        receive(fb, k, tk, m, state, plant.silent_channels())
        monitored = monitor.update(k, fb)
        ref = float(reference(tk))
        inp.theta_ref_rad = ref
        np.copyto(inp.force_N, fb.force_N)
        np.copyto(inp.position_m, fb.position_m)
        np.copyto(inp.pressure_Pa, fb.pressure_Pa)
        np.copyto(inp.spool_m, fb.spool_m)
        inp.rudder_angle_rad = fb.rudder_angle_rad
        inp.rudder_rate_rad_s = fb.rudder_rate_rad_s
        if healthy is not None:
            np.logical_and(monitored, healthy(k), out=inp.healthy)
        else:
            np.copyto(inp.healthy, monitored)
        out = law.step(inp)
        cmd = out.current_A.copy()
        if command_filter is not None:
            cmd = np.asarray(command_filter(cmd, k), dtype=float)
        monitor.note_command(k, cmd)
        # The controller commands a failed channel to damping (CmdMode); the actuator applies it this period.
        modes = plant.modes
        for i in range(N_CHANNELS):
            wanted = ChannelMode.ACTIVE if monitored[i] else ChannelMode.DAMPING
            if modes[i] is not wanted:
                plant.set_mode(i, wanted)
        t[k] = tk
        theta_ref[k] = ref
        theta[k] = state.theta_rad
        theta_dot[k] = state.theta_dot_rad_s
        force[k] = state.force_N
        position[k] = state.position_m
        pressure[k] = state.load_pressure_Pa
        spool[k] = state.spool_m
        current[k] = cmd
        health_mask[k] = inp.healthy
        if on_tick is not None:
            on_tick(TickRecord(k, tk, ref, state, m, fb, monitor.states.copy(), out, cmd, law, plant))
        if k < n - 1:
            if latency:
                segments[1] = cmd
                plant.step_switching(segments, switch_at, control_period_s)
                segments[0] = cmd
            else:
                plant.step(cmd, control_period_s)
    return SimResult(
        law=law.name,
        scenario=scenario_name,
        period_s=control_period_s,
        t=t,
        theta_ref=theta_ref,
        theta=theta,
        theta_dot=theta_dot,
        force=force,
        position=position,
        pressure=pressure,
        spool=spool,
        current=current,
        healthy=health_mask,
        health_events=list(monitor.events),
    )


def _substeps_per_period(plant: Plant, control_period_s: float) -> int:
    """Plant substeps in one control period (SimError unless whole)."""
    from plant_emulator.model import ModelError

    try:
        return plant.n_substeps(control_period_s)
    except ModelError as exc:
        raise SimError(str(exc)) from exc


@dataclass(frozen=True)
class SimSetup:
    """Everything :func:`run_scenario` resolved from a scenario (for reports and reuse)."""

    scenario: Scenario
    reference: Reference

    @property
    def name(self) -> str:
        return self.scenario.name

    @property
    def params(self) -> RigParameters:
        return self.scenario.params

    @property
    def control_period_s(self) -> float:
        return float(self.scenario.control_period_s)

    @property
    def duration_s(self) -> float:
        return float(self.scenario.duration_s)

    @property
    def faults(self) -> FaultSet:
        return self.scenario.faults

    @property
    def law_settings(self) -> dict[str, float | str | bool]:
        return dict(self.scenario.controller.settings)

    @property
    def default_law(self) -> str:
        return self.scenario.controller.law or DEFAULT_LAW


def resolve_scenario(scenario: str | Path | Scenario) -> SimSetup:
    """Load a scenario (packaged name, TOML path or a loaded :class:`~hil.scenario.Scenario`).

    Raises
    ------
    hil.scenario.ScenarioError
        The scenario cannot be found or read.
    """
    sc = load_scenario(str(scenario)) if isinstance(scenario, (str, Path)) else scenario
    return SimSetup(sc, from_command(sc.command, float(sc.duration_s)))


def make_measure(setup: SimSetup, faults: FaultSet) -> MeasureFn:
    """The scenario's sensor model (``plant_emulator.sensors``) with ``faults``' sensor faults."""
    model = SensorModel(setup.params, setup.scenario.sensors, setup.scenario.seed, faults=faults)
    return model.measure


def run_scenario(
    scenario: str | Path | Scenario,
    law_name: str | None = None,
    *,
    duration_s: float | None = None,
    overrides: Mapping[str, str | float | bool] | None = None,
    extra_faults: tuple[Fault, ...] = (),
    design: ControllerDesign | None = None,
    measurement_filter: MeasurementFilter | None = None,
    command_filter: CommandFilter | None = None,
    on_tick: Callable[[TickRecord], None] | None = None,
    health: HealthSettings | None = None,
    command_latency_substeps: int = 0,
) -> tuple[SimResult, ControllerDesign]:
    """Build plant, sensors, design and law from a scenario and run :func:`run_closed_loop`.

    Parameters
    ----------
    scenario : str, Path or Scenario
        Packaged name, TOML path or loaded scenario.
    law_name : str, optional
        Law to run (default: the scenario's).
    duration_s : float, optional
        Overrides the scenario's duration [s].
    overrides : mapping, optional
        Controller settings over the scenario's (``{"k_s": "10"}``).
    extra_faults : tuple
        Faults added to the scenario's (e.g. a ``SensorBias``).
    design : ControllerDesign, optional
        Reuse a design (its settings win over ``overrides``).
    measurement_filter, command_filter, on_tick, health, command_latency_substeps
        Passed to :func:`run_closed_loop`.

    Returns
    -------
    (SimResult, ControllerDesign)

    Raises
    ------
    SimError, hil.scenario.ScenarioError, hil.control.design.DesignError, hil.control.settings.SettingsError
    """
    setup = resolve_scenario(scenario)
    law = law_name or setup.default_law
    if design is None:
        settings = settings_for_law(law, {**setup.law_settings, **(overrides or {})})
        design, control_law = design_law(law, setup.params, setup.control_period_s, settings)
    else:
        control_law = make_law(law, design)
    faults = setup.faults.with_fault(*extra_faults) if extra_faults else setup.faults
    plant = Plant(setup.params, faults=faults)
    plant.reset()
    result = run_closed_loop(
        plant,
        control_law,
        setup.reference,
        duration_s=duration_s if duration_s is not None else setup.duration_s,
        control_period_s=setup.control_period_s,
        measure=make_measure(setup, faults),
        measurement_filter=measurement_filter,
        command_filter=command_filter,
        on_tick=on_tick,
        health=health,
        scenario_name=setup.name,
        command_latency_substeps=command_latency_substeps,
    )
    return result, design
