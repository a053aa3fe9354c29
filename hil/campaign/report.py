"""``hil campaign report DIR``: Markdown and PNG figures from a campaign's Parquet rows.

Writes ``DIR/report.md`` with ``DIR/img/*.png``: pass rate per law and fault case (table
and figure), the distributions of the peak and final force spreads per law and fault
case, and the worst runs, each with the command that replays it alone.  A campaign whose runs
carry the health monitor's metrics (``detection_ticks``, ...) also gets its fault matrix
(:func:`fault_matrix`): per fault case, detected or not, by which monitor, how fast, and at what
cost; ``--results-md FILE`` writes that matrix into the "Fault matrix" section of FILE.
"""

from __future__ import annotations

import math
import shlex
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hil.analysis.tables import markdown_table
from hil.campaign.model import CampaignError
from hil.campaign.results import load_results_campaign, read_rows

REPORT = "report.md"
IMG_DIR = "img"


def _ordered(values: Sequence[str], order: Sequence[str]) -> list[str]:
    seen = set(values)
    return [v for v in order if v in seen] + sorted(seen - set(order))


def pass_table(rows: Sequence[dict[str, Any]], laws: Sequence[str], faults: Sequence[str]) -> str:
    """``passed/total (share)`` per law (rows) and fault case (columns), all scenarios together."""
    body = []
    for law in laws:
        cells: list[Any] = [law]
        for fault in faults:
            sel = [r for r in rows if r["law"] == law and r["fault"] == fault]
            n_pass = sum(r["verdict"] == "pass" for r in sel)
            cells.append(f"{n_pass}/{len(sel)} ({100 * n_pass / len(sel):.0f} %)" if sel else "-")
        body.append(cells)
    return markdown_table(["law", *faults], body)


def _plot_pass_rate(rows: Sequence[dict[str, Any]], laws: list[str], faults: list[str], path: Path) -> Path:
    from hil.analysis.compare import _pyplot

    plt = _pyplot()
    rate = np.full((len(laws), len(faults)), np.nan)
    for i, law in enumerate(laws):
        for j, fault in enumerate(faults):
            sel = [r for r in rows if r["law"] == law and r["fault"] == fault]
            if sel:
                rate[i, j] = 100.0 * sum(r["verdict"] == "pass" for r in sel) / len(sel)
    fig, ax = plt.subplots(figsize=(1.6 + 1.4 * len(faults), 1.2 + 0.6 * len(laws)))
    im = ax.imshow(rate, vmin=0, vmax=100, cmap="RdYlGn", aspect="auto")
    for i in range(len(laws)):
        for j in range(len(faults)):
            if np.isfinite(rate[i, j]):
                ax.text(j, i, f"{rate[i, j]:.0f} %", ha="center", va="center", fontsize=9)
    ax.set_xticks(range(len(faults)), faults, rotation=20, ha="right")
    ax.set_yticks(range(len(laws)), laws)
    ax.set_title("pass rate per law and fault case")
    fig.colorbar(im, ax=ax, label="pass rate (%)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _plot_spreads(rows: Sequence[dict[str, Any]], laws: list[str], faults: list[str], path: Path) -> Path:
    from hil.analysis.compare import _pyplot

    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11.0, 4.2))
    width = 0.8 / max(len(faults), 1)
    for ax, metric, title in (
        (axes[0], "peak_force_spread_N", "peak force spread"),
        (axes[1], "final_force_spread_N", "final force spread"),
    ):
        for j, fault in enumerate(faults):
            data, pos = [], []
            for i, law in enumerate(laws):
                v = [r[metric] for r in rows if r["law"] == law and r["fault"] == fault and r[metric] is not None]
                v = [x for x in v if x > 0 and math.isfinite(x)]
                if v:
                    data.append(v)
                    pos.append(i + (j - (len(faults) - 1) / 2) * width)
            if data:
                bp = ax.boxplot(
                    data,
                    positions=pos,
                    widths=width * 0.9,
                    whis=(5, 95),
                    showfliers=True,
                    patch_artist=True,
                    manage_ticks=False,
                )
                colour = f"C{j}"
                for box in bp["boxes"]:
                    box.set_facecolor(colour)
                    box.set_alpha(0.6)
                ax.plot([], [], color=colour, lw=6, alpha=0.6, label=fault)
        ax.set_xticks(range(len(laws)), laws)
        ax.set_yscale("log")
        ax.set_ylabel(f"{title} (N)")
        ax.set_title(f"{title} (whiskers p5-p95)")
        ax.grid(True, alpha=0.3, which="both")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def worst_runs(rows: Sequence[dict[str, Any]], n: int) -> list[dict[str, Any]]:
    """Failed runs first (diverged, then unstable, then others), each group by peak force spread, largest first."""

    def rank(r: dict[str, Any]) -> tuple[int, float]:
        group = 0 if r["diverged"] else 1 if not r["stable"] else 2 if r["verdict"] != "pass" else 3
        peak = r["peak_force_spread_N"]
        return group, -(peak if peak is not None else math.inf)

    return sorted(rows, key=rank)[:n]


