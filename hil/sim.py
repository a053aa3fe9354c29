"""Offline closed loop: the same laws and plant code in one process, no CAN.

Timing is that of a CAN node loop: at tick ``k`` the plant state is sampled
(sensors), the law computes currents from those measurements, the plant
integrates one control period with those currents held. Signals not due on
tick ``k`` under the feedback schedule (the wire's periods: force and position
every tick, rudder and pressure every 4, spool every 10 at 1 kHz) reach the law
as NaN, exactly as on the bus.

Hooks let the wire layer be applied in process: ``measurement_filter(m, k)``
(quantisation/availability of the codec), ``command_filter(i, k)`` (current
command codec) and ``on_tick(k, row)`` for telemetry.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from hil.control.design import ControllerDesign
from hil.control.laws import ControlLaw
from hil.control.registry import design_law, make_law, settings_for_law
from hil.metrics import compute_metrics
from hil.params import N_CHANNELS, RigParameters
from hil.reference import Reference, Step, from_command

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

DEFAULT_FEEDBACK_PERIOD_TICKS: dict[str, int] = {
    "force": 1,
    "position": 1,
    "rudder": 4,
    "pressure": 4,
    "spool": 10,
}
"""Feedback periods in control ticks at 1 kHz, used when the DBC schedule is unavailable."""


class SimError(RuntimeError):
    """The closed loop could not be run (bad scenario, diverging plant, ...)."""


class MeasurementLike(Protocol):
    """What a sensor model returns (see ``plant_emulator.sensors.Measurement``)."""

    @property
    def force_N(self) -> FloatArray: ...
    @property
    def position_m(self) -> FloatArray: ...
    @property
    def pressure_Pa(self) -> FloatArray: ...
    @property
    def spool_m(self) -> FloatArray: ...
    @property
    def rudder_angle_rad(self) -> float: ...
    @property
    def rudder_rate_rad_s(self) -> float: ...


@dataclass(frozen=True)
class IdealMeasurement:
    """Noise-free measurement (fallback when no sensor model is given), SI."""

    force_N: FloatArray
    position_m: FloatArray
    pressure_Pa: FloatArray
    spool_m: FloatArray
    rudder_angle_rad: float
    rudder_rate_rad_s: float


def ideal_measure(faults: Any = None) -> Callable[[Any, float], IdealMeasurement]:
    """Measurement function returning the plant state, plus any active ``SensorBias`` faults.

    Parameters
    ----------
    faults : plant_emulator.faults.FaultSet, optional
        Only its ``SensorBias`` entries are applied (the full sensor model lives in
        ``plant_emulator.sensors``).
    """
    biases: list[Any] = []
    if faults is not None:
        from plant_emulator.faults import SensorBias

        biases = [f for f in faults if isinstance(f, SensorBias)]
    fields = {"force": "force_N", "position": "position_m", "pressure": "pressure_Pa", "spool": "spool_m"}

    def measure(state: Any, t_s: float) -> IdealMeasurement:
        values: dict[str, Any] = {
            "force_N": np.array(state.force_N, dtype=float),
            "position_m": np.array(state.position_m, dtype=float),
            "pressure_Pa": np.array(state.load_pressure_Pa, dtype=float),
            "spool_m": np.array(state.spool_m, dtype=float),
            "rudder_angle_rad": float(state.theta_rad),
            "rudder_rate_rad_s": float(state.theta_dot_rad_s),
        }
        for f in biases:
            if not f.is_active(t_s):
                continue
            if f.sensor == "rudder_angle":
                values["rudder_angle_rad"] += f.bias
            elif f.sensor == "rudder_rate":
                values["rudder_rate_rad_s"] += f.bias
            else:
                values[fields[f.sensor]][f.channel] += f.bias
        return IdealMeasurement(**values)

    return measure


def feedback_schedule(control_period_s: float) -> tuple[dict[str, int], dict[str, int]]:
    """``(period_ticks, phase_ticks)`` per feedback group, from the DBC when available."""
    try:
        from hil.wire.schedule import feedback_period_ticks, feedback_phase_ticks

        return feedback_period_ticks(control_period_s), feedback_phase_ticks(control_period_s)
    except Exception:  # the wire layer is optional here: fall back to the documented numbers
        scale = max(1e-3 / control_period_s, 1.0)
        periods = {k: max(1, round(v * scale)) for k, v in DEFAULT_FEEDBACK_PERIOD_TICKS.items()}
        return periods, dict.fromkeys(periods, 0)


@dataclass
class SimResult:
    """Sampled closed-loop signals; row ``j``: state at ``t_j``, current over ``[t_j, t_j+1)``.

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
        Channels the law commanded.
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

    def metrics(self) -> dict[str, Any]:
        """Metrics of :func:`hil.metrics.compute_metrics`, plus ``law`` and ``scenario``."""
        m = compute_metrics(self.t, self.theta_ref, self.theta, self.force, self.current, self.healthy)
        return {"law": self.law, "scenario": self.scenario, **m}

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


