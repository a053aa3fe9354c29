"""Generate ``docs/results.md``: comparison, sensitivity, Monte Carlo and benchmarks, all measured now.

:func:`generate` runs everything (``hil bench loop``, ``hil bench codec``,
``hil bench plant`` as subprocesses writing JSON; the comparison, the sweeps and the
Monte Carlo in process), stores the raw numbers as JSON in ``data_dir`` and the
figures in ``img_dir``, and writes the markdown.  Every number in the report comes
from those runs; the prose around them is fixed text or computed from them.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import re
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.analysis import compare as _compare
from hil.analysis import montecarlo as _mc
from hil.analysis import sensitivity as _sens
from hil.analysis.tables import fmt, markdown_table, write_json
from hil.control.registry import LAW_NAMES

VCAN_JSON = Path("runs/vcan-bench.json")
"""Where a vcan0 round-trip measurement is read from (schema in :func:`vcan_section`)."""

LIBRARY_SCENARIOS: tuple[str, ...] = (
    "paper",
    "sensor_bias",
    "valve_null_bias",
    "sine",
    "chirp",
    "aero_load",
    "tolerances",
    "valve_jam",
    "pressure_loss",
    "silent_channel",
)
"""Scenarios of the library table (``demo`` is the 8 s live demo, left out)."""

QUICK_SCENARIOS: tuple[str, ...] = ("paper", "sensor_bias", "valve_null_bias", "silent_channel")


@dataclass(frozen=True)
class ReportConfig:
    """What :func:`generate` runs.

    Attributes
    ----------
    quick : bool
        Fewer sweep points, scenarios, rigs and shorter benchmarks.
    out : Path
        The markdown file.
    img_dir : Path
        Figures (PNG), referenced relative to ``out``.
    data_dir : Path
        Raw JSON of every part.
    mc_rigs : int
        Monte Carlo rigs per law.
    loop_seconds : float
        ``hil bench loop --duration``.
    benchmarks : bool
        Run the three benchmark subprocesses.
    """

    quick: bool = False
    out: Path = Path("docs/results.md")
    img_dir: Path = Path("docs/img")
    data_dir: Path = Path("runs/results")
    mc_rigs: int = 100
    loop_seconds: float = 10.0
    benchmarks: bool = True


# --------------------------------------------------------------------------- machine


def machine_info() -> dict[str, Any]:
    """CPU model (``/proc/cpuinfo``), cores, Python, numpy, scipy, matplotlib versions, load average."""
    import matplotlib
    import numpy
    import scipy

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu_model": cpu,
        "cores": os.cpu_count(),
        "system": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "matplotlib": matplotlib.__version__,
        "load_average": list(os.getloadavg()),
    }


# --------------------------------------------------------------------------- benchmarks


def run_bench(args: Sequence[str], json_path: Path, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Run ``python -m hil bench ARGS`` (it writes ``json_path``); return the JSON, or the failure."""
    cmd = [sys.executable, "-m", "hil", "bench", *args]
    log("  $ " + " ".join(["hil", "bench", *args]))
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0 or not json_path.exists():
        return {"error": f"exit {proc.returncode}: {proc.stderr.strip()[-400:]}", "command": " ".join(args)}
    data: dict[str, Any] = json.loads(json_path.read_text())
    data["_wall_s"] = wall
    data["_stdout"] = proc.stdout
    return data


def run_benchmarks(config: ReportConfig, log: Callable[[str], None] = print) -> dict[str, dict[str, Any]]:
    """The three ``hil bench`` commands (shorter settings in quick mode)."""
    d = config.data_dir
    loop_s = min(config.loop_seconds, 3.0) if config.quick else config.loop_seconds
    plant_extra = ["--rigs", "200", "--repeats", "2", "--seconds", "0.2"] if config.quick else []
    return {
        "loop": run_bench(
            ["loop", "--duration", f"{loop_s:g}", "--json", str(d / "bench-loop.json")], d / "bench-loop.json", log
        ),
        "codec": run_bench(["codec", "--json", str(d / "bench-codec.json")], d / "bench-codec.json", log),
        "plant": run_bench(
            ["plant", "--", "--json", str(d / "bench-plant.json"), *plant_extra], d / "bench-plant.json", log
        ),
    }


