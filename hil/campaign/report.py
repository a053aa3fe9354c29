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
from hil.campaign.monitors import _monitor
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

BUS_FAULT_KINDS: tuple[str, ...] = (
    "drop",
    "delay",
    "reorder",
    "duplicate",
    "replay",
    "bit_flip",
    "masquerade",
    "dlc",
    "id_swap",
    "flood",
    "silence",
)
"""Bus fault kinds of ``hil fiu`` (:data:`hil.fiu.faults.FAULT_TYPES`), class "bus": a campaign's ``[[bus_fault]]``
cases, run in lockstep (:mod:`hil.campaign.bus_runs`), in the matrix's bus table (:func:`bus_matrix`)."""

NOT_RUN: tuple[tuple[str, str, str], ...] = (
    (
        "bus",
        "drop, delay, reorder, replay, bit flip, masquerade, DLC change, ID swap, flood, silence/restart",
        "hil fiu",
    ),
    ("node", "controller or emulator killed and restarted", "the kill/restart tier"),
)
"""Fault classes the matrix names when a campaign does not run them: ``(class, faults, where they are measured)``;
left out of the table of a campaign that runs them (``[[bus_fault]]``, ``[node_kill]``)."""


def fault_class(kind: str) -> str:
    """The matrix's class of a fault kind: actuator, sensor, node, bus, or baseline (``none``)."""
    if kind == "none":
        return "baseline"
    if kind in BUS_FAULT_KINDS:
        return "bus"
    return "sensor" if kind.startswith("sensor_") else FAULT_CLASSES.get(kind, "other")


def _channel_of(row: dict[str, Any]) -> str:
    ch = row.get("fault_channel")
    return str(int(ch)) if ch is not None else ("rudder" if row.get("fault_sensor") else "-")


def fault_matrix(rows: Sequence[dict[str, Any]], *, run_here: Sequence[str] = ()) -> str:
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
        if cls in run_here:
            continue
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


# --------------------------------------------------------------------------- the rows on the wire


def _mrad(x: float | None) -> str:
    return f"{x * 1e3:.2f}" if x is not None else "-"


def _kn(x: float | None) -> str:
    return f"{x * 1e-3:.1f}" if x is not None else "-"