def run_closed_loop(
    plant: Any,
    law: ControlLaw,
    reference: Reference,
    *,
    duration_s: float,
    control_period_s: float,
    measure: Callable[[Any, float], Any] | None = None,
    measurement_filter: Callable[[Any, int], Any] | None = None,
    command_filter: Callable[[FloatArray, int], FloatArray] | None = None,
    on_tick: Callable[[int, Mapping[str, Any]], None] | None = None,
    healthy: Callable[[int], BoolArray] | None = None,
    schedule: bool = True,
    scenario_name: str = "",
) -> SimResult:
    """Run ``law`` against ``plant`` for ``duration_s`` with the node loop's timing.

    Parameters
    ----------
    plant : plant_emulator.model.Plant
        Reset by the caller; ``plant.state`` is sampled, ``plant.step(i, T)`` advances.
    law : ControlLaw
        Reset here before the first tick.
    reference : callable
        ``theta_ref = reference(t)`` [rad].
    duration_s, control_period_s : float
        Run length and control period [s].
    measure : callable, optional
        ``measure(state, t) -> Measurement``; noise-free state by default.
    measurement_filter : callable, optional
        ``f(measurement, tick) -> measurement`` (e.g. the CAN codec's quantisation).
    command_filter : callable, optional
        ``f(current_A, tick) -> current_A`` applied before the plant.
    on_tick : callable, optional
        ``on_tick(tick, row)`` with ``row`` a dict of this tick's values (telemetry): ``t``,
        ``theta_ref``, ``state``, ``measurement``, ``outputs``, ``current_A``, the ``law`` and the ``plant``.
    healthy : callable, optional
        ``healthy(tick) -> (3,) bool``; all healthy by default.
    schedule : bool
        Blank (NaN) the signals not due this tick under the feedback schedule.
    scenario_name : str
        Recorded in the result.

    Raises
    ------
    SimError
        If the plant state becomes non-finite.
    """
    n_ticks = round(duration_s / control_period_s)
    if n_ticks < 1:
        raise SimError(f"duration {duration_s} s is shorter than one control period {control_period_s} s")
    measure = measure or ideal_measure(getattr(plant, "faults", None))
    periods, phases = feedback_schedule(control_period_s)
    all_healthy = np.ones(N_CHANNELS, dtype=bool)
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
    health = np.zeros((n, N_CHANNELS), dtype=bool)
    law.reset()
    inp = law.inputs
    t0 = float(plant.time_s)

    def due(group: str, k: int) -> bool:
        return not schedule or k % periods[group] == phases[group] % periods[group]

    for k in range(n):
        tk = t0 + k * control_period_s
        state = plant.state
        if not math.isfinite(state.theta_rad):
            raise SimError(f"plant state became non-finite at t = {tk:.4f} s (law {law.name})")
        m = measure(state, tk)
        if measurement_filter is not None:
            m = measurement_filter(m, k)
        ref = float(reference(tk))
        inp.theta_ref_rad = ref
        inp.force_N[:] = m.force_N if due("force", k) else np.nan
        inp.position_m[:] = m.position_m if due("position", k) else np.nan
        inp.pressure_Pa[:] = m.pressure_Pa if due("pressure", k) else np.nan
        inp.spool_m[:] = m.spool_m if due("spool", k) else np.nan
        rudder_due = due("rudder", k)
        inp.rudder_angle_rad = float(m.rudder_angle_rad) if rudder_due else math.nan
        inp.rudder_rate_rad_s = float(m.rudder_rate_rad_s) if rudder_due else math.nan
        inp.healthy[:] = healthy(k) if healthy is not None else all_healthy
        out = law.step(inp)
        cmd = out.current_A.copy()
        if command_filter is not None:
            cmd = np.asarray(command_filter(cmd, k), dtype=float)
        t[k] = tk
        theta_ref[k] = ref
        theta[k] = state.theta_rad
        theta_dot[k] = state.theta_dot_rad_s
        force[k] = state.force_N
        position[k] = state.position_m
        pressure[k] = state.load_pressure_Pa
        spool[k] = state.spool_m
        current[k] = cmd
        health[k] = inp.healthy
        if on_tick is not None:
            on_tick(k, {"t": tk, "theta_ref": ref, "state": state, "measurement": m, "outputs": out, "current_A": cmd,
                        "law": law, "plant": plant})
        if k < n - 1:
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
        healthy=health,
    )