def replay_command(out_dir: Path, key: str) -> str:
    """The shell command that replays run ``key`` alone (single-rig closed loop of ``hil sim``)."""
    return f"hil campaign replay {shlex.quote(str(out_dir))} {shlex.quote(key)}"


def write_report(out_dir: str | Path, *, worst: int = 10) -> Path:
    """Write ``report.md`` and the figures into ``out_dir``; returns the Markdown path.

    Raises
    ------
    CampaignError
        ``out_dir`` is not a campaign results folder or holds no rows.
    """
    out = Path(out_dir)
    campaign = load_results_campaign(out)
    rows = read_rows(out)
    if not rows:
        raise CampaignError(str(out), "", "no results yet (run the campaign first)")
    laws = _ordered([r["law"] for r in rows], campaign.laws)
    faults = _ordered([r["fault"] for r in rows], [f.name for f in campaign.faults])
    img = out / IMG_DIR
    img.mkdir(exist_ok=True)
    fig_pass = _plot_pass_rate(rows, laws, faults, img / "campaign-pass-rate.png")
    fig_spread = _plot_spreads(rows, laws, faults, img / "campaign-spreads.png")
    n_pass = sum(r["verdict"] == "pass" for r in rows)
    n_refused = sum(r["verdict"] == "refused" for r in rows)
    workers = sorted({r["worker"] for r in rows})
    compute = sum(r["wall_s"] for r in rows)
    criteria = ", ".join(
        f"`{k} = {str(v).lower() if isinstance(v, bool) else v}`" for k, v in campaign.criteria.items()
    )
    lines = [
        f"# Campaign `{campaign.name}`\n",
        f"{campaign.description}\n" if campaign.description else "",
        f"{len(rows)} of {campaign.n_runs} planned runs: {n_pass} pass, {len(rows) - n_pass - n_refused} fail"
        + (f", {n_refused} refused designs" if n_refused else "")
        + f". Scenarios: {', '.join(campaign.scenarios)}; seeds {', '.join(map(str, campaign.seeds))}; "
        f"{campaign.draws} parameter draws per seed. Criteria per run: {criteria or 'none'}. "
        f"Compute {compute:.1f} s over {len(workers)} worker(s).\n",
        "## Pass rate per law and fault case\n",
        pass_table(rows, laws, faults),
        f"![pass rate]({IMG_DIR}/{fig_pass.name})\n",
        "## Force spread distributions\n",
        _spread_table(rows, laws, faults),
        f"![force spreads]({IMG_DIR}/{fig_spread.name})\n",
        f"## Worst {min(worst, len(rows))} runs\n",
        "Each command replays the run alone, in the single-rig closed loop of `hil sim` (one `Plant`, the same "
        "design, faults and sensor seed), and prints its metrics.\n",
    ]
    body = []
    for r in worst_runs(rows, worst):
        body.append(
            [
                r["run_key"],
                r["verdict"],
                r["reasons"] or "-",
                r["peak_force_spread_N"],
                r["final_force_spread_N"],
                f"`{replay_command(out, r['run_key'])}`",
            ]
        )
    lines.append(markdown_table(["run", "verdict", "why", "peak spread (N)", "final spread (N)", "replay"], body))
    if any(r.get("feedback_lost_ticks") is not None for r in rows):
        lines += ["## Fault matrix\n", fault_matrix(rows)]
    path = out / REPORT
    path.write_text("\n".join(line for line in lines if line))
    return path


