"""``hil campaign report DIR``: Markdown and PNG figures from a campaign's Parquet rows.

Writes ``DIR/report.md`` with ``DIR/img/*.png``: pass rate per law and fault case (table
and figure), the distributions of the peak and final force spreads per law and fault
case, and the worst runs, each with the command that replays it alone.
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


__all__ = ["pass_table", "replay_command", "worst_runs", "write_report"]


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
