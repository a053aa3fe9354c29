"""Run one scenario for several laws and tabulate / plot the result (``hil compare``).

Each law gets its own design (``settings_for_law`` with the scenario's and the
caller's overrides) and is run on the scenario's plant with the scenario's sensor
model through the offline loop :func:`hil.sim.run_closed_loop`, the rig's health monitor
included: a fault the monitor detects (silent channel, valve jam, pressure loss, ...)
fails the channel as on the rig, and the run's notes say which and when.  A design the
coupled check refuses (:class:`hil.control.design.DesignError`) is reported as refused,
with the reason.

The plant applies every command at the command latency the law was designed for
(``command_latency_s``, default :data:`hil.params.DEFAULT_COMMAND_LATENCY_S`), as the rig's
actuators do: :class:`CommandLatencyPlant`. Every row states whose law it is, its gains and
whether the 20 ms command prefilter was on (:func:`compare_laws` ``prefilter_variants``).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.analysis.tables import markdown_table, write_json
from hil.control.design import ControllerDesign, DesignError
from hil.control.registry import LAW_LABELS, LAW_NAMES, design_law, make_law, settings_for_law
from hil.control.settings import ControllerSettings, SettingsError
from hil.params import N_CHANNELS, RigParameters
from hil.scenario import Scenario
from hil.sim import SimError, SimResult, SimSetup, make_measure, resolve_scenario, run_closed_loop
from plant_emulator.model import ModelError, Plant

METRIC_COLUMNS: tuple[tuple[str, str], ...] = (
    ("peak_force_spread_N", "peak spread (N)"),
    ("rms_force_spread_N", "RMS spread (N)"),
    ("final_force_spread_N", "final spread (N)"),
    ("tracking_rms_rad", "tracking RMS (rad)"),
    ("tracking_max_rad", "tracking max (rad)"),
    ("theta_overshoot_pct", "overshoot (%)"),
    ("settling_time_s", "settling (s)"),
    ("peak_current_A", "peak current (A)"),
    ("mean_abs_di_dt_A_s", "mean abs di/dt (A/s)"),
    ("di_sign_changes_per_s", "di sign changes (1/s)"),
)
"""Metric keys of :func:`hil.metrics.compute_metrics` shown in the tables, with headings."""

PAPER_FAMILY: tuple[str, ...] = ("paper", "paper-diag", "deflection", "paper+force-eq")
"""The laws built on the paper's synchronisation term (its law as written, its diagonal ``k``, our deflection ``k``)."""

_DESIGNS: dict[tuple[Any, ...], ControllerDesign] = {}


def design_for(setup: SimSetup, law: str, overrides: Mapping[str, Any] | None = None) -> ControllerDesign:
    """The (cached) checked design of ``law`` for a resolved scenario.

    Raises
    ------
    DesignError, SettingsError
        The coupled check refuses the design, or a setting is invalid.
    """
    settings = settings_for_law(law, {**setup.law_settings, **(overrides or {})})
    key = (setup.params, setup.control_period_s, settings, law)
    if key not in _DESIGNS:
        _DESIGNS[key] = design_law(law, setup.params, setup.control_period_s, settings).design
    return _DESIGNS[key]


