"""Run one scenario for several laws and tabulate / plot the result (``hil compare``).

Each law gets its own design (``settings_for_law`` with the scenario's and the
caller's overrides) and is run on the scenario's plant with the scenario's sensor
model through the offline loop :func:`hil.sim.run_scenario`, the rig's health monitor
included: a fault the monitor detects (silent channel, valve jam, pressure loss, ...)
fails the channel as on the rig, and the run's notes say which and when.  A design the
coupled check refuses (:class:`hil.control.design.DesignError`) is reported as refused,
with the reason.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hil.analysis.tables import markdown_table, write_json
from hil.control.design import ControllerDesign, DesignError
from hil.control.registry import LAW_NAMES, design_law, settings_for_law
from hil.control.settings import SettingsError
from hil.params import N_CHANNELS
from hil.scenario import Scenario
from hil.sim import SimError, SimResult, SimSetup, resolve_scenario, run_scenario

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
    """

    law: str
    result: SimResult | None
    metrics: dict[str, Any] | None
    refused: str | None = None
    notes: list[str] = field(default_factory=list)


def run_law(
    scenario: str | Path | Scenario,
    law: str,
    *,
    duration_s: float | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> LawRun:
    """Run ``law`` on ``scenario``; refusals and divergences come back in :attr:`LawRun.refused`."""
    setup = resolve_scenario(scenario)
    try:
        design = design_for(setup, law, overrides)
    except (DesignError, SettingsError) as exc:
        return LawRun(law, None, None, refused=f"design refused: {exc}")
    try:
        result, _ = run_scenario(setup.scenario, law, duration_s=duration_s, design=design)
    except SimError as exc:
        return LawRun(law, None, None, refused=f"run failed: {exc}")
    return LawRun(law, result, result.metrics(), notes=result.health_notes())


@dataclass
class Comparison:
    """Every law on one scenario.

    Attributes
    ----------
    scenario, description : str
    duration_s : float
        Simulated time per law [s].
    runs : list of LawRun
    overrides : dict
        Controller settings applied on top of each law's defaults.
    """

    scenario: str
    description: str
    duration_s: float
    runs: list[LawRun]
    overrides: dict[str, Any] = field(default_factory=dict)

    def run(self, law: str) -> LawRun:
        """The run of ``law`` (KeyError if it was not compared)."""
        for r in self.runs:
            if r.law == law:
                return r
        raise KeyError(law)

    def best_law(self, key: str = "peak_force_spread_N") -> str | None:
        """The law with the smallest ``key`` among the runs that ran and settled (or all that ran)."""
        ran = [r for r in self.runs if r.metrics is not None and r.metrics.get(key) is not None]
        settled = [r for r in ran if r.metrics is not None and r.metrics.get("settling_time_s") is not None]
        pool = settled or ran
        if not pool:
            return None
        return min(pool, key=lambda r: float(r.metrics[key] if r.metrics else math.inf)).law

    def ratio(self, law: str, baseline: str = "none", key: str = "peak_force_spread_N") -> float | None:
        """``key(baseline) / key(law)``: how many times smaller ``law`` makes it (None if unavailable)."""
        try:
            a, b = self.run(baseline).metrics, self.run(law).metrics
        except KeyError:
            return None
        if a is None or b is None or not a.get(key) or not b.get(key):
            return None
        return float(a[key]) / float(b[key])

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (no time series)."""
        return {
            "scenario": self.scenario,
            "description": self.description,
            "duration_s": self.duration_s,
            "overrides": dict(self.overrides),
            "best_law_peak_spread": self.best_law(),
            "ratio_none_over_paper_peak_spread": self.ratio("paper"),
            "laws": {r.law: {"metrics": r.metrics, "refused": r.refused, "notes": r.notes} for r in self.runs},
        }

    def markdown(self) -> str:
        """The metrics table (one row per law)."""
        header = ["law", *(label for _, label in METRIC_COLUMNS)]
        rows: list[list[Any]] = []
        for r in self.runs:
            if r.metrics is None:
                rows.append([r.law, r.refused or "refused", *["-"] * (len(METRIC_COLUMNS) - 1)])
            else:
                rows.append([r.law, *(r.metrics.get(key) for key, _ in METRIC_COLUMNS)])
        return markdown_table(header, rows)


def compare_laws(
    scenario: str | Path | Scenario,
    laws: Sequence[str] = LAW_NAMES,
    *,
    duration_s: float | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> Comparison:
    """Run every law of ``laws`` on ``scenario`` (see :func:`run_law`)."""
    setup = resolve_scenario(scenario)
    runs = [run_law(setup.scenario, law, duration_s=duration_s, overrides=overrides) for law in laws]
    return Comparison(
        scenario=setup.name,
        description=setup.scenario.description,
        duration_s=duration_s if duration_s is not None else setup.duration_s,
        runs=runs,
        overrides=dict(overrides or {}),
    )


# --------------------------------------------------------------------------- figures


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


CHANNEL_COLOURS = ("tab:blue", "tab:orange", "tab:green")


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
    n = len(comparisons)
    cols = 2 if n > 1 else 1
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(6.0 * cols, 2.8 * rows), squeeze=False)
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
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    handles, labels = axes[0][0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=9)
    fig.suptitle("Force spread max F - min F over the healthy channels, every scenario and law (floor 1e-3 N)")
    fig.tight_layout(rect=(0.0, 0.04, 1.0, 1.0))
    out = Path(path)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