def bus_matrix(rows: Sequence[dict[str, Any]]) -> tuple[str, list[str]]:
    """The bus rows of the fault matrix (rows of :func:`hil.campaign.bus_runs.bus_row`, the fault-free one
    first): Markdown table and the findings (undetected faults, detections outside the 3-tick budget,
    faults only counted)."""
    from hil.campaign.bus_cases import DETECTION_BUDGET_TICKS

    body: list[list[Any]] = []
    findings: list[str] = []
    baseline = next((r for r in rows if r["kind"] == "none"), None)
    base_spread = baseline["peak_force_spread_N"] if baseline is not None else None
    for r in sorted(rows, key=lambda r: (r["kind"] != "none", r["fault"])):
        sent, delivered, read = r["frames_sent"], r["frames_delivered"], r["frames_read"]
        dropped = f"{delivered['feedback'] - sent['feedback']:+d} / {delivered['commands'] - sent['commands']:+d}"
        unread = f"{delivered['feedback'] - read['feedback']} / {delivered['commands'] - read['commands']}"
        truth = f"{r['truth_rows']} / {r['controller_ticks']}"
        logged, expected = r.get("logged", {}), r.get("log_expected", {})
        logs = " · ".join(f"{logged.get(n, '-')} / {expected.get(n, '-')}" for n in ("controller", "emulator"))
        if logged and logged != expected:
            findings.append(f"`{r['fault']}`: a bus log lost frames ({logs}).")
        costs = [_mrad(r["tracking_max_rad"]), _kn(r["peak_force_spread_N"]), dropped, unread, logs, truth]
        if r["kind"] == "none":
            body.append(["baseline", "fault-free (lockstep)", "-", "-", "-", "-", "-", "-", *costs])
            continue
        latency = r["latency_ticks"]
        limit = r.get("budget_ticks", DETECTION_BUDGET_TICKS)
        if latency is None:
            budget = f"- ({limit})"
        elif latency <= limit:
            budget = f"yes ({limit})"
        else:
            budget = f"**MISS** ({limit})"
            findings.append(
                f"`{r['fault']}`: first seen {latency} ticks after the fault's start, by {r['monitor']} "
                f"(budget {limit})."
            )
        if "run ended early" in r["action"]:
            findings.append(
                f"`{r['fault']}`: the lockstep run ended at tick {r['controller_ticks']} ({r['stop_reason']}): "
                "the fault took the lockstep handshake with it, so its costs are not measured here."
            )
        spread = r["peak_force_spread_N"]
        if (
            spread is not None
            and base_spread
            and spread > 5 * base_spread
            and not r["channels_failed"]
            and r["failsafe_tick"] is None
            and not r["detected"].startswith("**no**")
        ):
            findings.append(
                f"`{r['fault']}`: no channel failed, but the peak force spread reached {_kn(spread)} kN "
                f"(fault-free {_kn(base_spread)} kN): {r['action']}."
            )
        if r["detected"].startswith("**no**"):
            findings.append(
                f"`{r['fault']}` ({r['kind']} on {r['target']}): not detected; worst tracking error "
                f"{_mrad(r['tracking_max_rad'])} mrad, peak force spread {_kn(r['peak_force_spread_N'])} kN."
            )
        elif r["detected"] == "counted only":
            findings.append(f"`{r['fault']}`: only counted as lost frames (E2E gap), no channel judged.")
        body.append(
            [
                "bus",
                r["fault"],
                r["target"],
                r["detected"],
                r["monitor"],
                f"{latency:.0f}" if latency is not None else "-",
                budget,
                r["action"],
                *costs,
            ]
        )
    header = [
        "class",
        "fault",
        "frames",
        "detected",
        "monitor (first)",
        "latency (ticks)",
        "within budget (ticks)",
        "action",
        "worst tracking error (mrad)",
        "peak force spread (kN)",
        "frames delivered - sent (fb / cmd)",
        "delivered, not read (fb / cmd)",
        "bus log frames / sent + read (controller · emulator)",
        "truth rows / ticks",
    ]
    return markdown_table(header, body), findings


def node_kill_table(rows: Sequence[dict[str, Any]]) -> str:
    """The node-kill rows (:func:`hil.campaign.node_kill.run_node_kills`), Markdown."""
    body = []
    for r in rows:
        lat = r["latency_ticks"]
        missing = r["emulator_ticks"] - r["truth_rows"]
        body.append(
            [
                "node",
                f"{r['victim']} killed x{r['kills']}",
                r["state"],
                f"{min(lat)}..{max(lat)}" if lat else "-",
                r["budget_ticks"],
                "yes" if r["within_budget"] else "**MISS**",
                f"{min(r['refused_per_restart'])}..{max(r['refused_per_restart'])}",
                f"{min(r['whole_again_ticks'])}..{max(r['whole_again_ticks'])}",
                f"{r['truth_rows']} / {r['emulator_ticks']} in {r['truth_files']} files ({missing} missing)",
            ]
        )
    return markdown_table(
        [
            "class",
            "fault",
            "the peer's documented state",
            "latency (ticks)",
            "budget (ticks)",
            "within budget",
            "frames refused per restart",
            "ticks until whole again",
            "truth rows / emulator ticks",
        ],
        body,
    )


