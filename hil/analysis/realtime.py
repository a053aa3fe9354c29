"""Section 1b of docs/results.md: the realtime rig against ``hil sim``, per law, measured side by side.

For every law the ``paper`` scenario runs

* offline, ``hil sim`` at the default command latency, with ideal feedback (the values as the plant
  has them) and with ``--wire`` (every feedback value quantised to its DBC resolution, every current
  to the command's: what the controller of the rig decodes; the lockstep rig equals it bit for bit);
* offline with ``--wire`` at every latency of the rig's measured range (1 to 9 substeps), since on the
  rig the latency varies from command to command;
* the same two ``--wire`` numbers with ``--fd``: the quantisation of the CAN FD frame layout, whose
  ``FbForcePositionFd`` carries the piston positions at 0.1 um where the classic ``FbPosition`` has 1 um;
* on the realtime rig, ``hil run`` over the in-process bus (a subprocess each, the way a user runs it),
  ``rounds`` times, the laws alternating within each round so that every law meets the same minutes of
  the shared host. Each run's load average and CPU steal are recorded beside its numbers. For the laws
  named in ``fd_laws`` each classic run is followed by one ``hil run --fd`` (both nodes on the CAN FD
  layout), so that the two layouts alternate too.

The peak force spread of a rig run comes from its truth CSV, the same metric as the simulation's
(:func:`hil.metrics.force_spread`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hil.analysis.compare import PAPER_FAMILY
from hil.analysis.tables import fmt, markdown_table
from hil.metrics import force_spread

SCENARIO = "paper"

RIG_LATENCY_RANGE_SUBSTEPS: tuple[int, ...] = tuple(range(1, 10))
"""The command latencies the realtime rig sees, in 100 us substeps (p50 200 us, p99 up to 900 us)."""

FLOOR_FRACTION = 0.15
"""Issue 13's floor: the rig's peak spread within 15 % of ``hil sim`` at the same latency."""

WIRE_SENSITIVE_FRACTION = 0.05
"""A law whose offline spread moves by more than this with the wire's resolution is named in the section."""

HEADING = "### 1b. The realtime rig against `hil sim` (commands applied on arrival)"


@dataclass(frozen=True)
class RigRun:
    """One realtime ``hil run`` and the host conditions it ran in.

    Attributes
    ----------
    law : str
    peak_spread_N : float
        Peak force spread over the run's truth rows [N].
    rows : int
        Truth rows written (ticks an overrun passed with the held command leave none).
    latency_p50_us, latency_p99_us : float
        Command latency the emulator measured (feedback sample -> applied at the plant) [us].
    held_ticks : int
        Periods passed with the held command after overruns.
    load_1min : float
        Load average at the start of the run.
    steal : float or None
        Share of CPU time stolen by the hypervisor during the run.
    """

    law: str
    peak_spread_N: float
    rows: int
    latency_p50_us: float
    latency_p99_us: float
    held_ticks: int
    load_1min: float
    steal: float | None
    fd: bool = False
    """The run's frame layout: the CAN FD one (``hil run --fd``), else classic."""


def _on_time(runs: Sequence[RigRun]) -> list[RigRun]:
    """The runs no host stall made hold a command over skipped periods (all runs if there is none)."""
    return [r for r in runs if r.held_ticks == 0] or list(runs)


