"""Sensitivity sweeps of one controller setting (``k_s``, diagonal ``k``, ``k_deflection``, ``h``, ``phi``).

The paper's eq. (12) predicts smaller channel differences for a larger synchronisation
coefficient ``k``.  :func:`sweep` runs one scenario and law for every value of one
setting (all other settings at the law's defaults plus ``base``) and records the
metrics, or the coupled check's refusal: refused designs are kept in the result and
the tables, never dropped.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.analysis.compare import _panel_grid, _pyplot, design_for, run_law
from hil.analysis.tables import markdown_table
from hil.control.design import DesignError
from hil.control.settings import SettingsError
from hil.sim import resolve_scenario


@dataclass(frozen=True)
class SweepSpec:
    """One sweep: setting ``key`` over ``values`` with ``base`` settings held."""

    key: str
    values: tuple[float, ...]
    base: Mapping[str, Any] = field(default_factory=dict)
    law: str = "paper"
    label: str = ""
    tag: str = ""
    """Distinguishes two sweeps of the same key (default: the key)."""

    @property
    def name(self) -> str:
        """``tag`` or ``key``."""
        return self.tag or self.key


DIAGONAL_KEY = "k_per_state[x]"
"""Sweep key of the paper's diagonal ``k`` read per state: the value goes on the piston position ``x``."""

DEFAULT_SWEEPS: tuple[SweepSpec, ...] = (
    SweepSpec(
        "k_s",
        (0.0, 1.0, 3.0, 10.0, 30.0, 100.0),
        {},
        law="paper",
        label="the paper's law as written: scalar k_s on all states, boundary layer 0.01",
    ),
    SweepSpec(
        "k_s",
        (0.0, 1.0, 3.0, 10.0, 30.0, 100.0),
        {"boundary_layer": 0.0},
        law="paper",
        label="the paper's law as written: scalar k_s on all states, pure sign (boundary layer 0)",
        tag="k_s_sign",
    ),
    SweepSpec(
        DIAGONAL_KEY,
        (0.0, 100.0, 250.0, 400.0, 500.0, 525.0, 550.0, 600.0, 750.0),
        {},
        law="paper-diag",
        label="the paper's diagonal k per state: k = diag(0, 0, k_x, 0, 0, 0), the search for paper-diag",
    ),
    SweepSpec(
        "k_deflection",
        (0.0, 100.0, 250.0, 400.0, 500.0, 600.0, 750.0, 1000.0),
        {},
        law="deflection",
        label="ours: k on the attachment deflection x - r theta, k_s = 0",
    ),
    SweepSpec(
        "h",
        (0.0, 0.002, 0.005, 0.01, 0.02, 0.05),
        {},
        law="deflection",
        label="switching gain h [A], boundary layer 0.01, k_deflection 475",
    ),
    SweepSpec(
        "boundary_layer",
        (0.0, 0.003, 0.01, 0.03, 0.1),
        {},
        law="deflection",
        label="boundary layer phi (0 = pure sign), h = 0.005 A, k_deflection 475",
    ),
)
"""The sweeps of the results report (paper scenario), each on the law whose gain it is."""

QUICK_SWEEPS: tuple[SweepSpec, ...] = (
    dataclasses.replace(DEFAULT_SWEEPS[0], values=(0.0, 10.0, 100.0)),
    dataclasses.replace(DEFAULT_SWEEPS[1], values=(0.0, 10.0, 100.0)),
    dataclasses.replace(DEFAULT_SWEEPS[2], values=(0.0, 525.0, 750.0)),
    dataclasses.replace(DEFAULT_SWEEPS[3], values=(0.0, 250.0, 500.0, 1000.0)),
    dataclasses.replace(DEFAULT_SWEEPS[4], values=(0.0, 0.005, 0.02)),
    dataclasses.replace(DEFAULT_SWEEPS[5], values=(0.0, 0.01, 0.1)),
)
"""Fewer points, for ``--quick``."""


def sweep_overrides(spec: SweepSpec, value: float) -> dict[str, Any]:
    """The settings of one sweep point: ``base`` plus the swept value (a diagonal entry for :data:`DIAGONAL_KEY`)."""
    if spec.key == DIAGONAL_KEY:
        return {**spec.base, "k_per_state": (0.0, 0.0, float(value), 0.0, 0.0, 0.0)}
    return {**spec.base, spec.key: value}


@dataclass
class SweepPoint:
    """One value of the swept setting.

    Attributes
    ----------
    value : float
    metrics : dict or None
        Run metrics; None when refused.
    refused : str or None
        The coupled check's (or the run's) reason.
    slowest_pole_rad_s : float or None
        Slowest pole ``log|z| / T`` over the coupled checks [1/s] (None when refused).
    """

    value: float
    metrics: dict[str, Any] | None
    refused: str | None = None
    slowest_pole_rad_s: float | None = None


