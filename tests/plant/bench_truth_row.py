"""Benchmark, not a test: what one truth row costs the emulator's tick, the CSV row of before against
the journal's record, side by side in alternating rounds of the same run. Prints numbers, asserts nothing.

    .venv/bin/python tests/plant/bench_truth_row.py [--rows N] [--rounds R] [--dir DIR]

``--dir``: where the files go (default a temporary folder; name a 9p or disk folder to see its cost).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from plant_emulator.truth import TRUTH_COLUMNS, TruthWriter


class CsvRowWriter:
    """The truth writer as it was before the journal (main at d042c3f): each row formatted with ``repr``
    and written as text with one unbuffered ``write``. Kept here only to measure against."""

    def __init__(self, path: Path) -> None:
        self._file = open(path, "wb", buffering=0)  # noqa: SIM115 - closed in close()
        self._file.write((",".join(TRUTH_COLUMNS) + "\n").encode("ascii"))

    def write_sample(
        self,
        tick: int,
        time_s: float,
        state_and_force: npt.NDArray[np.float64],
        current_A: npt.NDArray[np.float64],
        modes: Sequence[int],
        fail_safe: npt.NDArray[np.bool_],
        external_torque_Nm: float,
        command_age: int = 0,
    ) -> None:
        floats = [time_s, *state_and_force.tolist(), *current_A.tolist()]
        flags = ",".join(["1" if f else "0" for f in fail_safe.tolist()])
        line = (
            f"{tick},{','.join(map(repr, floats))},{','.join([str(m) for m in modes])},{flags},"
            f"{float(external_torque_Nm)!r},{command_age}\n"
        )
        self._file.write(line.encode("ascii"))

    def close(self) -> None:
        self._file.close()


def per_row_us(make: Callable[[Path], CsvRowWriter | TruthWriter], path: Path, rows: int) -> tuple[float, float]:
    """(microseconds per row while running, seconds of close) for ``rows`` rows of a plausible state."""
    rng = np.random.default_rng(1)
    state = rng.normal(size=(rows, 17)) * 1e-3
    current = rng.normal(size=(rows, 3)) * 1e-2
    fail_safe = np.zeros(3, dtype=bool)
    writer = make(path)
    started = time.perf_counter()
    for k in range(rows):
        writer.write_sample(k, k * 1e-3, state[k], current[k], (0, 0, 0), fail_safe, 12.5, 0)
    per_row = (time.perf_counter() - started) / rows * 1e6
    started = time.perf_counter()
    writer.close()
    return per_row, time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=20000)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--dir", type=Path, default=None)
    args = parser.parse_args()
    folder = args.dir or Path(tempfile.mkdtemp(prefix="truth-bench-"))
    folder.mkdir(parents=True, exist_ok=True)
    results: dict[str, list[tuple[float, float]]] = {"csv row (before)": [], "journal record": []}
    for k in range(args.rounds):
        order = list(results) if k % 2 == 0 else list(results)[::-1]
        for name in order:
            make = CsvRowWriter if name.startswith("csv") else TruthWriter
            path = folder / f"{k}-{name.split()[0]}.csv"
            results[name].append(per_row_us(make, path, args.rows))
            path.unlink()
    cpuinfo = Path("/proc/cpuinfo").read_text().splitlines()
    model = next((line.split(":", 1)[1].strip() for line in cpuinfo if line.startswith("model name")), "?")
    print(f"{args.rows} rows x {args.rounds} rounds (alternating) in {folder}; {model}; load {os.getloadavg()[0]:.2f}")
    for name, runs in results.items():
        rows_us = sorted(r for r, _ in runs)
        closes = sorted(c for _, c in runs)
        print(
            f"  {name:<17} per row: median {rows_us[len(rows_us) // 2]:6.2f} us (min {rows_us[0]:.2f}, max "
            f"{rows_us[-1]:.2f}); close: median {closes[len(closes) // 2] * 1e3:7.1f} ms"
        )


if __name__ == "__main__":
    main()