def flatten(data: Any, prefix: str = "", skip: Sequence[str] = ()) -> list[tuple[str, Any]]:
    """``[(dotted.key, scalar)]`` of a JSON tree; lists of scalars longer than 4 and ``skip`` keys are left out."""
    rows: list[tuple[str, Any]] = []
    if isinstance(data, dict):
        for k, v in data.items():
            if k in skip or str(k).startswith("_"):
                continue
            rows += flatten(v, f"{prefix}.{k}" if prefix else str(k), skip)
    elif isinstance(data, list):
        if all(not isinstance(v, (dict, list)) for v in data):
            if len(data) <= 4:
                rows.append((prefix, ", ".join(fmt(float(v)) if isinstance(v, (int, float)) else str(v) for v in data)))
        else:
            for i, v in enumerate(data):
                rows += flatten(v, f"{prefix}[{i}]", skip)
    else:
        rows.append((prefix, data))
    return rows


def bench_section(benches: dict[str, dict[str, Any]]) -> str:
    """Markdown of the benchmark JSON (every numeric field, as measured)."""
    parts = []
    titles = {
        "loop": "`hil bench loop`: 1 kHz controller against the emulator over the in-process bus",
        "codec": "`hil bench codec`: encode / decode cost per frame (E2E included)",
        "plant": "`hil bench plant`: plant real-time factor, batch throughput, speed against solve_ivp",
    }
    for name, data in benches.items():
        parts.append(f"### {titles.get(name, name)}\n")
        if "error" in data:
            parts.append(f"Not measured: the command failed ({data['error']}).\n")
            continue
        if "_wall_s" in data:
            load = data.get("machine", {}).get("load_avg") if isinstance(data.get("machine"), dict) else None
            where = (
                f" (1/5/15-min load average recorded by the benchmark: {', '.join(f'{v:.2f}' for v in load)})"
                if load
                else ""
            )
            parts.append(f"Wall time of the command: {data['_wall_s']:.1f} s{where}.\n")
        rows = flatten(data, skip=("machine", "rss_mb", "hygiene"))
        parts.append(markdown_table(["quantity", "value"], rows))
    return "\n".join(parts)


def vcan_section(path: Path = VCAN_JSON) -> str:
    """vcan0 round trip from ``path`` (``{"round_trip_us": {"p50", "p99", "max"}, "kernel": ...}``) if present."""
    if not path.exists():
        return f"vcan0 round trip: not measured in this run (no `{path}`).\n"
    try:
        data = json.loads(path.read_text())
        rt = data["round_trip_us"]
        rows = [[k, rt.get(k)] for k in ("p50", "p99", "max")]
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        return f"vcan0 round trip: `{path}` could not be read ({exc}); not measured in this run.\n"
    extra = [(k, v) for k, v in data.items() if k != "round_trip_us" and not isinstance(v, (dict, list))]
    text = f"vcan0 round trip, from `{path}` (kernel {data.get('kernel', 'not stated')}):\n\n"
    text += markdown_table(["percentile", "round trip (us)"], rows)
    if extra:
        text += "\n" + markdown_table(["field", "value"], [[k, v] for k, v in extra if k != "kernel"])
    return text


LONG_RUN_JSON = Path("runs/bench-loop-600s.json")


