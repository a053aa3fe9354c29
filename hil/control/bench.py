"""Per-tick cost of the laws: ``python -m hil.control.bench [ticks]`` prints p50/p99/max [us].

The budget at 1 kHz is p99 <= 200 us per tick in CPython (the runtime calls
``step()`` once per tick). Numbers depend on the machine and its load.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from hil.control.design import build_design
from hil.control.registry import LAW_NAMES, make_law, settings_for_law
from hil.params import RigParameters


def bench(ticks: int = 20_000) -> dict[str, tuple[float, float, float]]:
    """Time ``ticks`` calls of ``step()`` per law; return ``{law: (p50, p99, max)}`` in us."""
    params = RigParameters.paper()
    rng = np.random.default_rng(0)
    results = {}
    for name in LAW_NAMES:
        law = make_law(name, build_design(params, 1e-3, settings_for_law(name)))
        inp = law.inputs
        samples = np.empty(ticks)
        for k in range(ticks):
            inp.theta_ref_rad = 0.05
            inp.position_m[:] = 1e-3 + 1e-6 * rng.standard_normal(3)
            inp.force_N[:] = 100.0 * rng.standard_normal(3)
            inp.pressure_Pa[:] = np.nan if k % 4 else 1e5
            inp.spool_m[:] = np.nan
            t0 = time.perf_counter_ns()
            law.step(inp)
            samples[k] = (time.perf_counter_ns() - t0) * 1e-3
        results[name] = (
            float(np.percentile(samples, 50)),
            float(np.percentile(samples, 99)),
            float(samples.max()),
        )
    return results


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    ticks = int(args[0]) if args else 20_000
    for name, (p50, p99, worst) in bench(ticks).items():
        print(f"{name:16s} step(): p50 {p50:6.1f} us  p99 {p99:6.1f} us  max {worst:7.1f} us  ({ticks} ticks)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