class CommandLatencyPlant(Plant):
    """A :class:`~plant_emulator.model.Plant` that applies each command ``latency_s`` after it is given.

    ``step(u_k, T)`` integrates the period ``[t_k, t_k + T)``: with ``latency_s = d T + l``
    it holds ``u_{k-d-1}`` until ``t_k + l`` and ``u_{k-d}`` after (zero current before the
    first command), the latency model of :func:`hil.control.model.delayed_zoh`; 0 is the
    plain plant. ``l`` must be a whole number of plant substeps.

    Raises
    ------
    ModelError
        If the latency is negative or not a whole number of substeps.
    """

    def __init__(self, params: RigParameters, *, latency_s: float, period_s: float, **kwargs: Any) -> None:
        super().__init__(params, **kwargs)
        if not (math.isfinite(latency_s) and latency_s >= 0.0):
            raise ModelError(f"command latency must be a finite number >= 0 s, got {latency_s!r}")
        substeps = latency_s / self.substep_s
        if abs(substeps - round(substeps)) > 1e-6:
            raise ModelError(f"command latency {latency_s!r} s is not a whole number of {self.substep_s:g} s substeps")
        self.latency_s = float(latency_s)
        self._whole = math.floor(latency_s / period_s + 1e-9)
        self._fraction_s = latency_s - self._whole * period_s
        if self._fraction_s < 0.5 * self.substep_s:
            self._fraction_s = 0.0
        self._queue: deque[NDArray[np.float64]] = deque()
        self._clear_queue()

    def _clear_queue(self) -> None:
        self._queue = deque(np.zeros(N_CHANNELS) for _ in range(self._whole + 1))

    def reset(self, theta0_rad: float = 0.0) -> None:
        """Reset the plant and forget the commands in flight."""
        super().reset(theta0_rad)
        if hasattr(self, "_queue"):
            self._clear_queue()

    def step(self, current_A: Any, duration_s: float) -> None:
        """Advance ``duration_s`` (one control period) with ``current_A`` applied ``latency_s`` late."""
        if self.latency_s == 0.0:
            super().step(current_A, duration_s)
            return
        self._queue.append(np.array(current_A, dtype=float))
        previous = self._queue.popleft()  # u_{k-d-1}
        now = self._queue[0]  # u_{k-d}
        if self._fraction_s > 0.0:
            super().step(previous, self._fraction_s)
            super().step(now, duration_s - self._fraction_s)
        else:
            super().step(now, duration_s)


def law_gains(law: str, settings: ControllerSettings) -> str:
    """The gains that define law ``law``, as one line (what a results row must state)."""
    st = settings
    parts: list[str] = []
    if law in ("paper", "paper-diag", "deflection", "paper+force-eq"):
        diag = st.sync_coefficients()
        if len(set(diag)) == 1:
            parts.append(f"k = {diag[0]:g} I")
        else:
            parts.append("k = diag(" + ", ".join(f"{k:g}" for k in diag) + ")")
        if st.k_deflection:
            parts.append(f"k_deflection = {st.k_deflection:g}")
        parts.append(f"h = {st.h:g} A")
        parts.append(f"phi = {st.boundary_layer:g}" if st.boundary_layer > 0 else "pure sign")
    if law in ("force-eq", "paper+force-eq"):
        parts.append(f"kp = {st.kp_force:g} A/N, ki = {st.ki_force:g} A/(N s)")
    if law == "lqr":
        parts.append(
            f"w_angle = {st.lqr_angle_weight:g}, w_spread = {st.lqr_spread_weight:g}, "
            f"w_state = {st.lqr_state_weight:g}, process noise {st.lqr_process_noise:g}, "
            f"offset noise {st.lqr_disturbance_noise:g}"
        )
    else:
        parts.append("modal K (-30, -150 rad/s)")
    return ", ".join(parts)


def prefilter_text(settings: ControllerSettings) -> str:
    """``"20 ms"`` or ``"none"``: the command prefilter of a row."""
    tau = settings.reference_tau_s
    return f"{tau * 1e3:g} ms" if tau > 0 else "none"


@dataclass
class LawRun:
    """One law on one scenario.

    Attributes
    ----------
    law : str
    result : SimResult or None
        None when refused or failed.
    metrics : dict or None
        :meth:`hil.sim.SimResult.metrics`.
    refused : str or None
        Why the design was refused or the run failed (DesignError / SimError text).
    notes : list of str
        The health monitor's events of the run (which channel failed, why and when).
    gains : str
        The law's defining gains (:func:`law_gains`).
    prefilter : str
        The command prefilter (:func:`prefilter_text`).
    latency_s : float
        Command latency of the plant and of the design [s].
    """

    law: str
    result: SimResult | None
    metrics: dict[str, Any] | None
    refused: str | None = None
    notes: list[str] = field(default_factory=list)
    gains: str = ""
    prefilter: str = ""
    latency_s: float = 0.0

    @property
    def label(self) -> str:
        """Whose law it is (:data:`hil.control.registry.LAW_LABELS`)."""
        return LAW_LABELS.get(self.law, "")