@dataclass
class LawComparison:
    """One law: the offline numbers and the rig runs (classic layout; ``*_fd``: the CAN FD layout's)."""

    law: str
    sim_ideal_N: float
    sim_wire_N: float
    sim_wire_range_N: tuple[float, float]
    sim_ideal_range_N: tuple[float, float] = (math.nan, math.nan)
    rig: list[RigRun] = field(default_factory=list)
    sim_wire_fd_N: float = math.nan
    sim_wire_fd_range_N: tuple[float, float] = (math.nan, math.nan)
    rig_fd: list[RigRun] = field(default_factory=list)

    @property
    def on_time(self) -> list[RigRun]:
        """The classic runs no host stall made hold a command over skipped periods (all if there is none)."""
        return _on_time(self.rig)

    @property
    def on_time_fd(self) -> list[RigRun]:
        """The same of the CAN FD layout's runs."""
        return _on_time(self.rig_fd)

    @property
    def rig_median_N(self) -> float:
        """Median peak spread of the :attr:`on_time` runs [N] (NaN without runs)."""
        runs = self.on_time
        return statistics.median(r.peak_spread_N for r in runs) if runs else math.nan

    def deviation(self, reference_N: float) -> float:
        """``rig median / reference - 1``."""
        return self.rig_median_N / reference_N - 1.0

    def worst_deviation(self, reference_N: float) -> float:
        """The :attr:`on_time` run farthest from ``reference_N``, as ``run / reference - 1`` (NaN without runs)."""
        runs = self.on_time
        if not runs:
            return math.nan
        return max((r.peak_spread_N / reference_N - 1.0 for r in runs), key=abs)


def peak_spread_of_truth(path: Path) -> tuple[float, int]:
    """``(peak force spread [N], rows)`` of a run's truth (columns ``F1..F3``; the CSV, or the journal of a
    run that did not close it: ``plant_emulator.truth.read_truth``).

    Raises
    ------
    ValueError
        If the file has no rows or no force columns (``plant_emulator.truth.TruthFormatError``, a
        ``ValueError``, if it is no truth file).
    """
    from plant_emulator.truth import read_truth

    truth = read_truth(path)
    if "F1" not in truth or not len(truth["F1"]):
        raise ValueError(f"{path}: no truth rows with forces F1..F3")
    force = np.column_stack([truth[f"F{i}"] for i in (1, 2, 3)])
    return float(force_spread(force).max()), len(force)


def load_1min() -> float:
    """The host's 1-minute load average (NaN where unknown)."""
    try:
        return os.getloadavg()[0]
    except OSError:
        return math.nan


def run_rig(
    law: str, run_dir: Path, *, duration_s: float | None = None, fifo: int | None = None, fd: bool = False
) -> RigRun:
    """One realtime ``hil run`` of ``law`` on the in-process bus, no telemetry, no bus log
    (``fifo``: its ``--fifo`` SCHED_FIFO priority; ``fd``: ``--fd``, the CAN FD frame layout).

    Raises
    ------
    RuntimeError
        If the run fails (its output is in the message).
    """
    from hil.analysis.report import cpu_ticks, steal_share

    cmd = [sys.executable, "-m", "hil", "run", "--scenario", SCENARIO, "--law", law, "--rerun", "none"]
    cmd += ["--viewer", "no", "--log", "none", "--run-dir", str(run_dir)]
    if duration_s is not None:
        cmd += ["--duration", str(duration_s)]
    if fifo is not None:
        cmd += ["--fifo", str(fifo)]
    if fd:
        cmd.append("--fd")
    load, ticks0 = load_1min(), cpu_ticks()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    steal = steal_share(ticks0, cpu_ticks())
    if proc.returncode != 0:
        raise RuntimeError(
            f"hil run --law {law} failed ({proc.returncode}): {proc.stdout[-2000:]}{proc.stderr[-2000:]}"
        )
    peak, rows = peak_spread_of_truth(run_dir / "truth.csv")
    plant = json.loads((run_dir / "plant-summary.json").read_text())
    latency = plant.get("command_latency_us") or {}
    return RigRun(
        law,
        peak,
        rows,
        float(latency.get("p50", math.nan)),
        float(latency.get("p99", math.nan)),
        int(plant.get("held_ticks", 0)),
        load,
        steal,
        fd,
    )