def _spread_table(rows: Sequence[dict[str, Any]], laws: list[str], faults: list[str]) -> str:
    body = []
    for law in laws:
        for fault in faults:
            peak = np.array(
                [
                    r["peak_force_spread_N"]
                    for r in rows
                    if r["law"] == law and r["fault"] == fault and r["peak_force_spread_N"] is not None
                ]
            )
            final = np.array(
                [
                    r["final_force_spread_N"]
                    for r in rows
                    if r["law"] == law and r["fault"] == fault and r["final_force_spread_N"] is not None
                ]
            )
            if peak.size == 0:
                continue
            body.append(
                [
                    law,
                    fault,
                    peak.size,
                    float(np.percentile(peak, 50)),
                    float(np.percentile(peak, 95)),
                    float(peak.max()),
                    float(np.percentile(final, 50)),
                    float(np.percentile(final, 95)),
                    float(final.max()),
                ]
            )
    return markdown_table(
        [
            "law",
            "fault",
            "runs",
            "peak p50 (N)",
            "peak p95 (N)",
            "peak max (N)",
            "final p50 (N)",
            "final p95 (N)",
            "final max (N)",
        ],
        body,
    )


def results_section(config: Any, campaign_file: str = "smoke") -> str:
    """Run the campaign ``campaign_file`` (a packaged name or a file) serially into ``config.data_dir``, write
    its report, and return it
    as a section of docs/results.md (headings two levels down, figures copied into ``config.img_dir``).

    ``config`` is a :class:`hil.analysis.report.ReportConfig` (``data_dir``, ``img_dir``, ``out``).
    """
    import os
    import re
    import shutil
    import time

    from hil.campaign.execute import run_campaign
    from hil.campaign.model import load_campaign

    campaign = load_campaign(campaign_file)
    run_dir = Path(config.data_dir) / f"campaign-{campaign.name}"
    if run_dir.exists():
        shutil.rmtree(run_dir)
    started = time.perf_counter()
    run_campaign(campaign, run_dir, progress=False)
    wall_s = time.perf_counter() - started
    text = write_report(run_dir).read_text()
    img_dir = Path(config.img_dir)
    for png in sorted((run_dir / IMG_DIR).glob("*.png")):
        shutil.copy(png, img_dir / png.name)
    rel = os.path.relpath(img_dir, Path(config.out).parent)
    text = text.replace(f"]({IMG_DIR}/", f"]({rel}/")
    text = re.sub(r"^(#+) ", lambda m: "#" * (len(m[1]) + 2) + " ", text, flags=re.MULTILINE)
    return (
        f"Made by `hil campaign run {campaign_file} --out {run_dir}` (serial, in this process: {wall_s:.1f} s) and "
        f"`hil campaign report {run_dir}`.\n\n{text}\n"
    )


# --------------------------------------------------------------------------- the fault matrix

FAULT_CLASSES: dict[str, str] = {
    "valve_jam": "actuator",
    "valve_null_bias": "actuator",
    "hard_over": "actuator",
    "oscillatory": "actuator",
    "pressure_loss": "actuator",
    "spurious_damping": "actuator",
    "silent_channel": "node",
}
"""Fault class of each scenario fault kind in the matrix (``sensor_*`` kinds are "sensor", ``none`` the baseline)."""

BUS_FAULT_KINDS: tuple[str, ...] = ()
"""Bus fault kinds of ``hil fiu``, class "bus", once campaign runs can schedule them: their rows join the matrix as
any other (the place the matrix keeps for them is a row saying they were not run)."""