@dataclass
class SweepResult:
    """A whole sweep."""

    spec: SweepSpec
    scenario: str
    duration_s: float
    points: list[SweepPoint]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {
            "key": self.spec.key,
            "name": self.spec.name,
            "law": self.spec.law,
            "label": self.spec.label,
            "base": dict(self.spec.base),
            "scenario": self.scenario,
            "duration_s": self.duration_s,
            "points": [dataclasses.asdict(p) for p in self.points],
        }

    def markdown(self) -> str:
        """One row per value: spreads, settling, chattering, design margin or the refusal."""
        header = [
            self.spec.key,
            "peak spread (N)",
            "RMS spread (N)",
            "final spread (N)",
            "settling (s)",
            "di sign changes (1/s)",
            "slowest coupled pole (1/s)",
            "design",
        ]
        rows: list[list[Any]] = []
        for p in self.points:
            if p.metrics is None:
                rows.append([p.value, "-", "-", "-", "-", "-", "-", f"refused: {p.refused}"])
            else:
                m = p.metrics
                rows.append(
                    [
                        p.value,
                        m["peak_force_spread_N"],
                        m["rms_force_spread_N"],
                        m["final_force_spread_N"],
                        m["settling_time_s"],
                        m["di_sign_changes_per_s"],
                        p.slowest_pole_rad_s,
                        "accepted",
                    ]
                )
        return markdown_table(header, rows)


def sweep(scenario: str | Path | Any, spec: SweepSpec, *, duration_s: float | None = None) -> SweepResult:
    """Run ``spec.law`` on ``scenario`` for every value of ``spec.key``."""
    setup = resolve_scenario(scenario)
    points: list[SweepPoint] = []
    for value in spec.values:
        overrides = sweep_overrides(spec, value)
        try:
            design = design_for(setup, spec.law, overrides)
        except (DesignError, SettingsError) as exc:
            points.append(SweepPoint(float(value), None, refused=str(exc)))
            continue
        run = run_law(setup.scenario, spec.law, duration_s=duration_s, overrides=overrides)
        slowest = max((c.slowest_rad_s for c in design.coupled), default=math.nan)
        points.append(SweepPoint(float(value), run.metrics, refused=run.refused, slowest_pole_rad_s=float(slowest)))
    return SweepResult(spec, setup.name, duration_s if duration_s is not None else setup.duration_s, points)


def run_sweeps(
    scenario: str | Path | Any = "paper",
    specs: Sequence[SweepSpec] = DEFAULT_SWEEPS,
    *,
    duration_s: float | None = None,
) -> list[SweepResult]:
    """Every sweep of ``specs``."""
    return [sweep(scenario, s, duration_s=duration_s) for s in specs]


def plot_sweeps(results: Sequence[SweepResult], path: str | Path) -> Path:
    """One panel per sweep: peak and final force spread against the value; refused values as red crosses."""
    plt = _pyplot()
    fig, axes = _panel_grid(plt, len(results), 3.6)
    for ax, res in zip(axes.flat, results, strict=False):
        ok = [p for p in res.points if p.metrics is not None]
        bad = [p for p in res.points if p.metrics is None]
        xs = [p.value for p in ok]
        symlog = any(v == 0.0 for v in res.spec.values) and max(res.spec.values) > 0
        ax.plot(xs, [p.metrics["peak_force_spread_N"] for p in ok if p.metrics], "o-", label="peak spread")
        ax.plot(
            xs, [max(p.metrics["final_force_spread_N"], 1e-6) for p in ok if p.metrics], "s--", label="final spread"
        )
        ax.set_yscale("log")
        if bad:
            top = max((p.metrics["peak_force_spread_N"] for p in ok if p.metrics), default=1e3)
            ax.plot(
                [p.value for p in bad], [top * 1.5] * len(bad), "rx", ms=10, mew=2, label="refused by coupled check"
            )
        if symlog:
            positive = [v for v in res.spec.values if v > 0]
            ax.set_xscale("symlog", linthresh=min(positive))
            ax.set_xlim(-0.2 * min(positive), 1.3 * max(positive))
        ax.set_xlabel(res.spec.key)
        ax.set_ylabel("force spread (N)")
        ax.set_title(res.spec.label or res.spec.key, fontsize=8)
        ax.grid(True, alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.suptitle(
        f"Sensitivity, law {results[0].spec.law if results else ''}, scenario {results[0].scenario if results else ''}"
    )
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