def e2e_residual_table(rows: Sequence[dict[str, Any]]) -> str:
    """The E2E residual flood (:func:`hil.campaign.e2e_residual.run_e2e_residual`), measured beside expected."""
    body = []
    for r in rows:
        st = r["by_status"]
        n = r["frames"]
        crc = r["crc_pass_rig"]
        valid = crc - r["crc_pass_counter_15"]
        in_step = valid - r["valid_on_resync"]
        accepted_in_step = r["accepted"] - r["accepted_on_resync"]
        failed = ", ".join(f"{k}: {v}" for k, v in sorted(r["channels_failed_by_reason"].items())) or "none"
        reaction = (
            f"channels failed {sum(r['channels_failed_by_reason'].values())} times ({failed}); "
            f"{r['ticks_not_all_healthy']:,} of {r['ticks']:,} ticks with a channel not OK; "
            f"emulator fail-safe entries {r['emulator_failsafe_entries']}; "
            f"worst tracking error {r['worst_tracking_error_rad'] * 1e3:.2f} mrad"
        )
        body.append(
            [
                f"{r['target']} into the {r['receiver']}",
                f"{n:,}",
                f"{crc:,} (autosar-e2e: {r['crc_pass_reference']:,}); expected {n / 256:,.0f}",
                f"{r['crc_pass_counter_15']} (expected {crc / 16:.0f})",
                f"{accepted_in_step:,} of {in_step:,} (expected {in_step * 3 / 15:,.0f})",
                f"{r['accepted_on_resync']:,} of {r['valid_on_resync']:,}",
                f"{r['accepted']:,} (ok {st.get('ok', 0)}, skipped {st.get('skipped', 0)})",
                f"repeated {st.get('repeated', 0)}, wrong sequence {st.get('wrong_sequence', 0)}",
                ", ".join(f"{k} {v}" for k, v in r["genuine_rejected"].items()) or "0",
                reaction,
            ]
        )
    return markdown_table(
        [
            "flood",
            "random frames",
            "CRC right (1/256)",
            "of them counter 15, refused (1/16)",
            "accepted, receiver in step (3/15 of the valid counters)",
            "accepted while resynchronising (all)",
            "accepted in all (values used)",
            "CRC right, refused by the counter",
            "genuine frames refused after them",
            "what the rig did",
        ],
        body,
    )


