"""``hil fuzz``: fuzzing at scale through both nodes, and coverage-guided fuzzing of the receive path.

``hil fuzz --frames N`` is a benchmark (not a unit test): N random and mutated frames
(:mod:`hil.fuzz.frames`) through both nodes' full ticks on the in-process bus
(:func:`hil.fuzz.rig.fuzz_rig`); it prints frames/s, the escaped exceptions and every
frame's classification per node, and exits 1 if an exception escaped or a frame went
unclassified. ``hil fuzz --atheris --runs R`` runs the coverage-guided fuzzer
(:mod:`hil.fuzz.receive_target`) in a child process and reports the coverage it reached.
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.node_cli import write_json


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "fuzz",
        help="random and mutated frames through both nodes (a benchmark); --atheris: coverage-guided",
        description="Send random and mutated CAN frames (bit flips, consistent-CRC masquerades, lengths 0..64, "
        "standard/extended, remote/error and FD flags, ID swaps, replays) through the controller's and the "
        "emulator's full ticks on the in-process bus; report frames/s, escaped exceptions and every frame's "
        "classification. With --atheris, run coverage-guided fuzzing of the receive path instead.",
    )
    parser.add_argument("--frames", type=int, default=100_000, help="fuzz frames to send (default 100000)")
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of the frame stream, or of libFuzzer (as seed + 1) (default 0)"
    )
    parser.add_argument("--per-tick", type=int, default=16, help="fuzz frames before each tick (1..48, default 16)")
    parser.add_argument("--json", type=Path, default=None, help="write the result here as JSON")
    parser.add_argument(
        "--markdown", action="store_true", help="also print the result as the Markdown of docs/results.md"
    )
    parser.add_argument("--atheris", action="store_true", help="coverage-guided fuzzing of the receive path instead")
    parser.add_argument("--runs", type=int, default=100_000, help="--atheris: inputs to run (default 100000)")
    parser.add_argument("--max-time", type=int, default=0, help="--atheris: stop after this many seconds (0: no)")
    parser.set_defaults(func=run)


def _machine() -> dict[str, Any]:
    """CPU model and the CPU steal over the run's lifetime so far (from /proc/stat), for any figure of speed."""
    model = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu_model": model, "cpu_count": os.cpu_count(), "load_average_1_5_min": os.getloadavg()[:2]}


def _cpu_times() -> list[int] | None:
    try:
        first = Path("/proc/stat").read_text().splitlines()[0].split()
    except (OSError, IndexError):
        return None
    return [int(x) for x in first[1:]]


def _steal(before: list[int] | None, after: list[int] | None) -> float | None:
    """Fraction of CPU time stolen by the hypervisor between two /proc/stat readings."""
    if before is None or after is None or len(before) < 8:
        return None
    delta = [b - a for a, b in zip(before, after, strict=True)]
    total = sum(delta[:8])
    return delta[7] / total if total > 0 else None


def run(args: argparse.Namespace) -> int:
    if args.atheris:
        return run_atheris(args)
    from hil.fuzz.rig import fuzz_rig

    if args.frames < 0:
        raise SystemExit("hil fuzz: --frames must be >= 0")
    before = _cpu_times()
    try:
        result = fuzz_rig(
            args.frames,
            seed=args.seed,
            frames_per_tick=args.per_tick,
            progress=lambda n: print(f"  ... {n} frames", file=sys.stderr, flush=True),
        )
    except ValueError as exc:
        raise SystemExit(f"hil fuzz: {exc}") from None
    machine = _machine() | {"steal_fraction": _steal(before, _cpu_times())}
    print(result.format())
    print(
        f"  machine: {machine['cpu_model']}, {machine['cpu_count']} CPUs, steal {_pct(machine['steal_fraction'])}, "
        f"load average {machine['load_average_1_5_min']}"
    )
    data = result.as_dict() | {"machine": machine}
    if args.json:
        write_json(args.json, data)
    if args.markdown:
        print(fuzz_markdown(data))
    return 0 if result.escaped == 0 and result.all_classified else 1


def _pct(x: float | None) -> str:
    return "not measured" if x is None else f"{100 * x:.1f} %"