def sim_peak_spread(law: str, latency_substeps: int, *, wire: bool, fd: bool = False) -> float:
    """``hil sim --scenario paper --law LAW --command-latency L [--wire [--fd]]``: its peak force spread [N].

    Raises
    ------
    ValueError
        If ``fd`` is asked without ``wire`` (the layout is the wire's).
    """
    from hil.sim import run_scenario
    from hil.wire.inprocess import WireImage

    if fd and not wire:
        raise ValueError("fd selects the wire's frame layout: it needs wire")
    filters: dict[str, Any] = {}
    if wire:
        image = WireImage(fd=fd)
        filters = {"measurement_filter": image.measurement, "command_filter": image.command}
    result, _ = run_scenario(SCENARIO, law, command_latency_substeps=latency_substeps, **filters)
    return float(result.metrics()["peak_force_spread_N"])


def compare_rig_and_sim(
    laws: Sequence[str],
    rounds: int,
    run_root: Path,
    *,
    default_latency_substeps: int,
    fifo: int | None = None,
    fd_laws: Sequence[str] = (),
    log: Callable[[str], None] = print,
) -> list[LawComparison]:
    """The offline numbers of every law (both layouts' ``--wire``), then ``rounds`` rounds of one realtime run
    per law, each law of ``fd_laws`` followed by its ``--fd`` run."""
    comps = []
    for law in laws:
        ranged = [sim_peak_spread(law, n, wire=True) for n in RIG_LATENCY_RANGE_SUBSTEPS]
        ideal = [sim_peak_spread(law, n, wire=False) for n in RIG_LATENCY_RANGE_SUBSTEPS]
        ranged_fd = [sim_peak_spread(law, n, wire=True, fd=True) for n in RIG_LATENCY_RANGE_SUBSTEPS]
        comps.append(
            LawComparison(
                law,
                sim_peak_spread(law, default_latency_substeps, wire=False),
                sim_peak_spread(law, default_latency_substeps, wire=True),
                (min(ranged), max(ranged)),
                (min(ideal), max(ideal)),
                sim_wire_fd_N=sim_peak_spread(law, default_latency_substeps, wire=True, fd=True),
                sim_wire_fd_range_N=(min(ranged_fd), max(ranged_fd)),
            )
        )
        c = comps[-1]
        log(f"{law}: hil sim {c.sim_ideal_N:.0f} N, --wire {c.sim_wire_N:.0f} N, --wire --fd {c.sim_wire_fd_N:.0f} N")
    for k in range(rounds):
        for comp in comps:
            for fd in (False, True) if comp.law in fd_laws else (False,):
                run = run_rig(comp.law, run_root / f"{comp.law}-{'fd-' if fd else ''}{k}", fifo=fifo, fd=fd)
                (comp.rig_fd if fd else comp.rig).append(run)
                layout = "--fd" if fd else "classic"
                log(f"round {k}: {comp.law} {layout}: rig {run.peak_spread_N:.0f} N, load {run.load_1min:.2f}")
    return comps