NOT_RUN: tuple[tuple[str, str, str], ...] = (
    (
        "bus",
        "drop, delay, reorder, replay, bit flip, masquerade, DLC change, ID swap, flood, silence/restart",
        "hil fiu",
    ),
    ("node", "actuator node killed (SIGKILL) and restarted", "the two-process vcan0 tier"),
)
"""Fault classes the matrix names but this campaign does not run: ``(class, faults, where they are measured)``."""

# The monitor behind each reason of hil.runtime.health, with the check's feedback group (its rate sets the
# confirmation time: implausible_count checks, each on a fresh frame of that group).
_MONITORS: tuple[tuple[str, str, str], ...] = (
    ("no valid feedback", "feedback timeout", ""),
    ("implausible: position/angle/force disagree", "kinematic vote x = r theta + F/K", "position"),
    ("implausible: force and pressure disagree", "load path F = A P", "pressure"),
    ("implausible: spool does not follow the current", "servo valve: spool within k i", "spool"),
    ("actuator reports low supply pressure", "actuator status: supply low", "spool"),
    ("actuator reports fail-safe", "actuator status: fail-safe", "force"),
    ("actuator stays in fail-safe", "actuator status: fail-safe", "force"),
)


def fault_class(kind: str) -> str:
    """The matrix's class of a fault kind: actuator, sensor, node, bus, or baseline (``none``)."""
    if kind == "none":
        return "baseline"
    if kind in BUS_FAULT_KINDS:
        return "bus"
    return "sensor" if kind.startswith("sensor_") else FAULT_CLASSES.get(kind, "other")


def confirmation_ticks(monitor_group: str, *, status: bool = False, control_period_s: float = 1e-3) -> int:
    """Ticks a monitor needs to confirm a fault once its check fails on every frame: the feedback timeout's
    ``timeout_ticks`` (no group), one frame of the group for a status flag, else ``implausible_count`` frames of
    the check's feedback group (periods from the DBC schedule)."""
    from hil.runtime.health import HealthSettings
    from hil.wire.schedule import feedback_period_ticks

    s = HealthSettings()
    if not monitor_group:
        return s.timeout_ticks
    period = feedback_period_ticks(control_period_s)[monitor_group]
    return period if status else s.implausible_count * period


def _monitor(reason: str) -> tuple[str, int | None]:
    """(monitor name, confirmation ticks) of a ``"channel N: <health event reason>"``."""
    text = reason.partition(": ")[2]
    for prefix, name, group in _MONITORS:
        if text.startswith(prefix):
            return name, confirmation_ticks(group, status=name.startswith("actuator status"))
    return text or "-", None


def _channel_of(row: dict[str, Any]) -> str:
    ch = row.get("fault_channel")
    return str(int(ch)) if ch is not None else ("rudder" if row.get("fault_sensor") else "-")


