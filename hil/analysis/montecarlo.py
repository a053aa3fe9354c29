"""Monte Carlo robustness: N rigs with parameters drawn within stated tolerances, every law.

The controller is designed once per law for the nominal (paper) rig and is *not*
redesigned per rig: the question is how a fixed controller copes with the spread of
real hardware.  The plants of all rigs are stepped together by
:class:`plant_emulator.batch.BatchPlant`; the laws step per rig (one
:class:`hil.control.laws.ControlLaw` each) with the same feedback schedule as
:func:`hil.sim.run_closed_loop` (signals not due are NaN) and ideal sensors.  Unlike that
loop, no health monitor runs here: every channel stays in the law's use.

Every law runs with the realtime rig's command latency (default
:data:`hil.params.DEFAULT_COMMAND_LATENCY_S`, the latency the laws' default gains are designed
and checked for): period ``k`` holds the previous command over its first ``L`` plant substeps,
as :func:`hil.sim.run_closed_loop` with ``command_latency_substeps=L`` does.

A rig counts as *stable* when its state stays finite, the rudder ends within
``STABLE_BAND`` of the step (mean over the last 5 %), and in the last 10 % it moves by
less than that band (no sustained oscillation).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.analysis.compare import _pyplot
from hil.analysis.tables import markdown_table
from hil.arrays import FloatArray
from hil.control.design import ControllerDesign, DesignError
from hil.control.registry import LAW_NAMES, design_law, make_law, settings_for_law
from hil.metrics import compute_metrics
from hil.params import (
    DEFAULT_COMMAND_LATENCY_S,
    N_CHANNELS,
    ChannelParameters,
    RigParameters,
    RudderParameters,
)
from hil.reference import Reference, Step
from hil.sim import feedback_schedule

CHANNEL_TOLERANCES: dict[str, float] = {
    "kqx": 0.05,
    "k_valve": 0.10,
    "tau_valve": 0.10,
    "area": 0.02,
    "leakage": 0.50,
    "stiffness": 0.10,
    "damping": 0.20,
    "bulk_modulus": 0.10,
}
"""Relative half-widths of the uniform draws of each channel's parameters (independent per channel)."""

RUDDER_TOLERANCES: dict[str, float] = {"inertia": 0.10, "damping": 0.20}
"""Relative half-widths of the rudder's parameters (one draw per rig)."""

STABLE_BAND = 0.02
"""Final-angle band for "stable", fraction of the step."""


def draw_rigs(
    n_rigs: int,
    seed: int = 0,
    *,
    nominal: ChannelParameters | None = None,
    rudder: RudderParameters | None = None,
    channel_tolerances: Mapping[str, float] = CHANNEL_TOLERANCES,
    rudder_tolerances: Mapping[str, float] = RUDDER_TOLERANCES,
) -> list[RigParameters]:
    """``n_rigs`` rigs, every toleranced parameter uniform in ``nominal * (1 +/- tol)``.

    Parameters
    ----------
    n_rigs : int
        Number of rigs.
    seed : int
        ``numpy.random.default_rng`` seed (reproducible draws).
    nominal, rudder : optional
        Nominal channel (default: the paper's mean channel, ``KQx`` 2.8) and rudder.
    channel_tolerances, rudder_tolerances : mapping
        Field name -> relative half-width.
    """
    rng = np.random.default_rng(seed)
    nominal = nominal or ChannelParameters()
    rudder = rudder or RudderParameters()
    rigs = []
    for _ in range(n_rigs):
        channels = []
        for _n in range(N_CHANNELS):
            changes = {
                k: getattr(nominal, k) * (1.0 + tol * rng.uniform(-1.0, 1.0)) for k, tol in channel_tolerances.items()
            }
            channels.append(dataclasses.replace(nominal, **changes))
        r_changes = {
            k: getattr(rudder, k) * (1.0 + tol * rng.uniform(-1.0, 1.0)) for k, tol in rudder_tolerances.items()
        }
        rigs.append(RigParameters(channels=tuple(channels), rudder=dataclasses.replace(rudder, **r_changes)))
    return rigs