def _pct(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{x * 100:+.1f} %"


def section_markdown(
    comps: Sequence[LawComparison],
    *,
    command: str,
    date: str,
    cpu_model: str,
    cores: int | None,
    latency_us: float,
    rig_flags: str = "",
) -> str:
    """The 1b subsection: how it was made, the table, the floor stated against both simulations, the finding,
    then (when the comparisons have them) the CAN FD layout's numbers (:func:`layout_markdown`)."""
    runs = [r for c in comps for r in (*c.rig, *c.rig_fd)]
    loads = [r.load_1min for r in runs if math.isfinite(r.load_1min)]
    steals = [r.steal for r in runs if r.steal is not None]
    load_text = f"{min(loads):.2f}-{max(loads):.2f}" if loads else "unknown"
    steal_text = f"{min(steals) * 100:.1f}-{max(steals) * 100:.1f} %" if steals else "unknown"
    n_rounds = max((len(c.rig) for c in comps), default=0)
    lines = [
        " ".join(
            [
                f"Generated by `{command}` on {date}: for each law `hil sim --scenario paper --law LAW` at the",
                f"default command latency ({latency_us:g} us), with ideal feedback and with `--wire` (each feedback",
                "value quantised to its DBC resolution, as the rig's controller decodes it; the lockstep rig equals",
                "this bit for bit), `--wire` at every latency of the rig's range (100-900 us), and",
                f"{n_rounds} realtime runs `hil run --scenario paper --law LAW --rerun none{rig_flags}` (both nodes",
                "in one process over the in-process bus, 0.5 s, the emulator applying every command at the plant",
                "substep after its arrival), the laws alternating within each round. Peak force spread from the",
                "run's truth CSV, the same metric as the sim's. Same scenario, seed, prefilter (20 ms) and gains.",
                f"{cpu_model}, {cores} cores shared with other jobs, load average {load_text} at the runs' starts,",
                f"CPU steal {steal_text} during them. A run in which a host stall made the nodes pass periods with",
                "the held command is counted in the last columns and left out of the median (unless every run of",
                "the law had one).\n",
            ]
        ),
    ]
    header = [
        "law",
        "rig on time: median [min-max] (N)",
        "`hil sim` (N)",
        "`hil sim`, 100-900 us (N)",
        "`hil sim --wire` (N)",
        "`--wire`, 100-900 us (N)",
        "rig vs sim",
        "rig vs `--wire`",
        "ratio vs `none`: rig / sim",
        "worst run vs `--wire`",
        "latency p50 / p99 (us)",
        "runs on time / runs",
        "held periods (largest spread, N)",
    ]
    by_law = {c.law: c for c in comps}
    base = by_law.get("none")
    rows = []
    for c in comps:
        on_time = c.on_time
        peaks = [r.peak_spread_N for r in on_time]
        rig = f"{c.rig_median_N:.0f} [{min(peaks):.0f}-{max(peaks):.0f}]" if peaks else "-"
        p50 = statistics.median(r.latency_p50_us for r in on_time) if on_time else math.nan
        p99 = max(r.latency_p99_us for r in on_time) if on_time else math.nan
        stalled = [r for r in c.rig if r.held_ticks]
        held = f"{sum(r.held_ticks for r in stalled)} ({max(r.peak_spread_N for r in stalled):.0f})" if stalled else "0"
        rows.append(
            [
                f"`{c.law}`",
                rig,
                f"{c.sim_ideal_N:.0f}",
                f"{c.sim_ideal_range_N[0]:.0f}-{c.sim_ideal_range_N[1]:.0f}",
                f"{c.sim_wire_N:.0f}",
                f"{c.sim_wire_range_N[0]:.0f}-{c.sim_wire_range_N[1]:.0f}",
                _pct(c.deviation(c.sim_ideal_N)),
                _pct(c.deviation(c.sim_wire_N)),
                "-"
                if base is None
                else f"{fmt(base.rig_median_N / c.rig_median_N, 3)} / {fmt(base.sim_ideal_N / c.sim_ideal_N, 3)}",
                _pct(c.worst_deviation(c.sim_wire_N)),
                f"{fmt(p50, 3)} / {fmt(p99, 3)}",
                f"{sum(1 for r in c.rig if not r.held_ticks)} / {len(c.rig)}",
                held,
            ]
        )
    lines.append(markdown_table(header, rows))
    for label, key in (("`hil sim`", "sim_ideal_N"), ("`hil sim --wire`", "sim_wire_N")):
        out = [c.law for c in comps if c.rig and abs(c.deviation(getattr(c, key))) > FLOOR_FRACTION]
        verdict = (
            "every law's rig median within 15 %" if not out else "outside 15 %: " + ", ".join(f"`{x}`" for x in out)
        )
        lines.append(f"* Against {label}: {verdict}.")
    if base is not None and len(comps) > 1:
        others = [c for c in comps if c.law != "none" and c.rig]
        best = min(others, key=lambda c: c.rig_median_N, default=None)
        family = [c for c in others if c.law in PAPER_FAMILY]
        best_family = min(family, key=lambda c: c.rig_median_N, default=None)
        if best is not None:
            lines.append(
                f"* Realtime rig, ratio of the peak spread against `none`: best law `{best.law}` "
                f"{fmt(base.rig_median_N / best.rig_median_N, 3)}x"
                + (
                    f", best of the paper's family `{best_family.law}` "
                    f"{fmt(base.rig_median_N / best_family.rig_median_N, 3)}x."
                    if best_family is not None
                    else "."
                )
            )
    wire_bound = [
        f"`{c.law}` ({_pct(c.sim_wire_N / c.sim_ideal_N - 1.0)})"
        for c in comps
        if abs(c.sim_wire_N / c.sim_ideal_N - 1.0) > WIRE_SENSITIVE_FRACTION
    ]
    res = wire_resolutions()
    diag = by_law.get("paper-diag")
    latency_text = (
        f" The latency itself is not the cause: with ideal feedback `paper-diag` stays within "
        f"{diag.sim_ideal_range_N[0]:.0f}-{diag.sim_ideal_range_N[1]:.0f} N over the rig's whole latency range "
        "(docs/controller.md, section 5c, has every hypothesis measured)."
        if diag is not None and math.isfinite(diag.sim_ideal_range_N[0])
        else ""
    )
    lines.append(
        "* Laws whose offline spread moves by more than 5 % when the feedback has the wire's resolution: "
        + (", ".join(wire_bound) if wire_bound else "none")
        + f". The piston positions travel at {res['position_m'] * 1e6:g} um resolution (`FbPosition`), which is "
        f"{res['position_m'] * res['stiffness_N_m']:.0f} N of attachment force at the rig's "
        f"{res['stiffness_N_m']:.3g} N/m stiffness, while the spreads the laws reach are a few hundred N: a law "
        "that synchronises the measured positions (`paper-diag`) is fed the quantisation, and its peak then depends "
        "on which side of a step each sample falls (the `--wire` range over the latencies). The laws that "
        f"synchronise the deflection or the force see it through the force signal ({res['force_N']:g} N, "
        f"{res['force_N'] / res['stiffness_N_m'] * 1e6:.2g} um) and do not move." + latency_text + "\n"
    )
    if any(math.isfinite(c.sim_wire_fd_N) for c in comps):
        lines.append(layout_markdown(comps, latency_us=latency_us, rig_flags=rig_flags))
    return "\n".join(lines)


STATE_NAMES = ("theta", "theta_dot", "x", "x_dot", "p", "spool")
"""The states of model (7), in the order of ``ControllerSettings.k_per_state``."""


def law_gains(law: str) -> str:
    """The settings in which ``law``'s defaults differ from those of ``none`` (its own gains), as text."""
    from hil.control.registry import settings_for_law

    base, own = settings_for_law("none"), settings_for_law(law)
    parts = []
    for name in ("k_s", "k_deflection"):
        if getattr(own, name) != getattr(base, name):
            parts.append(f"{name} = {getattr(own, name):g}")
    if own.k_per_state != base.k_per_state:
        parts += [f"k_{s} = {k:g}" for s, k in zip(STATE_NAMES, own.k_per_state, strict=True) if k]
    return ", ".join(parts) or "defaults"


def law_prefilter(law: str) -> str:
    """The time constant of ``law``'s reference prefilter (its reference model), as text."""
    from hil.control.registry import settings_for_law

    return f"{settings_for_law(law).reference_tau_s * 1e3:g} ms"


def _rig_cells(runs: Sequence[RigRun]) -> list[str]:
    on_time = _on_time(runs)
    if not on_time:
        return ["-", "-", "-"]
    peaks = [r.peak_spread_N for r in on_time]
    p50 = statistics.median(r.latency_p50_us for r in on_time)
    p99 = max(r.latency_p99_us for r in on_time)
    return [
        f"{statistics.median(peaks):.0f} [{min(peaks):.0f}-{max(peaks):.0f}]",
        f"{sum(1 for r in runs if not r.held_ticks)} / {len(runs)}",
        f"{fmt(p50, 3)} / {fmt(p99, 3)}",
    ]


def layout_markdown(comps: Sequence[LawComparison], *, latency_us: float, rig_flags: str = "") -> str:
    """The CAN FD layout against the classic one: ``hil sim --wire [--fd]`` for every law, and the realtime
    runs of the laws that ran both layouts (``hil run [--fd]``, alternating), one row per law and layout."""
    res, res_fd = wire_resolutions(), wire_resolutions(fd=True)
    with_fd_runs = [c.law for c in comps if c.rig_fd]
    runs = [r for c in comps if c.rig_fd for r in (*c.rig, *c.rig_fd)]
    loads = [r.load_1min for r in runs if math.isfinite(r.load_1min)]
    steals = [r.steal for r in runs if r.steal is not None]
    conditions = (
        f" Their runs: load average {min(loads):.2f}-{max(loads):.2f}, CPU steal "
        + (f"{min(steals) * 100:.1f}-{max(steals) * 100:.1f} %." if steals else "unknown.")
        if loads
        else ""
    )
    lines = [
        " ".join(
            [
                "**The CAN FD layout (`--fd`).** Its `FbForcePositionFd` carries the piston positions at",
                f"{res_fd['position_m'] * 1e6:g} um (`FbPosition`: {res['position_m'] * 1e6:g} um), in the same 16",
                "bytes. `hil sim --wire --fd` quantises as that layout (the lockstep rig over FD frames equals it",
                "bit for bit); the realtime runs `hil run --scenario paper --law LAW --rerun none" + rig_flags,
                "[--fd]` alternate the two layouts within each round"
                + (" (laws " + ", ".join(f"`{x}`" for x in with_fd_runs) + ")." if with_fd_runs else "."),
                "Gains: each law's defaults, its own entries named; prefilter: its reference model; latency:",
                f"the sims' default ({latency_us:g} us) and the rig's range, the rig's as measured."
                + conditions
                + "\n",
            ]
        )
    ]
    header = [
        "law",
        "gains",
        "prefilter",
        "layout",
        f"`hil sim --wire`, {latency_us:g} us (N)",
        "`--wire`, 100-900 us (N)",
        "rig on time: median [min-max] (N)",
        "rig runs on time / runs",
        "rig latency p50 / p99 (us)",
    ]
    rows = []
    for c in comps:
        gains, prefilter = law_gains(c.law), law_prefilter(c.law)
        for layout, wire_N, wire_range, rig in (
            ("classic", c.sim_wire_N, c.sim_wire_range_N, c.rig if c.rig_fd else []),
            ("CAN FD", c.sim_wire_fd_N, c.sim_wire_fd_range_N, c.rig_fd),
        ):
            rows.append(
                [
                    f"`{c.law}`",
                    gains,
                    prefilter,
                    layout,
                    f"{wire_N:.0f}",
                    f"{wire_range[0]:.0f}-{wire_range[1]:.0f}",
                    *_rig_cells(rig),
                ]
            )
    lines.append(markdown_table(header, rows))
    moved = [
        f"`{c.law}` {c.sim_wire_N:.0f} -> {c.sim_wire_fd_N:.0f} N ({_pct(c.sim_wire_fd_N / c.sim_wire_N - 1.0)}), "
        f"range {c.sim_wire_range_N[0]:.0f}-{c.sim_wire_range_N[1]:.0f} -> "
        f"{c.sim_wire_fd_range_N[0]:.0f}-{c.sim_wire_fd_range_N[1]:.0f} N"
        for c in comps
        if math.isfinite(c.sim_wire_fd_N) and abs(c.sim_wire_fd_N / c.sim_wire_N - 1.0) > WIRE_SENSITIVE_FRACTION
    ]
    lines.append(
        "* Laws whose `--wire` spread moves by more than 5 % with the FD layout's positions: "
        + ("; ".join(moved) if moved else "none")
        + "."
    )
    for c in comps:
        if c.rig_fd and c.rig:
            classic, fd = _on_time(c.rig), _on_time(c.rig_fd)
            m_classic = statistics.median(r.peak_spread_N for r in classic)
            m_fd = statistics.median(r.peak_spread_N for r in fd)
            lines.append(
                f"* Realtime rig, `{c.law}`: median {m_classic:.0f} N classic, {m_fd:.0f} N over CAN FD "
                f"({_pct(m_fd / m_classic - 1.0)}); against `hil sim` ({c.sim_ideal_N:.0f} N) "
                f"{_pct(m_classic / c.sim_ideal_N - 1.0)} and {_pct(m_fd / c.sim_ideal_N - 1.0)}."
            )
    return "\n".join(lines) + "\n"


def wire_resolutions(*, fd: bool = False) -> dict[str, float]:
    """The DBC's resolution of the position and force feedback in one frame layout (``fd``: the CAN FD one)
    and the paper rig's attachment stiffness (SI)."""
    from hil.params import RigParameters
    from hil.wire.codec import FrameCodec
    from hil.wire.schedule import layout_carrier

    codec = FrameCodec()
    return {
        "position_m": codec.spec(layout_carrier(codec, "Position1", fd=fd)).signal("Position1").resolution,
        "force_N": codec.spec(layout_carrier(codec, "Force1", fd=fd)).signal("Force1").resolution,
        "stiffness_N_m": RigParameters.paper().channels[0].stiffness,
    }


def replace_subsection(markdown: str, heading: str, body: str) -> str:
    """``markdown`` with the subsection under ``heading`` (a ``### `` line) replaced by ``body``, up to the next
    ``## `` or ``### `` heading.

    Raises
    ------
    ValueError
        If ``heading`` is not a line of ``markdown``.
    """
    lines = markdown.split("\n")
    try:
        start = lines.index(heading)
    except ValueError:
        raise ValueError(f"no line {heading!r} in the report") from None
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith(("## ", "### "))), len(lines))
    return "\n".join([*lines[: start + 1], "", body.rstrip("\n"), "", *lines[end:]])