def fault_matrix(rows: Sequence[dict[str, Any]]) -> str:
    """The fault matrix of a campaign's rows (one law and scenario expected; one row per fault case), Markdown.

    Per row: class, fault case, channel, detected or not (an undetected fault is marked as a finding), the
    monitor that failed a channel first and its confirmation time, the detection latency (ticks from the
    fault's start to the first failed channel), the action (the failed channels are commanded to damping),
    the rudder's worst tracking error and the peak force spread during the fault, and the ticks on which a
    channel's every-tick feedback (force, position) was missing; then the classes not run here and the findings.
    """
    order = {"baseline": 0, "actuator": 1, "sensor": 2, "node": 3, "bus": 4, "other": 5}
    ranked = sorted(rows, key=lambda r: (order[fault_class(r["fault_kind"])], r["law"], r["scenario"], r["run_key"]))
    body: list[list[Any]] = []
    findings: list[str] = []
    undetected: list[dict[str, Any]] = []
    baseline = next((r for r in ranked if r["fault_kind"] == "none"), None)
    for r in ranked:
        cls = fault_class(r["fault_kind"])
        lost = r.get("feedback_lost_ticks")
        tracking = r.get("fault_tracking_max_rad")
        spread = r.get("fault_peak_force_spread_N")
        cost = [
            f"{tracking * 1e3:.2f}" if tracking is not None else ("diverged" if r.get("diverged") else "-"),
            f"{spread * 1e-3:.1f}" if spread is not None else "-",
            f"{lost:.0f}" if lost is not None else "-",
        ]
        if cls == "baseline":
            body.append([cls, r["fault"], "-", "-", "-", "-", "-", "-", *cost])
            continue
        if r["channels_failed"] is None:  # a batched run (no monitor), or a refused design
            body.append([cls, r["fault"], _channel_of(r), "not monitored", "-", "-", "-", "-", *cost])
            continue
        detected_by = r.get("detected_by") or ""
        failed = int(r["channels_failed"])
        if failed:
            monitor, confirm = _monitor(detected_by)
            ch_failed = detected_by.partition(":")[0].removeprefix("channel ")
            right = _channel_of(r) in ("-", "rudder", ch_failed)
            detected = "yes" if right else f"**wrong channel** ({ch_failed})"
            action = f"{failed} channel(s) failed, damping" if failed > 1 else f"channel {ch_failed} failed, damping"
            latency = r["detection_ticks"]
            if not right:
                findings.append(f"`{r['fault']}`: channel {ch_failed} failed instead of {_channel_of(r)}.")
            if failed > 1:
                findings.append(f"`{r['fault']}`: {failed} channels failed for one faulty channel.")
            body.append(
                [
                    cls,
                    r["fault"],
                    _channel_of(r),
                    detected,
                    monitor,
                    f"{latency:.0f}" if latency is not None else "-",
                    confirm if confirm is not None else "-",
                    action,
                    *cost,
                ]
            )
        else:
            body.append([cls, r["fault"], _channel_of(r), "**no** (finding)", "-", "-", "-", "ignored", *cost])
            undetected.append(r)
    for cls, what, where in NOT_RUN:
        body.append([cls, what, "-", "not run here", "-", "-", "-", "-", f"see {where}", "-", "-"])
    header = [
        "class",
        "fault",
        "channel",
        "detected",
        "monitor (first)",
        "latency (ticks)",
        "confirmation (ticks)",
        "action",
        "worst tracking error (mrad)",
        "peak force spread (kN)",
        "feedback lost (ticks)",
    ]
    text = markdown_table(header, body)
    findings = _undetected_findings(undetected, baseline) + findings
    if findings:
        text += "\nFindings (undetected, or detected on the wrong channel):\n\n" + "".join(
            f"* {f}\n" for f in dict.fromkeys(findings)
        )
    return text


def _undetected_findings(rows: Sequence[dict[str, Any]], baseline: dict[str, Any] | None) -> list[str]:
    """One line per undetected fault case (its channels together): what it cost against the fault-free run."""
    cases: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        cases.setdefault(r["fault"].partition("@")[0], []).append(r)
    out = []
    for case, group in cases.items():
        channels = [_channel_of(r) for r in group if _channel_of(r) not in ("-", "rudder")]
        text = f"`{case}` ({group[0]['fault_kind']})" + (f", channel {', '.join(channels)}" if channels else "")
        text += ": not detected"
        spreads = [r["fault_peak_force_spread_N"] for r in group if r.get("fault_peak_force_spread_N") is not None]
        errors = [r["fault_tracking_max_rad"] for r in group if r.get("fault_tracking_max_rad") is not None]
        known = baseline is not None and baseline.get("fault_peak_force_spread_N") is not None
        if baseline is not None and known and spreads and errors:
            text += (
                f"; peak force spread up to {max(spreads) * 1e-3:.1f} kN (fault-free "
                f"{baseline['fault_peak_force_spread_N'] * 1e-3:.1f} kN), worst tracking error up to "
                f"{max(errors) * 1e3:.2f} mrad (fault-free {baseline['fault_tracking_max_rad'] * 1e3:.2f} mrad)"
            )
        out.append(text + ".")
    return out


FAULT_MATRIX_HEADING = "Fault matrix"