def _design_line(scenario: str, law: str) -> str:
    """Law, gains, prefilter and command latency the campaign designed (the same design for every row)."""
    from hil.campaign.setup import rig_setup

    s = rig_setup(scenario, law, None)
    if s.design is None:
        return f"Law `{law}`: design refused ({s.refused})."
    st = s.design.settings
    k = f"k = diag({', '.join(f'{v:g}' for v in st.k_per_state)})" if st.k_per_state else f"k_s = {st.k_s:g}"
    h = "h from the parameter bound" if st.h_from_bound else f"h = {st.h:g} A"
    prefilter = f"{st.reference_tau_s * 1e3:g} ms first-order prefilter" if st.reference_tau_s else "no prefilter"
    return (
        f"Law `{law}` ({k}, {h}, boundary layer {st.boundary_layer:g}, integrator pole "
        f"{st.integrator_pole_rad_s:g} rad/s, spool pole {st.spool_pole_rad_s:g} rad/s, {prefilter}, "
        f"current limit {st.current_limit_A:g} A), command latency {st.command_latency_s * 1e6:.0f} us."
    )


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
    """The "Fault matrix" section of docs/results.md from a campaign results folder (``how``: how it was run):
    the scenario rows (offline), then the campaign's runs on the wire: bus faults, node kills, the E2E flood."""
    from hil.campaign.execute import read_wire_results
    from hil.campaign.results import load_results_campaign

    out = Path(out_dir)
    campaign = load_results_campaign(out)
    rows = read_rows(out)
    if not rows or all(r.get("feedback_lost_ticks") is None for r in rows):
        raise CampaignError(str(out), "", "no runs with the health monitor's metrics (run a fault matrix campaign)")
    wire = read_wire_results(out)
    bus_rows = [row for k, v in sorted(wire.items()) if v["kind"] == "bus" for row in v["rows"]]
    kill_rows = [row for k, v in sorted(wire.items()) if v["kind"] == "kill" for row in v["rows"]]
    process_rows = [row for k, v in sorted(wire.items()) if v["kind"] == "kill-process" for row in v["rows"]]
    e2e_rows = [row for k, v in sorted(wire.items()) if v["kind"] == "e2e" for row in v["rows"]]
    workers = sorted({r["worker"] for r in rows} | {v["worker"] for v in wire.values()})
    compute = sum(r["wall_s"] for r in rows) + sum(v["wall_s"] for v in wire.values())
    where = "a Dask cluster" if any(str(w).startswith("tcp://") for w in workers) else "this process"
    run_here = (["bus"] if bus_rows else []) + (["node"] if kill_rows else [])
    lines = [
        f"Made by `hil campaign run {campaign.name} --out {out}` ({len(workers)} worker(s) of {where}) and "
        f"`hil campaign report {out} --results-md <this file>`. {how}".rstrip()
        + "\n",
        f"Campaign `{campaign.name}`: {campaign.description}. {len(rows)} scenario runs"
        + (f", {len(bus_rows)} lockstep bus runs" if bus_rows else "")
        + (f", {sum(r['kills'] for r in kill_rows)} node kills" if kill_rows else "")
        + (f", {sum(r['frames'] for r in e2e_rows):,} random frames" if e2e_rows else "")
        + f"; law {', '.join(campaign.laws)}, scenario {', '.join(campaign.scenarios)} ({campaign.duration_s} s), "
        f"{compute:.1f} s of compute.\n",
        " ".join(_design_line(sc, law) for sc in campaign.scenarios[:1] for law in campaign.laws) + "\n",
        "### Actuator, sensor and channel-node faults\n",
        "Offline (`hil.sim.run_closed_loop`, the rig's `ChannelHealthMonitor` on the DBC's feedback schedule, "
        "1 kHz): the latency counts ticks from the fault's start to the first failed channel; the confirmation is "
        "the monitor's own (`HealthSettings`: feedback timeout, or `implausible_count` checks on the check's "
        "feedback frames); a latency above it is the time the fault took to push the check over its threshold. "
        "Tracking error and force spread are over the fault's window. Feedback lost counts ticks on which a "
        "channel's force or position did not reach the controller (offline there are no frames or logs to lose: "
        "those are counted in the bus and node-kill tables below).\n",
        fault_matrix(rows, run_here=run_here),
    ]
    if bus_rows:
        table, findings = bus_matrix(bus_rows)
        lines += [
            "### Bus faults (`hil fiu`, lockstep)\n",
            "Each `[[bus_fault]]` of the campaign is one `hil fiu` fault on the frame path of a lockstep run in one "
            "process (`hil.campaign.bus_runs`: controller and emulator on two in-process channels, the gateway "
            "between them on the lockstep clock, so each case is reproducible to the frame). Detection is the "
            "first tick, from the fault's start (a reorder logs its first action a tick later, when a "
            "frame overtakes the one it holds), at which the rig noticed it: a receiver "
            "classified a frame as not `ok` (the check named), the controller's health monitor moved a channel out "
            "of OK (suspect or failed), or the emulator went to fail-safe. Feedback crosses the gateway in one "
            "tick (feedback of tick k+1 passes in its tick k: 1 is its earliest latency), commands in the tick "
            "they are sent (0). The budget (issue 15): a lost, late or corrupted frame stream detected within 3 "
            "ticks; a fault that passes E2E (a value masquerade) is a plausibility monitor's, within its "
            "confirmation (as in the table above) + 1 tick across the gateway. Costs are from the fault's start "
            "(0.2 s) to the end of the run. The rig packs the three channels into one frame per message, so a "
            "frame fault hits every channel's feedback at once; the per-channel rows are the force masquerades. "
            "Frames: delivered by the gateway - sent by the node (feedback / commands: a drop removes, a "
            "duplicate or a flood adds); "
            "delivered, not read = the frames the receiving node never classified (the fault-free run's 1 command "
            "frame was delivered after the emulator's last read); bus log frames = what each "
            "node's bus log (candump text, as `--log` writes it) reads back, against the frames it sent and read, "
            "the lockstep handshake included.\n",
            table,
        ]
        if findings:
            lines.append("Findings on the bus:\n\n" + "".join(f"* {f}\n" for f in findings))
    if kill_rows:
        lines += [
            "### Node kills\n",
            "`hil.campaign.node_kill`: both nodes on one in-process channel, their own tick bodies driven tick by "
            "tick; a kill abandons a node between two ticks (no goodbye frame, no `finish`, its truth file as it "
            "was: what the peer sees of a SIGKILL), at seeded ticks 50..400 apart, then a fresh node restarts "
            "(fresh E2E counters). Latency: ticks from the last frame of the killed node to the peer's documented "
            "state (docs/architecture.md: the emulator's fail-safe after `failsafe_ticks`, the controller's "
            "feedback timeout after `timeout_ticks`, every channel commanded to damping). The vcan0 tier "
            "(`tests/vcan/test_kill_restart.py`) kills real processes with SIGKILL. Truth rows: each emulator's "
            "file, read back after its kill, against the ticks it ran (the period open at the kill has no row: it "
            "is written when the next tick closes it).\n",
            node_kill_table(kill_rows),
        ]
        for p in process_rows:
            rec = p["recordings_last_tick"]
            lines.append(
                f"A real process: `hil run` (both nodes in one process, realtime, telemetry to `.rrd` files) "
                f"SIGKILLed once its truth CSV had {p['truth_rows_at_kill']} rows (exit {p['returncode']}). "
                f"Read back afterwards: the truth CSV {p['truth_rows_readable']} complete rows to tick "
                f"{p['truth_last_tick']}, ticks "
                + ("increasing" if p["truth_ticks_increasing"] else "**not increasing**")
                + f" ({p['truth_tick_gaps']} gaps: ticks the realtime loop skipped on this loaded host have no row); "
                + ", ".join(
                    f"`{name}` readable to tick {tick}" if tick is not None else f"`{name}` **unreadable**"
                    for name, tick in rec.items()
                )
                + ". Both nodes die together, so no peer reacts: the reaction times are the in-process kills above.\n"
            )
    if e2e_rows:
        lines += [
            "### E2E residual risk, measured\n",
            "`hil.campaign.e2e_residual`: random 8-byte payloads under one protected identifier, "
            f"{e2e_rows[0]['frames_per_tick']} before each tick, into the closed loop (both nodes' own ticks back "
            "to back, the controller's health monitor with `auto_readmit`, so it keeps judging after a failure). "
            "Expected: a random CRC byte is right 1 time in 256; a counter 15 is refused (Profile 1 counts 0..14), "
            "and of the 15 valid counters 3 are 1..3 ahead of the receiver's last (accepted: ok, or skipped): "
            "1 in 5, if the receiver is in step. It is not always: a CRC-valid random frame with a counter "
            "too far ahead is refused as a wrong sequence and resets the receiver, and whichever CRC-valid frame "
            "comes next is accepted whatever its counter (counted apart: while resynchronising). The CRC passes "
            "are counted twice: by the rig's compiled kernels (a counter 15 added back) "
            "and by the `autosar-e2e` library on the same payloads. Random feedback frames also carry random "
            "fail-safe flags (FbForce's `FailSafe1..3`): the controller's status monitor fails a channel on "
            "those at once. The payloads are seeded, so the frame counts repeat to the frame; the nodes' ticks "
            "stamp frames with the wall clock (the emulator applies a command from its receive time), so the "
            "failures and the tracking error vary by a few per cent between runs.\n",
            e2e_residual_table(e2e_rows),
        ]
        base = next((r for r in bus_rows if r["kind"] == "none"), None)
        base_text = (
            f" (fault-free lockstep run: {_mrad(base['tracking_max_rad'])} mrad)"
            if base is not None and base["tracking_max_rad"] is not None
            else ""
        )
        for r in e2e_rows:
            failures = sum(r["channels_failed_by_reason"].values())
            reasons = ", ".join(f"'{k}': {v}" for k, v in sorted(r["channels_failed_by_reason"].items()))
            if r["receiver"] == "controller":
                lines.append(
                    f"Of the {r['accepted']:,} random {r['target']} frames the controller accepted, "
                    f"{r['accepted_with_fail_safe_flag']:,} carried at least one fail-safe flag; its channels failed "
                    f"{failures:,} times over the flood ({reasons or 'none'}); worst tracking error "
                    f"{r['worst_tracking_error_rad'] * 1e3:.2f} mrad{base_text}.\n"
                )
            else:
                lines.append(
                    f"Finding: the emulator judges commands by E2E only. It took the {r['accepted']:,} random "
                    f"{r['target']} frames it accepted as valid commands, and nothing on either node flagged them "
                    f"({failures} channel failures, {r['emulator_failsafe_entries']} fail-safe entries); the "
                    f"rudder's worst tracking error over the flood was {r['worst_tracking_error_rad'] * 1e3:.2f} "
                    f"mrad{base_text}.\n"
                )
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