@dataclass(frozen=True)
class SimSetup:
    """Everything :func:`run_scenario` resolved from a scenario (for reports and reuse)."""

    name: str
    params: RigParameters
    control_period_s: float
    duration_s: float
    reference: Reference
    faults: Any
    sensors: Any
    seed: int
    law_settings: dict[str, Any]
    default_law: str


def resolve_scenario(scenario: str | Path | Any) -> SimSetup:
    """Load a scenario (packaged name, TOML path or ``hil.scenario.Scenario``) into a :class:`SimSetup`.

    Without ``hil.scenario`` only ``"paper"`` is known (KQx 2.7/2.8/2.9, 0.05 rad step,
    1 kHz, 0.5 s).
    """
    sc: Any = scenario
    if isinstance(scenario, (str, Path)):
        try:
            from hil.scenario import load_scenario
        except ImportError:
            if str(scenario) != "paper":
                raise SimError(
                    f"scenario {scenario!s}: hil.scenario is not available, only 'paper' is built in"
                ) from None
            return SimSetup("paper", RigParameters.paper(), 1e-3, 0.5, Step(0.05, 0.0), None, None, 0, {}, "paper")
        sc = load_scenario(str(scenario))
    controller = getattr(sc, "controller", None)
    settings = dict(getattr(controller, "settings", {}) or {})
    law = getattr(controller, "law", None) or "paper"
    return SimSetup(
        name=sc.name,
        params=sc.params,
        control_period_s=float(sc.control_period_s),
        duration_s=float(sc.duration_s),
        reference=from_command(sc.command, float(sc.duration_s)),
        faults=getattr(sc, "faults", None),
        sensors=getattr(sc, "sensors", None),
        seed=int(getattr(sc, "seed", 0) or 0),
        law_settings=settings,
        default_law=str(law),
    )


def make_measure(setup: SimSetup, faults: Any) -> Callable[[Any, float], Any]:
    """The sensor model of the scenario (``plant_emulator.sensors``) or the ideal fallback."""
    if setup.sensors is not None:
        try:
            from plant_emulator.sensors import SensorModel
        except ImportError:
            return ideal_measure(faults)
        model = SensorModel(setup.params, setup.sensors, setup.seed, faults=faults)
        measure: Callable[[Any, float], Any] = model.measure
        return measure
    return ideal_measure(faults)


def run_scenario(
    scenario: str | Path | Any,
    law_name: str | None = None,
    *,
    duration_s: float | None = None,
    overrides: Mapping[str, Any] | None = None,
    extra_faults: tuple[Any, ...] = (),
    design: ControllerDesign | None = None,
    **hooks: Any,
) -> tuple[SimResult, ControllerDesign]:
    """Build plant, sensors, design and law from a scenario and run the closed loop.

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
    **hooks
        Passed to :func:`run_closed_loop` (``measurement_filter``, ``command_filter``, ``on_tick``, ...).

    Returns
    -------
    (SimResult, ControllerDesign)
    """
    from plant_emulator.faults import FaultSet
    from plant_emulator.model import Plant

    setup = resolve_scenario(scenario)
    law = law_name or setup.default_law
    if design is None:
        settings = settings_for_law(law, {**setup.law_settings, **(overrides or {})})
        design, control_law = design_law(law, setup.params, setup.control_period_s, settings)
    else:
        control_law = make_law(law, design)
    faults = setup.faults if setup.faults is not None else FaultSet()
    if extra_faults:
        faults = faults.with_fault(*extra_faults)
    plant = Plant(setup.params, faults=faults)
    plant.reset()
    hooks.setdefault("measure", make_measure(setup, faults))
    result = run_closed_loop(
        plant,
        control_law,
        setup.reference,
        duration_s=duration_s if duration_s is not None else setup.duration_s,
        control_period_s=setup.control_period_s,
        scenario_name=setup.name,
        **hooks,
    )
    return result, design


def _replace_measurement(m: Any, **changes: Any) -> Any:
    """``dataclasses.replace`` for measurement objects (helper for filters)."""
    return dataclasses.replace(m, **changes)