def comparisons_to_json(comps: Sequence[LawComparison]) -> list[dict[str, Any]]:
    """The ``laws`` list of ``realtime-vs-sim.json`` (read back by :func:`comparisons_from_json`)."""
    return [
        {
            "law": c.law,
            "sim_ideal_N": c.sim_ideal_N,
            "sim_wire_N": c.sim_wire_N,
            "sim_wire_range_N": list(c.sim_wire_range_N),
            "sim_ideal_range_N": list(c.sim_ideal_range_N),
            "rig": [dataclasses.asdict(r) for r in c.rig],
            "sim_wire_fd_N": c.sim_wire_fd_N,
            "sim_wire_fd_range_N": list(c.sim_wire_fd_range_N),
            "rig_fd": [dataclasses.asdict(r) for r in c.rig_fd],
        }
        for c in comps
    ]


def _rig_run_from_json(r: dict[str, Any]) -> RigRun:
    return RigRun(
        str(r["law"]),
        float(r["peak_spread_N"]),
        int(r["rows"]),
        float(r["latency_p50_us"]),
        float(r["latency_p99_us"]),
        int(r["held_ticks"]),
        math.nan if r["load_1min"] is None else float(r["load_1min"]),
        None if r["steal"] is None else float(r["steal"]),
        bool(r.get("fd", False)),
    )