def long_run_section(path: Path = LONG_RUN_JSON) -> str:
    """The long ``hil bench loop --memory-every`` run from ``path`` if present (it takes minutes, so it is
    run on its own: ``hil bench loop --duration 600 --memory-every 10 --json runs/bench-loop-600s.json``)."""
    if not path.exists():
        return f"Long run: not measured (no `{path}`).\n"
    try:
        data = json.loads(path.read_text())
        c = data["controller"]
        rss = data["rss_mb"]
        rows = [
            ["duration (s)", data["duration_s"]],
            ["ticks", c["ticks"]],
            ["overruns", f"{c['overruns']} ({c['overrun_pct']:.3f} %)"],
            ["RSS at start / end (MB)", f"{rss[0][1]:.1f} / {rss[-1][1]:.1f}"],
            ["RSS growth after warm-up (MB)", f"{data['rss_growth_after_warmup_mb']:.2f}"],
            ["telemetry rows dropped", data.get("telemetry_rows_dropped")],
            [
                "CPU steal during the run",
                "not reported"
                if data.get("cpu_steal_fraction") is None
                else f"{100 * data['cpu_steal_fraction']:.1f} %",
            ],
        ]
    except (ValueError, KeyError, TypeError, IndexError) as exc:
        return f"Long run: `{path}` could not be read ({exc}).\n"
    when = _dt.datetime.fromtimestamp(path.stat().st_mtime, _dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    return f"From `{path}` (written {when}, machine {data.get('machine')}):\n\n" + markdown_table(["", "value"], rows)


# --------------------------------------------------------------------------- report


def _rel(path: Path, start: Path) -> str:
    return os.path.relpath(path, start.parent)


def _img(path: Path, out: Path, alt: str) -> str:
    return f"![{alt}]({_rel(path, out)})\n"


def paper_section(comp: _compare.Comparison, figures: dict[str, Path], out: Path) -> str:
    """Paper scenario: one row per law (whose, gains, prefilter), ratios vs none, best laws, figures."""
    best = comp.best_law()
    family = comp.best_law(laws=_compare.PAPER_FAMILY)
    peak = {r.law: (r.metrics or {}).get("peak_force_spread_N") for r in comp.runs}
    latency = comp.runs[0].latency_s if comp.runs else 0.0
    lines = [
        f"Scenario `paper` ({comp.description}), {comp.duration_s:g} s simulated per law, offline closed loop "
        f"(`hil compare`: same laws and plant as the rig, no CAN), the plant applying every command "
        f"{latency * 1e6:g} us after its sample (the rig's command latency, which every design is checked for), "
        "ideal feedback (not quantised to the DBC's resolution: section 1b has `hil sim --wire` and the rig). "
        "Each law runs with the 20 ms command prefilter and without it.\n",
        f"* **The paper's law as written** (`paper`, scalar `k`): peak force spread {fmt(peak.get('paper'))} N "
        f"against {fmt(peak.get('none'))} N without synchronisation, ratio {fmt(comp.ratio('paper'), 3)}: "
        "inside the boundary layer the scalar `k` cancels (docs/controller.md s. 5a).",
        f"* **Best of the paper's family** ({', '.join(_compare.PAPER_FAMILY)}): **{family}** "
        f"({fmt(peak.get(family) if family else None)} N, ratio {fmt(comp.ratio(family) if family else None, 3)}).",
        f"* **Best law**: **{best}** ({fmt(peak.get(best) if best else None)} N, ratio "
        f"{fmt(comp.ratio(best) if best else None, 3)}).\n",
        comp.reproduction_markdown(),
        "Every metric, every row:\n",
        comp.markdown(),
        "Forces per channel without and with synchronisation (the paper's Fig. 3 and Fig. 4):\n",
        _img(figures["forces"], out, "channel forces, none vs paper"),
        "Force spread of every law:\n",
        _img(figures["spread"], out, "force spread per law"),
        "Rudder angle:\n",
        _img(figures["tracking"], out, "rudder angle per law"),
    ]
    return "\n".join(lines)


def library_section(comps: Sequence[_compare.Comparison]) -> str:
    """One table over the scenario library: peak / final spread, settling per law."""
    laws = [r.law for r in comps[0].runs] if comps else []
    header = ["scenario"] + [f"{law}: peak / final spread (N), settling (s)" for law in laws] + ["best"]
    rows: list[list[Any]] = []
    for c in comps:
        row: list[Any] = [c.scenario]
        for r in c.runs:
            if r.metrics is None:
                row.append("refused" if r.refused and "refused" in r.refused else (r.refused or "-"))
            else:
                m = r.metrics
                row.append(
                    f"{fmt(m['peak_force_spread_N'])} / {fmt(m['final_force_spread_N'])}, {fmt(m['settling_time_s'])}"
                )
        row.append(c.best_law() or "-")
        rows.append(row)
    notes = []
    for c in comps:
        for r in c.runs:
            notes += [f"* `{c.scenario}`, {r.law}: {n}" for n in r.notes]
    descr = "\n".join(f"* `{c.scenario}`: {c.description}" for c in comps)
    text = descr + "\n\n" + markdown_table(header, rows)
    text += (
        "\nSettling `-`: the rudder does not stay within 1 % of the final command (sine / chirp commands "
        "never settle by construction). Spreads are over the healthy channels. The offline loop runs the rig's "
        "health monitor on the sampled feedback (a silent channel's samples missing, as on the bus): a channel it "
        "fails (silent, jammed valve, lost supply pressure) is commanded to damping and leaves the law's means; "
        "the monitor's events are listed below.\n"
    )
    if notes:
        text += "\n" + "\n".join(sorted(set(notes))) + "\n"
    return text


def sensitivity_section(results: Sequence[_sens.SweepResult], figure: Path, out: Path) -> str:
    """Sweep tables, plot, and what they show (computed)."""
    parts = []
    by_key = {r.spec.name: r for r in results}
    ks = by_key.get("k_s")
    ks_sign = by_key.get("k_s_sign")
    kd = by_key.get("k_deflection")

    def peak_range(res: _sens.SweepResult) -> tuple[float, float, float] | None:
        peaks = [p.metrics["peak_force_spread_N"] for p in res.points if p.metrics]
        if not peaks:
            return None
        return min(peaks), max(peaks), (max(peaks) - min(peaks)) / max(peaks) * 100.0

    for res, what in ((ks, "boundary layer 0.01 (the default)"), (ks_sign, "pure sign (boundary layer 0)")):
        if res is None or (rng := peak_range(res)) is None:
            continue
        refused = [p.value for p in res.points if p.metrics is None]
        parts.append(
            f"* **Paper's scalar `k_s`** (same coefficient on all six states, `k_deflection = 0`), {what}: "
            f"`k_s` from {fmt(min(res.spec.values))} to {fmt(max(res.spec.values))} moves the peak force spread "
            f"between {fmt(rng[0])} and {fmt(rng[1])} N (a {fmt(rng[2], 2)} % change)."
            + (f" Refused by the coupled check: k_s = {', '.join(fmt(v) for v in refused)}." if refused else "")
        )
    if ks is not None or ks_sign is not None:
        parts.append(
            "  Eq. (12)'s prediction (larger `k`, smaller channel differences) does not show with the scalar `k`. "
            "Why: with the exact `eta_n` and the modal feedback written explicitly the law is "
            "`z_n = -h (mean(s) + (s_n - mean(s)) / (1 + k_s))` (docs/controller.md s. 5). Inside the boundary "
            "layer `s_n = w . E_n / phi` and `E_n - mean(E) = (1 + k_s) Delta e_n`, so `s_n - mean(s)` grows by "
            "exactly `(1 + k_s)` and the division cancels it: the scalar `k_s` drops out of the currents. With the "
            "pure sign the `s_n` saturate and `k_s` only scales down the differential switching, which is small "
            "(`h` = 0.005 A)."
        )
    if kd is not None:
        ok = [p for p in kd.points if p.metrics]
        refused_kd = [p.value for p in kd.points if p.metrics is None]
        if ok:
            best = min(ok, key=lambda p: p.metrics["peak_force_spread_N"] if p.metrics else 0.0)
            best_peak = best.metrics["peak_force_spread_N"] if best.metrics else None
            zero = next((p for p in ok if p.value == 0.0), None)
            base = zero.metrics["peak_force_spread_N"] if zero and zero.metrics else None
            largest = max(p.value for p in ok)
            text = (
                "* **Synchronising the attachment deflection** (`k_deflection`, ours, not the paper's, `k_s = 0`): "
                f"the peak spread goes from {fmt(base)} N at 0 to {fmt(best_peak)} N at k_deflection = "
                f"{fmt(best.value)} (the smallest in this sweep); the largest value the coupled check accepts here "
                f"is {fmt(largest)}"
            )
            if refused_kd:
                text += (
                    "; refused by the coupled check (unstable or too little actuator-gain margin, reason in "
                    f"the table): {', '.join(fmt(v) for v in refused_kd)}"
                )
            parts.append(text + ".")
    parts.append("")
    for r in results:
        parts.append(f"#### `{r.spec.name}` ({r.spec.label}), law `{r.spec.law}`, scenario `{r.scenario}`\n")
        parts.append(r.markdown())
    parts.append(_img(figure, out, "sensitivity sweeps"))
    return "\n".join(parts)


def cpu_ticks() -> tuple[int, int]:
    """``(steal, total)`` cumulative CPU ticks of the host from ``/proc/stat``; ``(0, 0)`` where unknown."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
    except (OSError, IndexError):
        return 0, 0
    if not fields or fields[0] != "cpu":
        return 0, 0
    ticks = [int(v) for v in fields[1:9]]  # user nice system idle iowait irq softirq steal (guest is inside user)
    return (ticks[7] if len(ticks) > 7 else 0), sum(ticks)


def steal_share(before: tuple[int, int], after: tuple[int, int]) -> float | None:
    """Share of the CPU time stolen by the hypervisor between two :func:`cpu_ticks`; ``None`` where unknown."""
    total = after[1] - before[1]
    return (after[0] - before[0]) / total if total > 0 else None


@dataclass(frozen=True)
class MonteCarloRun:
    """One Monte Carlo run and the conditions it ran in (what section 4 states next to its numbers)."""

    result: _mc.MonteCarloResult
    wall_s: float
    cpu_model: str
    cores: int | None
    steal: float | None


def run_montecarlo(n_rigs: int, laws: Sequence[str] = LAW_NAMES, *, seed: int = 1) -> MonteCarloRun:
    """:func:`hil.analysis.montecarlo.monte_carlo` at the default latency, timed, with CPU model and steal."""
    info = machine_info()
    ticks0, t0 = cpu_ticks(), time.perf_counter()
    result = _mc.monte_carlo(n_rigs, laws, seed=seed)
    wall_s = time.perf_counter() - t0
    return MonteCarloRun(result, wall_s, str(info["cpu_model"]), info["cores"], steal_share(ticks0, cpu_ticks()))


def montecarlo_section(run: MonteCarloRun, figure: Path, out: Path, command: str = "hil results") -> str:
    """Tolerances, latency, machine, table, figure; the floor (every law stable on every rig) stated."""
    result = run.result
    tol_rows = [[f"channel `{k}`", f"+/- {v * 100:g} %"] for k, v in _mc.CHANNEL_TOLERANCES.items()]
    tol_rows += [[f"rudder `{k}`", f"+/- {v * 100:g} %"] for k, v in _mc.RUDDER_TOLERANCES.items()]
    latency_us = result.command_latency_s * 1e6
    steal = "unknown" if run.steal is None else f"{run.steal * 100:.1f} %"
    text = (
        f"Generated by `{command}`. {result.n_rigs} rigs per law (seed {result.seed}), the same rigs for every "
        f"law, a {result.step_rad:g} rad step, {result.duration_s:g} s each. Each toleranced parameter of each "
        "channel is drawn uniformly and independently around the nominal (paper) value; the controller is the "
        "nominal design (not redesigned per rig). Plants stepped together in `BatchPlant`, laws per rig "
        f"(`lqr` included: it runs through the same batch loop). Command latency {latency_us:g} us, the realtime "
        "rig's default (`hil.params.DEFAULT_COMMAND_LATENCY_S`): every law is designed and checked for it and the "
        "plants apply each command that long after its sample, as `hil sim --command-latency` does (the batch "
        "loop equals the single-rig loop at the same latency, `tests/analysis/test_montecarlo.py`). "
        f'"Stable": state finite, final angle within {_mc.STABLE_BAND * 100:g} % of the step and no oscillation '
        "above that in the last 10 %; the spread percentiles are over the stable rigs. "
        f"Wall time of the Monte Carlo: {run.wall_s:.1f} s on {run.cpu_model} ({run.cores} cores, shared), "
        f"CPU steal during the run {steal}.\n\n"
    )
    text += markdown_table(["parameter", "tolerance (uniform)"], tol_rows) + "\n"
    text += result.markdown() + "\n"
    ran = [s for s in result.laws if not s.refused]
    unstable = [f"`{s.law}` ({s.n_stable}/{s.n_rigs})" for s in ran if s.n_stable < s.n_rigs]
    refused = [f"`{s.law}`" for s in result.laws if s.refused]
    if unstable or refused:
        text += (
            "Floor (every law offered as a default stable on every rig) **not met**: "
            + "; ".join(
                [
                    *(["unstable rigs: " + ", ".join(unstable)] if unstable else []),
                    *(["design refused: " + ", ".join(refused)] if refused else []),
                ]
            )
            + ".\n\n"
        )
    else:
        text += f"Floor met: every law stable on {result.n_rigs}/{result.n_rigs} rigs.\n\n"
    text += _img(figure, out, "Monte Carlo peak force spread")
    return text


MONTECARLO_HEADING = "## 4. Monte Carlo robustness\n"


def replace_section(markdown: str, heading: str, body: str) -> str:
    """``markdown`` with the section under ``heading`` (a ``## `` line) replaced by ``body``, up to the next ``## ``.

    Raises
    ------
    ValueError
        If ``heading`` is not a line of ``markdown``.
    """
    head = heading.rstrip("\n")
    lines = markdown.split("\n")
    try:
        start = lines.index(head)
    except ValueError:
        raise ValueError(f"no line {head!r} in the report") from None
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
    return "\n".join([*lines[: start + 1], "", body.rstrip("\n"), "", *lines[end:]])


def update_montecarlo_section(
    config: ReportConfig, log: Callable[[str], None] = print, *, command: str | None = None
) -> Path:
    """Run the Monte Carlo alone (``config.mc_rigs`` rigs per law) and rewrite section 4 of ``config.out``.

    The other sections are left as they are; the raw numbers go to ``montecarlo.json`` and the figure
    to ``results-montecarlo.png`` as in :func:`generate`.
    """
    config.data_dir.mkdir(parents=True, exist_ok=True)
    config.img_dir.mkdir(parents=True, exist_ok=True)
    log(f"Monte Carlo: {config.mc_rigs} rigs x {len(LAW_NAMES)} laws")
    run = run_montecarlo(config.mc_rigs)
    fig = _mc.plot_monte_carlo(run.result, config.img_dir / "results-montecarlo.png")
    write_json(
        config.data_dir / "montecarlo.json",
        {**run.result.to_dict(), "wall_s": run.wall_s, "cpu_model": run.cpu_model, "steal": run.steal},
    )
    log(run.result.markdown())
    cmd = command or f"python -m hil.analysis.report --rigs {config.mc_rigs}"
    body = montecarlo_section(run, fig, config.out, cmd)
    config.out.write_text(replace_section(config.out.read_text(), MONTECARLO_HEADING, body))
    log(f"rewrote section 4 of {config.out}")
    return config.out


def generate(
    config: ReportConfig,
    log: Callable[[str], None] = print,
    extra_sections: Sequence[tuple[str, Callable[[ReportConfig], str]]] = (),
) -> Path:
    """Run everything and write the report; returns the markdown path.

    ``extra_sections``: ``(heading, make)`` pairs from the layers above this one (the campaign section of
    ``hil results``); each ``make(config)`` runs its part and returns the section's Markdown.
    """
    t_start = time.perf_counter()
    started = _dt.datetime.now(_dt.UTC)
    config.data_dir.mkdir(parents=True, exist_ok=True)
    config.img_dir.mkdir(parents=True, exist_ok=True)
    config.out.parent.mkdir(parents=True, exist_ok=True)
    machine_before = machine_info()
    timings: dict[str, float] = {}

    log("comparison: paper scenario, all laws")
    t0 = time.perf_counter()
    paper = _compare.compare_laws("paper", LAW_NAMES, prefilter_variants=True)
    paper_figs = {
        "forces": _compare.plot_forces(
            paper, config.img_dir / "results-paper-forces.png", laws=("none", "paper", "paper-diag", "lqr")
        ),
        "spread": _compare.plot_spread(paper, config.img_dir / "results-paper-spread.png"),
        "tracking": _compare.plot_tracking(paper, config.img_dir / "results-paper-tracking.png"),
    }
    write_json(config.data_dir / "compare-paper.json", paper.to_dict())
    scenarios = QUICK_SCENARIOS if config.quick else LIBRARY_SCENARIOS
    library = [paper]
    for name in scenarios:
        if name == "paper":
            continue
        log(f"comparison: {name}")
        library.append(_compare.compare_laws(name, LAW_NAMES))
    write_json(config.data_dir / "compare-library.json", [c.to_dict() for c in library])
    library_fig = _compare.plot_library_spread(library, config.img_dir / "results-library-spread.png")
    timings["comparison_s"] = time.perf_counter() - t0

    log("sensitivity sweeps")
    t0 = time.perf_counter()
    sweeps = _sens.run_sweeps("paper", _sens.QUICK_SWEEPS if config.quick else _sens.DEFAULT_SWEEPS)
    sweep_fig = _sens.plot_sweeps(sweeps, config.img_dir / "results-sensitivity.png")
    write_json(config.data_dir / "sensitivity.json", [s.to_dict() for s in sweeps])
    timings["sensitivity_s"] = time.perf_counter() - t0

    n_rigs = min(config.mc_rigs, 20) if config.quick else config.mc_rigs
    log(f"Monte Carlo: {n_rigs} rigs x {len(LAW_NAMES)} laws")
    mc_run = run_montecarlo(n_rigs, LAW_NAMES)
    mc = mc_run.result
    timings["montecarlo_s"] = mc_run.wall_s
    mc_fig = _mc.plot_monte_carlo(mc, config.img_dir / "results-montecarlo.png")
    write_json(config.data_dir / "montecarlo.json", mc.to_dict())
    log(mc.markdown())

    extras: list[str] = []
    for heading, make in extra_sections:
        log(heading)
        t0 = time.perf_counter()
        extras += [heading + "\n", make(config)]
        key = re.sub(r"[^a-z]+", "_", heading.split(":")[0].lower()).strip("_")  # "## 6. Campaign: ..." -> campaign
        timings[f"{key}_s"] = time.perf_counter() - t0

    benches: dict[str, dict[str, Any]] = {}
    if config.benchmarks:
        log("benchmarks")
        t0 = time.perf_counter()
        benches = run_benchmarks(config, log)
        timings["benchmarks_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - t_start
    machine_after = machine_info()

    out = config.out
    mode = "quick" if config.quick else "full"
    cmd = "hil results" + (" --quick" if config.quick else "")
    m = machine_before
    sections = [
        "# Measured results\n",
        f"Generated by `{cmd}` ({mode} mode) on {started:%Y-%m-%d %H:%M} UTC; every number below comes from "
        f"that run (raw JSON in `{config.data_dir}/`). Do not edit by hand: regenerate.\n",
        "## Machine\n",
        markdown_table(
            ["item", "value"],
            [
                ["CPU", m["cpu_model"]],
                ["cores", m["cores"]],
                ["system", m["system"]],
                ["Python", m["python"]],
                ["numpy", m["numpy"]],
                ["scipy", m["scipy"]],
                ["matplotlib", m["matplotlib"]],
                ["load average (1, 5, 15 min) at start", ", ".join(f"{v:.2f}" for v in m["load_average"])],
                ["load average at end", ", ".join(f"{v:.2f}" for v in machine_after["load_average"])],
                *[[f"wall time: {k.removesuffix('_s')} (s)", v] for k, v in timings.items()],
            ],
        ),
        "The machine is shared with other jobs: timings move with the load average above.\n",
        "## 1. The paper's scenario (Fig. 3 / Fig. 4)\n",
        paper_section(paper, paper_figs, out),
        "## 2. Scenario library, every law\n",
        library_section(library),
        _img(library_fig, out, "force spread, every scenario and law"),
        "## 3. Sensitivity: synchronisation coefficient, switching gain, boundary layer\n",
        sensitivity_section(sweeps, sweep_fig, out),
        MONTECARLO_HEADING,
        montecarlo_section(mc_run, mc_fig, out, cmd),
        "## 5. Benchmarks\n",
        bench_section(benches) if benches else "Benchmarks not run (`--no-bench`).\n",
        "### vcan0\n",
        vcan_section(),
        "### Long run: memory and drops over 10 minutes\n",
        long_run_section(),
        *extras,
    ]
    out.write_text("\n".join(sections))
    write_json(
        config.data_dir / "report-meta.json",
        {"machine_start": machine_before, "machine_end": machine_after, "timings_s": timings, "mode": mode},
    )
    log(f"wrote {out} in {timings['total_s']:.0f} s")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m hil.analysis.report [--rigs N] [--out PATH]``: rerun the Monte Carlo, rewrite section 4 alone."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m hil.analysis.report", description=main.__doc__)
    parser.add_argument("--rigs", type=int, default=1000, help="Monte Carlo rigs per law (default 1000)")
    parser.add_argument("--out", type=Path, default=Path("docs/results.md"), help="report to rewrite")
    parser.add_argument("--data-dir", type=Path, default=Path("runs/results"), help="raw JSON")
    args = parser.parse_args(argv)
    if args.rigs < 1:
        parser.error("--rigs must be >= 1")
    config = ReportConfig(out=args.out, img_dir=args.out.parent / "img", data_dir=args.data_dir, mc_rigs=args.rigs)
    update_montecarlo_section(config)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