def fuzz_markdown(data: dict[str, Any]) -> str:
    """The Fuzzing section's tables from a ``hil fuzz --json`` result."""
    nodes = data["nodes"]
    statuses = [s for s in nodes[0]["by_status"] if any(n["by_status"].get(s) for n in nodes)]
    lines = [
        f"`hil fuzz --frames {data['frames']} --seed {data['seed']} --per-tick {data['frames_per_tick']}`: "
        f"{data['frames']:,} frames through both nodes' full ticks in {data['wall_s']:.1f} s, "
        f"**{data['frames_per_s']:,.0f} frames/s**; escaped exceptions: **{data['escaped_exceptions']}**. "
        f"Machine: {data['machine']['cpu_model']}, {data['machine']['cpu_count']} CPUs, "
        f"steal {_pct(data['machine']['steal_fraction'])} over the run, load average (1, 5 min) "
        f"{', '.join(f'{x:.1f}' for x in data['machine']['load_average_1_5_min'])} at its end.",
        "",
        "Frames by classification (each node reads every fuzz frame; the counts add up to the frames sent):",
        "",
        "| node | classified | " + " | ".join(statuses) + " |",
        "| --- | ---: | " + " | ".join("---:" for _ in statuses) + " |",
    ]
    for n in nodes:
        lines.append(
            f"| {n['name']} | {n['classified']:,} | "
            + " | ".join(f"{n['by_status'].get(s, 0):,}" for s in statuses)
            + " |"
        )
    lines += ["", "Accepted fuzz frames (ok or skipped) by mutation:", "", "| mutation | made | "]
    lines[-1] += " | ".join(f"accepted by the {n['name']}" for n in nodes) + " |"
    lines.append("| --- | ---: | " + " | ".join("---:" for _ in nodes) + " |")
    for mutation, made in data["made"].items():
        accepted = [
            n["by_mutation"].get(mutation, {}).get("ok", 0) + n["by_mutation"].get(mutation, {}).get("skipped", 0)
            for n in nodes
        ]
        lines.append(f"| {mutation} | {made:,} | " + " | ".join(f"{a:,}" for a in accepted) + " |")
    lines += ["", "Accepted fuzz frames by the message they passed for (**bold**: a message the node acts on):", ""]
    for n in nodes:
        parts = [f"**{k} {v:,}**" if k in n["uses"] else f"{k} {v:,}" for k, v in n["accepted_by_message"].items()]
        lines.append(f"- {n['name']}: " + ", ".join(parts))
    lines += [
        "",
        "What the nodes did about it: "
        + "; ".join(f"{n['name']}: " + ", ".join(f"{k} {v}" for k, v in n["state"].items()) for n in nodes)
        + ".",
    ]
    return "\n".join(lines)


# ---------------------------------------------------------------------------- atheris


@dataclass
class AtherisRun:
    """What a coverage-guided run reported (libFuzzer's own counters)."""

    returncode: int
    runs: int
    seconds: float
    initial_cov: int | None
    final_cov: int | None
    final_features: int | None
    corpus: str
    statuses: list[str] = field(default_factory=list)
    """Classifications reached, in the order first reached."""
    crash: str = ""
    """The crash report (escaped exception or kernel/reference disagreement), if any."""

    def format(self) -> str:
        lines = [
            f"hil fuzz --atheris: {self.runs} inputs in {self.seconds:.1f} s, exit {self.returncode}",
            f"  coverage (libFuzzer edges of the instrumented hil modules): {self.initial_cov} at start -> "
            f"{self.final_cov} (features {self.final_features}, corpus {self.corpus})",
            f"  classifications reached: {', '.join(self.statuses)}",
        ]
        if self.crash:
            lines.append("  CRASH:\n" + self.crash)
        return "\n".join(lines)


_COV = re.compile(r"cov: (\d+) ft: (\d+) corp: (\S+)")


def atheris_run(runs: int, *, seed: int = 1, max_time_s: int = 0, timeout_s: float | None = None) -> AtherisRun:
    """Run :mod:`hil.fuzz.receive_target` for ``runs`` inputs in a child process and parse its report.

    The child runs with ``NUMBA_DISABLE_JIT=1`` (the kernels as Python, so their branches are
    covered) and libFuzzer's ``-seed`` (same seed and runs: the same inputs).
    """
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    cmd = [sys.executable, "-m", "hil.fuzz.receive_target", f"-runs={runs}", f"-seed={seed}", "-max_len=80"]
    if max_time_s > 0:
        cmd.append(f"-max_total_time={max_time_s}")
    started = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout_s, check=False)
    seconds = time.perf_counter() - started
    text = proc.stdout + proc.stderr
    covs = _COV.findall(text)
    done = re.search(r"Done (\d+) runs", text)
    statuses = re.findall(r"status reached: (\w+)", text)
    crash = ""
    if proc.returncode != 0:
        at = text.find("=== Uncaught Python exception")
        crash = text[at:] if at >= 0 else text[-3000:]
    return AtherisRun(
        returncode=proc.returncode,
        runs=int(done.group(1)) if done else 0,
        seconds=seconds,
        initial_cov=int(covs[0][0]) if covs else None,
        final_cov=int(covs[-1][0]) if covs else None,
        final_features=int(covs[-1][1]) if covs else None,
        corpus=covs[-1][2] if covs else "",
        statuses=statuses,
        crash=crash,
    )


def run_atheris(args: argparse.Namespace) -> int:
    # libFuzzer's -seed=0 means "pick one at random": seed S runs as libFuzzer seed S + 1.
    result = atheris_run(args.runs, seed=args.seed + 1, max_time_s=args.max_time)
    print(result.format())
    if args.json:
        write_json(args.json, result.__dict__ | {"machine": _machine()})
    return 0 if result.returncode == 0 else 1