@dataclass
class BatchRun:
    """Signals of a batch closed loop, rigs on the first axis.

    Attributes
    ----------
    t : ndarray (N,)
    theta_ref : ndarray (N,)
    theta : ndarray (n_rigs, N)
    force, current : ndarray (n_rigs, N, 3)
    diverged : ndarray (n_rigs,) of bool
        State became non-finite (the rig's later samples are NaN).
    """

    t: FloatArray
    theta_ref: FloatArray
    theta: FloatArray
    force: FloatArray
    current: FloatArray
    diverged: NDArray[np.bool_]


def run_batch(
    law_name: str,
    design: ControllerDesign,
    rigs: Sequence[RigParameters],
    reference: Reference,
    *,
    duration_s: float,
    control_period_s: float,
    faults: Sequence[Any] | None = None,
    measures: Sequence[Callable[[Any, float], Any] | None] | None = None,
    command_latency_s: float = 0.0,
) -> BatchRun:
    """Closed loop of one law on every rig of ``rigs`` (plants in one :class:`BatchPlant`).

    Parameters
    ----------
    faults : sequence of plant_emulator.faults.FaultSet or None, optional
        One per rig, played by the plant (valve, pressure and load faults).
    measures : sequence of callables or None, optional
        One per rig: ``measure(state, t) -> Measurement`` (a sensor model with its sensor
        faults, as in :func:`hil.sim.run_closed_loop`); ``None`` entries, or no sequence,
        give the law the plant's true state (the fast path).
    command_latency_s : float
        Command latency [s], a whole number of plant substeps shorter than the period: the
        batch equivalent of :func:`hil.sim.run_closed_loop`'s ``command_latency_substeps``
        (``test_batch_loop_matches_single_rig_loop``). The default, 0, is that loop's default, so a
        caller that runs both loops with their defaults compares like with like;
        :func:`monte_carlo` passes the realtime latency.

    Raises
    ------
    plant_emulator.model.ModelError
        If the latency is not a whole number of substeps (from :class:`BatchPlant`), or
        not shorter than the control period (at the first step).
    """
    from plant_emulator.batch import BatchPlant

    n_rigs = len(rigs)
    plant = BatchPlant(rigs, faults=faults, command_latency_s=command_latency_s)
    measured = [j for j in range(n_rigs) if measures is not None and measures[j] is not None]
    laws = [make_law(law_name, design) for _ in range(n_rigs)]
    for law in laws:
        law.reset()
    periods, phases = feedback_schedule(control_period_s)
    n = round(duration_s / control_period_s) + 1
    t: FloatArray = np.arange(n, dtype=float) * control_period_s
    theta_ref = np.array([float(reference(tk)) for tk in t])
    theta = np.full((n_rigs, n), np.nan)
    force = np.full((n_rigs, n, N_CHANNELS), np.nan)
    current = np.zeros((n_rigs, n, N_CHANNELS))
    diverged = np.zeros(n_rigs, dtype=bool)
    cmd = np.zeros((n_rigs, N_CHANNELS))

    def due(group: str, k: int) -> bool:
        return k % periods[group] == phases[group] % periods[group]

    for k in range(n):
        th = plant.theta_rad
        th_dot = plant.theta_dot_rad_s
        f = plant.force_N
        x = plant.position_m
        p = plant.load_pressure_Pa
        xv = plant.spool_m
        finite = np.isfinite(th) & np.isfinite(f).all(axis=1)
        diverged |= ~finite
        d_force, d_pos, d_p, d_xv, d_rud = (due(g, k) for g in ("force", "position", "pressure", "spool", "rudder"))
        if measured:
            assert measures is not None
            # rigs with a sensor model read their sensors instead of the true state (copies: th, f... are fresh)
            for j in measured:
                if diverged[j]:
                    continue
                measure = measures[j]
                assert measure is not None
                m = measure(plant.state(j), float(t[k]))
                th[j], th_dot[j] = m.rudder_angle_rad, m.rudder_rate_rad_s
                f[j], x[j], p[j], xv[j] = m.force_N, m.position_m, m.pressure_Pa, m.spool_m
        for j, law in enumerate(laws):
            if diverged[j]:
                cmd[j] = 0.0
                continue
            inp = law.inputs
            inp.theta_ref_rad = theta_ref[k]
            inp.force_N[:] = f[j] if d_force else np.nan
            inp.position_m[:] = x[j] if d_pos else np.nan
            inp.pressure_Pa[:] = p[j] if d_p else np.nan
            inp.spool_m[:] = xv[j] if d_xv else np.nan
            inp.rudder_angle_rad = float(th[j]) if d_rud else math.nan
            inp.rudder_rate_rad_s = float(th_dot[j]) if d_rud else math.nan
            out = law.step(inp)
            cmd[j] = out.current_A
            if not np.isfinite(cmd[j]).all():
                diverged[j] = True
                cmd[j] = 0.0
        ok = ~diverged
        if measured:  # record the true state, not the readings
            th, f = plant.theta_rad, plant.force_N
        theta[ok, k] = th[ok]
        force[ok, k] = f[ok]
        current[:, k] = cmd
        if k < n - 1:
            with np.errstate(all="ignore"):
                plant.step(cmd, control_period_s)
    return BatchRun(t, theta_ref, theta, force, current, diverged)