def comparisons_from_json(data: dict[str, Any]) -> list[LawComparison]:
    """The comparisons a run wrote to ``realtime-vs-sim.json`` (to re-render the section without rerunning).

    Raises
    ------
    KeyError, TypeError, ValueError
        If ``data`` is not such a file's content.
    """
    comps = []
    for entry in data["laws"]:
        wire_lo, wire_hi = entry["sim_wire_range_N"]
        ideal_lo, ideal_hi = entry.get("sim_ideal_range_N") or (math.nan, math.nan)
        fd_lo, fd_hi = entry.get("sim_wire_fd_range_N") or (math.nan, math.nan)  # a file of before --fd
        fd_N = entry.get("sim_wire_fd_N")
        comps.append(
            LawComparison(
                str(entry["law"]),
                float(entry["sim_ideal_N"]),
                float(entry["sim_wire_N"]),
                (float(wire_lo), float(wire_hi)),
                (float(ideal_lo), float(ideal_hi)),
                [_rig_run_from_json(r) for r in entry["rig"]],
                math.nan if fd_N is None else float(fd_N),
                (math.nan if fd_lo is None else float(fd_lo), math.nan if fd_hi is None else float(fd_hi)),
                [_rig_run_from_json(r) for r in entry.get("rig_fd", [])],
            )
        )
    return comps


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m hil.analysis.realtime [--rounds N] [--out PATH]``: measure, rewrite section 1b alone."""
    import argparse
    import datetime as _dt

    from hil.analysis.report import machine_info
    from hil.analysis.tables import write_json
    from hil.control.registry import LAW_NAMES
    from plant_emulator.latency import DEFAULT_SUBSTEP_S, default_latency_substeps

    parser = argparse.ArgumentParser(prog="python -m hil.analysis.realtime", description=main.__doc__)
    parser.add_argument("--rounds", type=int, default=3, help="realtime runs per law (default 3)")
    parser.add_argument("--laws", default=",".join(LAW_NAMES), help="comma-separated laws (default: all)")
    parser.add_argument("--out", type=Path, default=Path("docs/results.md"), help="report to rewrite")
    parser.add_argument("--fifo", type=int, default=None, metavar="PRIO", help="hil run --fifo PRIO (needs root)")
    parser.add_argument(
        "--fd-laws",
        default="paper-diag",
        help="comma-separated laws whose classic rig runs each alternate with a `hil run --fd` run "
        "(default: paper-diag; empty: none)",
    )
    parser.add_argument("--run-root", type=Path, default=Path("runs/realtime-vs-sim"), help="the runs' logs")
    parser.add_argument("--data-dir", type=Path, default=Path("runs/results"), help="raw JSON")
    parser.add_argument(
        "--from-json", action="store_true", help="re-render the section from DATA_DIR/realtime-vs-sim.json, no runs"
    )
    args = parser.parse_args(argv)
    if args.rounds < 1:
        parser.error("--rounds must be >= 1")
    laws = [law for law in args.laws.split(",") if law]
    fd_laws = [law for law in args.fd_laws.split(",") if law]
    unknown = [law for law in (*laws, *fd_laws) if law not in LAW_NAMES]
    if unknown:
        parser.error(f"unknown laws {unknown}; known: {', '.join(LAW_NAMES)}")
    default_substeps = default_latency_substeps()
    rig_flags = "" if args.fifo is None else f" --fifo {args.fifo}"
    json_path = args.data_dir / "realtime-vs-sim.json"
    if args.from_json:
        try:
            data = json.loads(json_path.read_text())
            comps = comparisons_from_json(data)
            info, started = dict(data["machine"]), str(data["date"])
        except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            parser.error(f"--from-json: cannot read {json_path}: {exc!r}")
        command = str(data.get("command") or f"python -m hil.analysis.realtime --rounds {args.rounds}{rig_flags}")
    else:
        info = machine_info()
        started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
        comps = compare_rig_and_sim(
            laws,
            args.rounds,
            args.run_root,
            default_latency_substeps=default_substeps,
            fifo=args.fifo,
            fd_laws=fd_laws,
        )
        fd_flag = f" --fd-laws {','.join(fd_laws)}" if fd_laws else " --fd-laws ''"
        command = f"python -m hil.analysis.realtime --rounds {args.rounds}{rig_flags}{fd_flag}"
        args.data_dir.mkdir(parents=True, exist_ok=True)
        write_json(
            json_path,
            {
                "date": started,
                "generated": _dt.datetime.now(_dt.UTC).isoformat(),
                "command": command,
                "machine": info,
                "laws": comparisons_to_json(comps),
            },
        )
    body = section_markdown(
        comps,
        command=command,
        date=started,
        cpu_model=str(info["cpu_model"]),
        cores=info["cores"],
        latency_us=default_substeps * DEFAULT_SUBSTEP_S * 1e6,
        rig_flags=rig_flags,
    )
    args.out.write_text(replace_subsection(args.out.read_text(), HEADING, body))
    print(body)
    print(f"rewrote section 1b of {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