def replace_section(text: str, heading: str, body: str) -> str:
    """``text`` (Markdown) with the body of its level-2 section whose heading contains ``heading`` replaced by
    ``body`` (up to the next level-2 heading); appended as ``## heading`` when there is none."""
    lines = text.splitlines(keepends=True)
    start = next((i for i, line in enumerate(lines) if line.startswith("## ") and heading in line), None)
    if start is None:
        return text.rstrip("\n") + f"\n\n## {heading}\n\n{body.rstrip()}\n"
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
    return "".join(lines[: start + 1]) + "\n" + body.rstrip() + "\n\n" + "".join(lines[end:])


def fault_matrix_section(out_dir: str | Path, how: str = "") -> str:
    """The "Fault matrix" section of docs/results.md from a campaign results folder (``how``: how it was run)."""
    from hil.campaign.results import load_results_campaign

    out = Path(out_dir)
    campaign = load_results_campaign(out)
    rows = read_rows(out)
    if not rows or all(r.get("feedback_lost_ticks") is None for r in rows):
        raise CampaignError(str(out), "", "no runs with the health monitor's metrics (run a fault matrix campaign)")
    workers = sorted({r["worker"] for r in rows})
    compute = sum(r["wall_s"] for r in rows)
    where = "a Dask cluster" if any(str(w).startswith("tcp://") for w in workers) else "this process"
    lines = [
        f"Made by `hil campaign run {campaign.name} --out {out}` ({len(workers)} worker(s) of {where}) and "
        f"`hil campaign report {out} --results-md <this file>`. {how}".rstrip()
        + "\n",
        f"Campaign `{campaign.name}`: {campaign.description}. {len(rows)} runs, law {', '.join(campaign.laws)}, "
        f"scenario {', '.join(campaign.scenarios)} ({campaign.duration_s} s), {compute:.1f} s of compute.\n",
        "Offline (`hil.sim.run_closed_loop`, the rig's `ChannelHealthMonitor` on the DBC's feedback schedule, "
        "1 kHz): the latency counts ticks from the fault's start to the first failed channel; the confirmation is "
        "the monitor's own (`HealthSettings`: feedback timeout, or `implausible_count` checks on the check's "
        "feedback frames); a latency above it is the time the fault took to push the check over its threshold. "
        "Tracking error and force spread are over the fault's window. Feedback lost counts ticks on which a "
        "channel's force or position did not reach the controller (offline there are no frames or logs to lose; "
        "frame and log losses are measured with `hil fiu` and the kill/restart tier).\n",
        fault_matrix(rows),
    ]
    return "\n".join(lines)


def write_fault_matrix(out_dir: str | Path, results_md: str | Path, how: str = "") -> Path:
    """Write the fault matrix of ``out_dir`` into the "Fault matrix" section of ``results_md``; returns its path."""
    path = Path(results_md)
    old = path.read_text() if path.exists() else ""
    path.write_text(replace_section(old, FAULT_MATRIX_HEADING, fault_matrix_section(out_dir, how)))
    return path


def fault_matrix_results_section(config: Any, campaign_file: str = "fault_matrix") -> str:
    """Run the fault matrix campaign serially into ``config.data_dir`` and return its section of docs/results.md
    (for ``hil results``; ``config`` is a :class:`hil.analysis.report.ReportConfig`)."""
    import shutil

    from hil.campaign.execute import run_campaign
    from hil.campaign.model import load_campaign

    campaign = load_campaign(campaign_file)
    run_dir = Path(config.data_dir) / f"campaign-{campaign.name}"
    if run_dir.exists():
        shutil.rmtree(run_dir)
    run_campaign(campaign, run_dir, progress=False)
    return fault_matrix_section(run_dir)


__all__ = [
    "BUS_FAULT_KINDS",
    "fault_matrix",
    "fault_matrix_results_section",
    "fault_matrix_section",
    "pass_table",
    "replace_section",
    "replay_command",
    "worst_runs",
    "write_fault_matrix",
    "write_report",
]