def rig_stable(t: FloatArray, theta_ref: FloatArray, theta: FloatArray) -> bool:
    """The "stable" rule of the module docstring for one rig's rudder angle."""
    if not np.all(np.isfinite(theta)):
        return False
    step = abs(theta_ref[-1] - theta[0]) or 1.0
    n = theta.size
    final = theta[n - max(1, round(0.05 * n)) :]
    tail = theta[n - max(2, round(0.10 * n)) :]
    return bool(abs(final.mean() - theta_ref[-1]) <= STABLE_BAND * step and np.ptp(tail) <= STABLE_BAND * step)


@dataclass
class LawSpread:
    """Monte Carlo outcome of one law."""

    law: str
    n_rigs: int
    n_stable: int
    peak_spread_N: FloatArray
    final_spread_N: FloatArray
    settling_s: FloatArray
    refused: str | None = None

    def summary(self) -> dict[str, Any]:
        """Share stable and p50 / p95 / max of the spreads over the stable rigs."""

        def stats(values: FloatArray) -> dict[str, float | None]:
            v = values[np.isfinite(values)]
            if v.size == 0:
                return {"p50": None, "p95": None, "max": None}
            return {"p50": float(np.percentile(v, 50)), "p95": float(np.percentile(v, 95)), "max": float(v.max())}

        return {
            "law": self.law,
            "n_rigs": self.n_rigs,
            "n_stable": self.n_stable,
            "stable_share": self.n_stable / self.n_rigs if self.n_rigs else None,
            "peak_force_spread_N": stats(self.peak_spread_N),
            "final_force_spread_N": stats(self.final_spread_N),
            "settling_time_s": stats(self.settling_s),
            "refused": self.refused,
        }