def run_law(
    scenario: str | Path | Scenario,
    law: str,
    *,
    duration_s: float | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> LawRun:
    """Run ``law`` on ``scenario``; refusals and divergences come back in :attr:`LawRun.refused`.

    The plant applies the commands at the design's ``command_latency_s``.
    """
    setup = resolve_scenario(scenario)
    try:
        settings = settings_for_law(law, {**setup.law_settings, **(overrides or {})})
    except SettingsError as exc:
        return LawRun(law, None, None, refused=f"design refused: {exc}")
    gains, prefilter, latency = law_gains(law, settings), prefilter_text(settings), settings.command_latency_s
    try:
        design = design_for(setup, law, overrides)
    except (DesignError, SettingsError) as exc:
        return LawRun(law, None, None, refused=f"design refused: {exc}", gains=gains, prefilter=prefilter)
    try:
        plant = CommandLatencyPlant(
            setup.params, latency_s=latency, period_s=setup.control_period_s, faults=setup.faults
        )
        plant.reset()
        result = run_closed_loop(
            plant,
            make_law(law, design),
            setup.reference,
            duration_s=duration_s if duration_s is not None else setup.duration_s,
            control_period_s=setup.control_period_s,
            measure=make_measure(setup, setup.faults),
            scenario_name=setup.name,
        )
    except (SimError, ModelError) as exc:
        return LawRun(law, None, None, refused=f"run failed: {exc}", gains=gains, prefilter=prefilter)
    return LawRun(
        law,
        result,
        result.metrics(),
        notes=result.health_notes(),
        gains=gains,
        prefilter=prefilter,
        latency_s=latency,
    )


@dataclass
class Comparison:
    """Every law on one scenario.

    Attributes
    ----------
    scenario, description : str
    duration_s : float
        Simulated time per law [s].
    runs : list of LawRun
        One per law with the law's own prefilter setting (the figures and ratios use these).
    overrides : dict
        Controller settings applied on top of each law's defaults.
    variants : list of LawRun
        The same laws with the command prefilter off (``reference_tau_s = 0``), when asked for.
    """

    scenario: str
    description: str
    duration_s: float
    runs: list[LawRun]
    overrides: dict[str, Any] = field(default_factory=dict)
    variants: list[LawRun] = field(default_factory=list)

    def run(self, law: str) -> LawRun:
        """The run of ``law`` (KeyError if it was not compared)."""
        for r in self.runs:
            if r.law == law:
                return r
        raise KeyError(law)

    def variant(self, law: str) -> LawRun:
        """The run of ``law`` without the prefilter (KeyError if it was not run)."""
        for r in self.variants:
            if r.law == law:
                return r
        raise KeyError(law)

    def best_law(self, key: str = "peak_force_spread_N", laws: Sequence[str] | None = None) -> str | None:
        """The law with the smallest ``key`` among the runs that ran and settled (or all that ran).

        ``laws``: only among these (default: every law compared).
        """
        ran = [
            r
            for r in self.runs
            if r.metrics is not None and r.metrics.get(key) is not None and (laws is None or r.law in laws)
        ]
        settled = [r for r in ran if r.metrics is not None and r.metrics.get("settling_time_s") is not None]
        pool = settled or ran
        if not pool:
            return None
        return min(pool, key=lambda r: float(r.metrics[key] if r.metrics else math.inf)).law

    def ratio(
        self, law: str, baseline: str = "none", key: str = "peak_force_spread_N", *, prefilter: bool = True
    ) -> float | None:
        """``key(baseline) / key(law)``: how many times smaller ``law`` makes it (None if unavailable).

        ``prefilter`` false: both from :attr:`variants` (the prefilter off).
        """
        pick = self.run if prefilter else self.variant
        try:
            a, b = pick(baseline).metrics, pick(law).metrics
        except KeyError:
            return None
        if a is None or b is None or not a.get(key) or not b.get(key):
            return None
        return float(a[key]) / float(b[key])

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (no time series)."""

        def row(r: LawRun) -> dict[str, Any]:
            return {
                "metrics": r.metrics,
                "refused": r.refused,
                "notes": r.notes,
                "label": r.label,
                "gains": r.gains,
                "prefilter": r.prefilter,
                "command_latency_s": r.latency_s,
            }

        return {
            "scenario": self.scenario,
            "description": self.description,
            "duration_s": self.duration_s,
            "overrides": dict(self.overrides),
            "best_law_peak_spread": self.best_law(),
            "ratio_none_over_paper_peak_spread": self.ratio("paper"),
            "laws": {r.law: row(r) for r in self.runs},
            "without_prefilter": {r.law: row(r) for r in self.variants},
        }

    def markdown(self) -> str:
        """The metrics table (one row per law, then per law without the prefilter)."""
        header = ["law", "whose", "gains", "prefilter", *(label for _, label in METRIC_COLUMNS)]
        rows: list[list[Any]] = []
        for r in [*self.runs, *self.variants]:
            head = [r.law, r.label, r.gains, r.prefilter]
            if r.metrics is None:
                rows.append([*head, r.refused or "refused", *["-"] * (len(METRIC_COLUMNS) - 1)])
            else:
                rows.append([*head, *(r.metrics.get(key) for key, _ in METRIC_COLUMNS)])
        return markdown_table(header, rows)

    def reproduction_markdown(self) -> str:
        """The short table of docs/results.md section 1: peak spread and ratio vs ``none``, both prefilters."""
        header = ["law", "whose", "gains", "prefilter", "peak spread (N)", "ratio vs none", "settling (s)"]
        rows: list[list[Any]] = []
        for runs, on in ((self.runs, True), (self.variants, False)):
            for r in runs:
                head = [f"`{r.law}`", r.label, r.gains, r.prefilter]
                if r.metrics is None:
                    rows.append([*head, r.refused or "refused", "-", "-"])
                    continue
                ratio = self.ratio(r.law, prefilter=on)
                rows.append(
                    [
                        *head,
                        r.metrics.get("peak_force_spread_N"),
                        f"{ratio:.3g}" if ratio is not None else "-",
                        r.metrics.get("settling_time_s"),
                    ]
                )
        return markdown_table(header, rows)


def compare_laws(
    scenario: str | Path | Scenario,
    laws: Sequence[str] = LAW_NAMES,
    *,
    duration_s: float | None = None,
    overrides: Mapping[str, Any] | None = None,
    prefilter_variants: bool = False,
) -> Comparison:
    """Run every law of ``laws`` on ``scenario`` (see :func:`run_law`).

    ``prefilter_variants``: also run each law with the command prefilter off
    (``reference_tau_s = 0`` over ``overrides``), kept in :attr:`Comparison.variants`.
    """
    setup = resolve_scenario(scenario)
    runs = [run_law(setup.scenario, law, duration_s=duration_s, overrides=overrides) for law in laws]
    variants = []
    if prefilter_variants:
        off = {**(overrides or {}), "reference_tau_s": 0.0}
        variants = [run_law(setup.scenario, law, duration_s=duration_s, overrides=off) for law in laws]
    return Comparison(
        scenario=setup.name,
        description=setup.scenario.description,
        duration_s=duration_s if duration_s is not None else setup.duration_s,
        runs=runs,
        overrides=dict(overrides or {}),
        variants=variants,
    )


# --------------------------------------------------------------------------- figures


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


CHANNEL_COLOURS = ("tab:blue", "tab:orange", "tab:green")


def _panel_grid(plt: Any, n: int, panel_height_in: float) -> tuple[Any, Any]:
    """A figure of ``n`` panels 6 in wide, in two columns (one for a single panel); the unused panel hidden."""
    cols = 2 if n > 1 else 1
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(6.0 * cols, panel_height_in * rows), squeeze=False)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    return fig, axes


def _save(plt: Any, fig: Any, path: str | Path, dpi: int = 110) -> Path:
    """Lay out ``fig``, write it to ``path`` as PNG and close it; the path written."""
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out


def plot_forces(comparison: Comparison, path: str | Path, laws: Sequence[str] = ("none", "paper")) -> Path:
    """Forces per channel, one panel per law side by side (the paper's Fig. 3 and Fig. 4).

    Refused laws get an empty panel saying so.
    """
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(laws), figsize=(5.2 * len(laws), 3.8), sharey=True, squeeze=False)
    for ax, law in zip(axes[0], laws, strict=True):
        try:
            run = comparison.run(law)
        except KeyError:
            run = LawRun(law, None, None, refused="not run")
        ax.set_title(f"{law}" + (" (no synchronisation)" if law == "none" else ""))
        ax.set_xlabel("t (s)")
        ax.grid(True, alpha=0.3)
        if run.result is None:
            ax.text(0.5, 0.5, run.refused or "refused", ha="center", va="center", wrap=True, transform=ax.transAxes)
            continue
        r = run.result
        for n in range(N_CHANNELS):
            ax.plot(r.t, r.force[:, n] / 1e3, color=CHANNEL_COLOURS[n], lw=1.2, label=f"F{n + 1}")
        peak = run.metrics["peak_force_spread_N"] if run.metrics else math.nan
        ax.text(0.98, 0.04, f"peak spread {peak:.0f} N", ha="right", va="bottom", transform=ax.transAxes)
        ax.legend(loc="upper right")
    axes[0][0].set_ylabel("channel force (kN)")
    fig.suptitle(f"Scenario {comparison.scenario}: channel forces")
    return _save(plt, fig, path)


def plot_spread(comparison: Comparison, path: str | Path) -> Path:
    """Force spread ``max F - min F`` of every law on one plot (log scale when it spans decades)."""
    from hil.metrics import force_spread

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8.0, 4.2))
    spans = []
    for run in comparison.runs:
        if run.result is None:
            ax.plot([], [], ls="none", label=f"{run.law}: refused")
            continue
        r = run.result
        spread = force_spread(r.force, r.healthy)
        spans.append(spread)
        ax.plot(r.t, spread, lw=1.2, label=run.law)
    if spans:
        positive = np.concatenate([s[s > 0] for s in spans]) if any((s > 0).any() for s in spans) else None
        if positive is not None and positive.max() / max(positive.min(), 1e-9) > 1e3:
            ax.set_yscale("symlog", linthresh=1.0)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("force spread max F - min F (N)")
    ax.set_title(f"Scenario {comparison.scenario}: force spread per law")
    ax.grid(True, alpha=0.3)
    ax.legend()
    return _save(plt, fig, path)


def plot_tracking(comparison: Comparison, path: str | Path) -> Path:
    """Rudder angle of every law and the command."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8.0, 3.6))
    ref_drawn = False
    for run in comparison.runs:
        if run.result is None:
            continue
        r = run.result
        if not ref_drawn:
            ax.plot(r.t, r.theta_ref, "k--", lw=1.0, label="command")
            ref_drawn = True
        ax.plot(r.t, r.theta, lw=1.2, label=run.law)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("rudder angle (rad)")
    ax.set_title(f"Scenario {comparison.scenario}: rudder angle")
    ax.grid(True, alpha=0.3)
    if ref_drawn:
        ax.legend()
    return _save(plt, fig, path)


def write_comparison(comparison: Comparison, out_dir: str | Path, *, figures: bool = True) -> dict[str, Path]:
    """Write ``<scenario>-compare.md`` / ``.json`` and the figures into ``out_dir``; return the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = comparison.scenario
    paths = {"markdown": out / f"{stem}-compare.md", "json": out / f"{stem}-compare.json"}
    text = f"# Scenario {stem}: law comparison\n\n{comparison.description}\n\n" + comparison.markdown()
    paths["markdown"].write_text(text)
    write_json(paths["json"], comparison.to_dict())
    if figures:
        paths["forces"] = plot_forces(comparison, out / f"{stem}-forces.png")
        paths["spread"] = plot_spread(comparison, out / f"{stem}-spread.png")
        paths["tracking"] = plot_tracking(comparison, out / f"{stem}-tracking.png")
    return paths


def plot_library_spread(comparisons: Sequence[Comparison], path: str | Path) -> Path:
    """Small multiples: the force spread of every law, one panel per scenario."""
    from hil.metrics import force_spread

    plt = _pyplot()
    fig, axes = _panel_grid(plt, len(comparisons), 2.8)
    for ax, comp in zip(axes.flat, comparisons, strict=False):
        for run in comp.runs:
            if run.result is None:
                ax.plot([], [], ls="none", label=f"{run.law}: refused")
                continue
            spread = force_spread(run.result.force, run.result.healthy)
            ax.plot(run.result.t, np.maximum(spread, 1e-3), lw=1.0, label=run.law)
        ax.set_yscale("log")
        ax.set_title(comp.scenario, fontsize=9)
        ax.set_xlabel("t (s)", fontsize=8)
        ax.set_ylabel("spread (N)", fontsize=8)
        ax.grid(True, alpha=0.3)
    handles, labels = axes[0][0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=9)
    fig.suptitle("Force spread max F - min F over the healthy channels, every scenario and law (floor 1e-3 N)")
    fig.tight_layout(rect=(0.0, 0.04, 1.0, 1.0))
    out = Path(path)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