@dataclass
class MonteCarloResult:
    """All laws over the same drawn rigs."""

    n_rigs: int
    seed: int
    duration_s: float
    step_rad: float
    laws: list[LawSpread]
    command_latency_s: float = DEFAULT_COMMAND_LATENCY_S
    """Latency [s] of the plants' commands and of the laws' designs."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready, with the tolerances and the per-rig peak spreads."""
        return {
            "n_rigs": self.n_rigs,
            "seed": self.seed,
            "duration_s": self.duration_s,
            "step_rad": self.step_rad,
            "command_latency_s": self.command_latency_s,
            "channel_tolerances": CHANNEL_TOLERANCES,
            "rudder_tolerances": RUDDER_TOLERANCES,
            "stable_band": STABLE_BAND,
            "summary": [s.summary() for s in self.laws],
            "peak_force_spread_N_per_rig": {s.law: s.peak_spread_N.tolist() for s in self.laws},
        }

    def markdown(self) -> str:
        """One row per law: stable share and spread percentiles."""
        header = [
            "law",
            "stable",
            "peak spread p50 (N)",
            "p95 (N)",
            "max (N)",
            "final spread p50 (N)",
            "p95 (N)",
            "max (N)",
            "settling p95 (s)",
        ]
        rows: list[list[Any]] = []
        for s in self.laws:
            m = s.summary()
            if s.refused:
                rows.append([s.law, f"refused: {s.refused}", *["-"] * 7])
                continue
            pk, fn = m["peak_force_spread_N"], m["final_force_spread_N"]
            rows.append(
                [
                    s.law,
                    f"{s.n_stable}/{s.n_rigs}",
                    pk["p50"],
                    pk["p95"],
                    pk["max"],
                    fn["p50"],
                    fn["p95"],
                    fn["max"],
                    m["settling_time_s"]["p95"],
                ]
            )
        return markdown_table(header, rows)


def monte_carlo(
    n_rigs: int = 100,
    laws: Sequence[str] = LAW_NAMES,
    *,
    duration_s: float = 0.5,
    step_rad: float = 0.05,
    control_period_s: float = 1e-3,
    seed: int = 1,
    command_latency_s: float = DEFAULT_COMMAND_LATENCY_S,
) -> MonteCarloResult:
    """Run every law on the same ``n_rigs`` drawn rigs (:func:`draw_rigs`) for a ``step_rad`` step.

    Each law is designed and checked for ``command_latency_s`` [s] (the setting of the same name)
    and its plants apply commands with that latency, so design and plant agree.
    """
    rigs = draw_rigs(n_rigs, seed)
    nominal = RigParameters.paper()
    reference = Step(step_rad, 0.0)
    out = []
    for law in laws:
        try:
            settings = settings_for_law(law, {"command_latency_s": command_latency_s})
            design = design_law(law, nominal, control_period_s, settings).design
        except DesignError as exc:
            out.append(LawSpread(law, n_rigs, 0, np.array([]), np.array([]), np.array([]), refused=str(exc)))
            continue
        run = run_batch(
            law,
            design,
            rigs,
            reference,
            duration_s=duration_s,
            control_period_s=control_period_s,
            command_latency_s=command_latency_s,
        )
        peak = np.full(n_rigs, np.nan)
        final = np.full(n_rigs, np.nan)
        settle = np.full(n_rigs, np.nan)
        n_stable = 0
        for j in range(n_rigs):
            if run.diverged[j] or not rig_stable(run.t, run.theta_ref, run.theta[j]):
                continue
            n_stable += 1
            m = compute_metrics(run.t, run.theta_ref, run.theta[j], run.force[j], run.current[j])
            peak[j] = m["peak_force_spread_N"]
            final[j] = m["final_force_spread_N"]
            settle[j] = m["settling_time_s"] if m["settling_time_s"] is not None else np.nan
        out.append(LawSpread(law, n_rigs, n_stable, peak, final, settle))
    return MonteCarloResult(n_rigs, seed, duration_s, step_rad, out, command_latency_s)


def plot_monte_carlo(result: MonteCarloResult, path: str | Path) -> Path:
    """Distribution (box plot over the stable rigs) of the peak force spread per law."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8.0, 4.0))
    data, labels = [], []
    for s in result.laws:
        v = s.peak_spread_N[np.isfinite(s.peak_spread_N)] if s.peak_spread_N.size else np.array([])
        data.append(v if v.size else np.array([np.nan]))
        labels.append(f"{s.law}\n{s.n_stable}/{s.n_rigs} stable")
    ax.boxplot(data, whis=(5, 95), showfliers=True)
    ax.set_xticks(range(1, len(labels) + 1), labels)
    ax.set_yscale("log")
    ax.set_ylabel("peak force spread (N)")
    ax.set_title(f"Monte Carlo, {result.n_rigs} rigs, {result.step_rad} rad step (whiskers p5-p95)")
    ax.grid(True, alpha=0.3, which="both")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
