"""Plant-model benchmark: speed of one rig, of a batch, and against ``solve_ivp`` at matched accuracy.

Run ``hil bench plant [--json PATH]`` (or ``python -m plant_emulator.bench``).  Prints, in
alternating rounds of one run (the machine is shared: only side-by-side ratios compare):

* real-time factor of one rig (simulated s / wall s) stepping 1 ms control periods at the
  default 100 us substep, compiled and numpy reference (:mod:`plant_emulator.reference`);
* batch throughput (rig-seconds per wall second) for 1000 rigs alike and for rigs that all
  differ, compiled and reference;
* the machine's arithmetic peak (a numpy float64 matmul) and each throughput as GFLOP/s
  (:data:`FLOPS_PER_SUBSTEP` per rig substep) and as a fraction of that peak;
* cold start (empty numba cache) and warm start (cache hit) of the kernels, native and with
  ``NUMBA_CPU_NAME=generic`` (the portable cache), and the speed of both builds;
* accuracy of the model (normalised RMS error of forces and angle against a
  tight LSODA reference) on a current sine sweep, and the wall time of
  ``solve_ivp`` at the tolerance giving about the same error: the speed ratio.

The machine is shared: the 1-minute load average is printed with the numbers.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from hil.arrays import FloatArray
from hil.params import N_CHANNELS, RigParameters

from .batch import PARALLEL_MIN_RIGS, BatchPlant
from .model import (
    N_STATES,
    POSITION,
    STATE_SCALES,
    THETA,
    ChannelMode,
    Plant,
    channel_config,
    derivatives,
    linear_part,
)


def forces_and_angle(params: RigParameters, z: FloatArray) -> FloatArray:
    """``[F_1, F_2, F_3, theta]`` of a state vector (or of rows of states)."""
    K = np.array([c.stiffness for c in params.channels])
    z2 = np.atleast_2d(z)
    out = np.column_stack([K * (z2[:, POSITION] - params.rudder.lever_arm * z2[:, THETA : THETA + 1]), z2[:, THETA]])
    result: FloatArray = out if np.ndim(z) == 2 else out[0]
    return result


def reference_run(
    params: RigParameters,
    currents_A: FloatArray,
    hold_s: float,
    *,
    rtol: float = 1e-8,
    method: str = "LSODA",
    load_torque_Nm: float = 0.0,
    z0: FloatArray | None = None,
) -> FloatArray:
    """Integrate :func:`plant_emulator.model.derivatives` with ``solve_ivp``, currents held per interval.

    Parameters
    ----------
    params : RigParameters
    currents_A : ndarray, shape (n, 3)
        Current held over each interval ``[k hold, (k+1) hold)`` [A].
    hold_s : float
        Interval [s].
    rtol : float
        Relative tolerance; the absolute tolerance is ``rtol * 1e-2 * STATE_SCALES``.
    method : str
        ``solve_ivp`` method (LSODA or Radau; the linear part is passed as Jacobian).
    load_torque_Nm : float
        Constant external torque [N m].
    z0 : ndarray or None
        Initial state (default: rest at 0).

    Returns
    -------
    ndarray, shape (n, 14)
        State at the end of each interval.
    """
    A, _, _ = linear_part(params, channel_config([ChannelMode.ACTIVE] * N_CHANNELS, [False] * N_CHANNELS))
    z = np.zeros(N_STATES) if z0 is None else np.array(z0, dtype=float)
    atol = rtol * 1e-2 * STATE_SCALES
    out = np.empty((len(currents_A), N_STATES))
    for k, current in enumerate(np.asarray(currents_A, dtype=float)):
        sol = solve_ivp(
            lambda t, y, c=current: derivatives(y, c, load_torque_Nm, params),
            (k * hold_s, (k + 1) * hold_s),
            z,
            method=method,
            rtol=rtol,
            atol=atol,
            jac=lambda t, y: A,
        )
        if not sol.success:
            raise RuntimeError(f"reference solve failed at interval {k}: {sol.message}")
        z = sol.y[:, -1]
        out[k] = z
    return out


def plant_run(params: RigParameters, currents_A: FloatArray, hold_s: float, substep_s: float = 1e-4) -> FloatArray:
    """The model's states at the end of each hold interval (same input as :func:`reference_run`)."""
    plant = Plant(params, substep_s=substep_s)
    out = np.empty((len(currents_A), N_STATES))
    for k, current in enumerate(np.asarray(currents_A, dtype=float)):
        plant.step(current, hold_s)
        out[k] = plant.state_vector()
    return out


def normalised_rms_error(params: RigParameters, states: FloatArray, reference: FloatArray) -> FloatArray:
    """``RMS(err) / RMS(reference)`` of ``[F_1, F_2, F_3, theta]``."""
    y = forces_and_angle(params, states)
    y_ref = forces_and_angle(params, reference)
    nrms: FloatArray = np.sqrt(np.mean((y - y_ref) ** 2, axis=0)) / np.sqrt(np.mean(y_ref**2, axis=0))
    return nrms


def sweep_currents(duration_s: float, hold_s: float, amplitude_A: float = 0.02) -> FloatArray:
    """A 2 -> 50 Hz linear chirp of currents, slightly different per channel, sampled per hold interval."""
    t = np.arange(round(duration_s / hold_s)) * hold_s
    f0, f1 = 2.0, 50.0
    phase = 2.0 * np.pi * (f0 * t + 0.5 * (f1 - f0) / duration_s * t * t)
    result: FloatArray = amplitude_A * np.sin(phase)[:, None] * np.array([1.0, 1.05, 0.95])
    return result


#: FLOPs of one substep of one rig: the 14 x 24 matrix-vector product, a multiply-add counted as two
#: (the orifice correction's 3 square roots and a dozen other operations are not counted).
FLOPS_PER_SUBSTEP = 2 * N_STATES * 24
#: Bytes a substep of a group stepped by one dgemm moves per rig: reads the 24-row, writes the 14-row
#: column of the ping-pong buffer (the 14 x 24 matrix is shared and stays in cache).
GEMM_BYTES_PER_RIG_SUBSTEP = 8 * (24 + N_STATES)
#: Bytes of substep matrices per rig of its own configuration (two 14 x 24 ping-pong matrices), read once
#: per step call and reused over its substeps.
OWN_MATRIX_BYTES_PER_RIG = 2 * 8 * N_STATES * 24

FLOORS = {"single_rig_realtime_factor": 200.0, "batch_fraction_of_peak": 0.5, "batch_speedup": 10.0}


def cpu_model() -> str:
    """The CPU model name of this machine (``/proc/cpuinfo``), or the platform's processor string."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform

    return platform.processor() or "unknown"


def _cpu_ticks() -> tuple[int, int]:
    """(all, steal) jiffies of the machine so far (``/proc/stat``; (0, 0) where there is none)."""
    try:
        with open("/proc/stat", encoding="utf-8") as fh:
            fields = [int(x) for x in fh.readline().split()[1:]]
    except (OSError, ValueError):
        return 0, 0
    return sum(fields[:8]), fields[7] if len(fields) > 7 else 0


class _Clock:
    """Wall time and this process's CPU time (all threads) of a block: ``with _Clock() as c: ...``."""

    def __enter__(self) -> _Clock:
        self._wall, self._cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc: object) -> None:
        self.wall_s = time.perf_counter() - self._wall
        self.cpu_s = max(time.process_time() - self._cpu, 1e-9)


def matmul_gflops(size: int = 512, repeats: int = 5) -> tuple[float, float]:
    """GFLOP per wall second and per CPU second of a ``size x size`` float64 numpy matmul (all BLAS
    threads), best of ``repeats``: the machine's arithmetic peak (short products, so that a busy
    machine's preemption misses some).  Per CPU second it is the peak of one core."""
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((size, size)), rng.standard_normal((size, size))
    out = np.empty((size, size))
    np.matmul(a, b, out=out)
    wall, cpu = math.inf, math.inf
    for _ in range(repeats):
        with _Clock() as c:
            np.matmul(a, b, out=out)
        wall, cpu = min(wall, c.wall_s), min(cpu, c.cpu_s)
    return 2.0 * size**3 / wall / 1e9, 2.0 * size**3 / cpu / 1e9


def one_core_peak_gflops(rounds: int = 3) -> float:
    """GFLOP/s of the float64 matmul on one BLAS thread (a child process with ``OPENBLAS_NUM_THREADS=1``):
    the arithmetic peak of one core, for what is measured per CPU second."""
    import subprocess
    import sys

    code = "from plant_emulator.bench import matmul_gflops; print(max(matmul_gflops()[0] for _ in range(ROUNDS)))"
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    out = subprocess.run(
        [sys.executable, "-c", code.replace("ROUNDS", str(rounds))],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    )
    return float(out.stdout.strip().splitlines()[-1])


def _periods(seconds: float) -> FloatArray:
    n = round(seconds / 1e-3)
    result: FloatArray = np.array([0.01, 0.011, 0.009]) * np.sin(np.arange(n) * 1e-3 * 20.0)[:, None]
    return result


def _single_round(plant: Plant, currents: FloatArray) -> tuple[float, float]:
    """Real-time factor (simulated s per wall s, per CPU s) of stepping ``plant`` one 1 ms period per row of
    ``currents`` (as the emulator does)."""
    with _Clock() as c:
        for current in currents:
            plant.step(current, 1e-3)
    return len(currents) * 1e-3 / c.wall_s, len(currents) * 1e-3 / c.cpu_s


def _batch_round(batch: BatchPlant, steps: int) -> tuple[float, float]:
    """Rig-seconds per wall second and per CPU second of ``steps`` 1 ms periods of ``batch``."""
    current = np.full((batch.n_rigs, N_CHANNELS), 0.01)
    with _Clock() as c:
        for _ in range(steps):
            batch.step(current, 1e-3)
    return batch.n_rigs * steps * 1e-3 / c.wall_s, batch.n_rigs * steps * 1e-3 / c.cpu_s


def _time_single(seconds: float, repeats: int) -> list[float]:
    """Real-time factors of ``repeats`` runs of ``seconds`` each of the compiled plant (1 ms periods)."""
    plant = Plant(RigParameters.paper())
    currents = _periods(seconds)
    _single_round(plant, currents[:50])
    return [_single_round(plant, currents)[0] for _ in range(repeats)]


def _time_batch(n_rigs: int, seconds: float, repeats: int) -> list[float]:
    """Rig-seconds per wall second of ``repeats`` runs of ``seconds`` each of the compiled batch."""
    batch = BatchPlant([RigParameters.paper()] * n_rigs)
    _batch_round(batch, 1)
    return [_batch_round(batch, round(seconds / 1e-3))[0] for _ in range(repeats)]


def _gemm_round(n_rigs: int, steps: int) -> tuple[float, float]:
    """Rig-seconds per wall second of the substeps' matrix products alone (numpy matmul, 14 x 24 by
    24 x n_rigs, 10 per 1 ms step): the bound of any batch that steps rigs alike with one product a substep."""
    rng = np.random.default_rng(1)
    m, rows, out = rng.standard_normal((N_STATES, 24)), rng.standard_normal((24, n_rigs)), np.empty((N_STATES, n_rigs))
    with _Clock() as c:
        for _ in range(10 * steps):
            np.matmul(m, rows, out=out)
    return n_rigs * steps * 1e-3 / c.wall_s, n_rigs * steps * 1e-3 / c.cpu_s


def mismatched_rigs(n_rigs: int) -> list[RigParameters]:
    """``n_rigs`` rigs that all differ (a Monte-Carlo spread of flow gain and stiffness): no two share a matrix."""
    rng = np.random.default_rng(7)
    base = RigParameters.paper()
    rigs = []
    for _ in range(n_rigs):
        p = base
        for ch in range(N_CHANNELS):
            c = base.channels[ch]
            p = p.with_channel(
                ch,
                kqx=c.kqx * (1 + 0.05 * rng.standard_normal()),
                stiffness=c.stiffness * (1 + 0.05 * rng.standard_normal()),
            )
        rigs.append(p)
    return rigs


def side_by_side(seconds: float, n_rigs: int, batch_seconds: float, repeats: int, n_mismatched: int) -> dict[str, Any]:
    """Compiled plants against the numpy reference and the matmul peak, in alternating rounds of one run.

    Every round times, in turn: one rig (compiled, then reference), the batch of ``n_rigs`` alike
    (compiled, reference), the batch of ``n_mismatched`` all different (compiled, reference), and a
    numpy matmul.  Best and median of each, and the median of the per-round ratios.
    """
    from .reference import ReferenceBatchPlant, ReferencePlant

    params = RigParameters.paper()
    single, single_ref = Plant(params), ReferencePlant(params)
    currents = _periods(seconds)
    batch, batch_ref = BatchPlant([params] * n_rigs), ReferenceBatchPlant([params] * n_rigs)
    spread = mismatched_rigs(n_mismatched)
    mixed, mixed_ref = BatchPlant(spread), ReferenceBatchPlant(spread)
    steps = max(1, round(batch_seconds / 1e-3))
    for plant in (single, single_ref):
        _single_round(plant, currents[:50])
    for b in (batch, batch_ref, mixed, mixed_ref):
        _batch_round(b, 2)
    names = ("single", "single_ref", "batch", "batch_ref", "mixed", "mixed_ref", "gemm", "peak")
    runs: dict[str, list[float]] = {k: [] for k in names}
    runs_cpu: dict[str, list[float]] = {k: [] for k in names}
    all0, steal0 = _cpu_ticks()
    for _ in range(repeats):
        for name, (wall, cpu) in (
            ("single", _single_round(single, currents)),
            ("single_ref", _single_round(single_ref, currents)),
            ("batch", _batch_round(batch, steps)),
            ("batch_ref", _batch_round(batch_ref, steps)),
            ("mixed", _batch_round(mixed, steps)),
            ("mixed_ref", _batch_round(mixed_ref, steps)),
            ("gemm", _gemm_round(n_rigs, steps)),
            ("peak", matmul_gflops()),
        ):
            runs[name].append(wall)
            runs_cpu[name].append(cpu)
    all1, steal1 = _cpu_ticks()

    def ratio(a: str, b: str, r: dict[str, list[float]] = runs) -> float:
        return float(np.median(np.array(r[a]) / np.array(r[b])))

    peak = max(runs["peak"])
    flops_per_rig_second = FLOPS_PER_SUBSTEP / single.substep_s  # FLOPs of one simulated second of one rig
    gflops = {k: max(runs[k]) * flops_per_rig_second / 1e9 for k in runs if k != "peak"}
    peak_cpu = max(max(runs_cpu["peak"]), one_core_peak_gflops())
    gflops_cpu = {k: max(runs_cpu[k]) * flops_per_rig_second / 1e9 for k in runs if k != "peak"}
    return {
        "runs": runs,
        "runs_per_cpu_second": runs_cpu,
        "best_per_cpu_second": {k: max(v) for k, v in runs_cpu.items()},
        "speedup_per_cpu_second": {
            "single": ratio("single", "single_ref", runs_cpu),
            "batch": ratio("batch", "batch_ref", runs_cpu),
            "mixed": ratio("mixed", "mixed_ref", runs_cpu),
        },
        "gflops_per_cpu_second": gflops_cpu,
        "peak_gflops_per_cpu_second": peak_cpu,
        "fraction_of_peak_per_cpu_second": {k: v / peak_cpu for k, v in gflops_cpu.items()},
        "best": {k: max(v) for k, v in runs.items()},
        "median": {k: float(np.median(v)) for k, v in runs.items()},
        "speedup": {
            "single": ratio("single", "single_ref"),
            "batch": ratio("batch", "batch_ref"),
            "mixed": ratio("mixed", "mixed_ref"),
            "batch_of_gemm_alone": ratio("batch", "gemm"),
            "bound_gemm_over_reference": ratio("gemm", "batch_ref"),
        },
        "gflops": gflops,
        "peak_gflops": peak,
        "fraction_of_peak": {k: v / peak for k, v in gflops.items()},
        "batch_fraction_of_peak_per_round": float(
            np.median(np.array(runs["batch"]) * flops_per_rig_second / 1e9 / np.array(runs["peak"]))
        ),
        "steal_fraction": (steal1 - steal0) / (all1 - all0) if all1 > all0 else None,
    }


_STARTUP_CHILD = """
import json, time
t0 = time.perf_counter()
import hil.jit
from plant_emulator import kernels
import plant_emulator.batch, plant_emulator.model
t1 = time.perf_counter()
took = hil.jit.warm_up()
t2 = time.perf_counter()
ks = [kernels.plant_step, kernels.batch_substeps, kernels.rig_substeps, kernels.orifice_correction]
out = {"import_s": t1 - t0, "warm_up_s": t2 - t1,
       "cache_hits": sum(sum(k.stats.cache_hits.values()) for k in ks),
       "cache_misses": sum(sum(k.stats.cache_misses.values()) for k in ks)}
if SPEED:
    from plant_emulator.bench import _time_batch, _time_single
    out["single_rig_realtime_factor"] = max(_time_single(0.2, 5))
    out["batch_rig_seconds_per_second"] = max(_time_batch(1000, 0.02, 5))
print(json.dumps(out))
"""


def _child(env_extra: dict[str, str], speed: bool) -> dict[str, Any]:
    import subprocess
    import sys

    env = {**os.environ, **env_extra}
    code = _STARTUP_CHILD.replace("SPEED", "True" if speed else "False")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True, timeout=900)
    result: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def startup(speed_rounds: int = 2) -> dict[str, Any]:
    """Cold start (empty numba cache) and warm start (cache hit) of the kernels, native and ``NUMBA_CPU_NAME=generic``.

    Each start is a fresh interpreter with its own ``NUMBA_CACHE_DIR``; ``warm_up_s`` is the time of
    :func:`hil.jit.warm_up` (compile, or load from the cache).  The generic cache is then loaded by
    another process with the same environment, which must hit the cache (``cache_misses`` 0), and
    both builds are timed in alternating child processes.
    """
    import shutil
    import tempfile

    dirs = {name: tempfile.mkdtemp(prefix=f"numba-{name}-") for name in ("native", "generic")}
    envs = {
        "native": {"NUMBA_CACHE_DIR": dirs["native"]},
        "generic": {"NUMBA_CACHE_DIR": dirs["generic"], "NUMBA_CPU_NAME": "generic"},
    }
    try:
        result: dict[str, Any] = {}
        for name, env in envs.items():
            result[name] = {"cold": _child(env, speed=False), "warm": _child(env, speed=False)}
        speed: dict[str, list[dict[str, Any]]] = {"native": [], "generic": []}
        for _ in range(speed_rounds):
            for name, env in envs.items():
                speed[name].append(_child(env, speed=True))
        for name in envs:
            result[name]["single_rig_realtime_factor"] = max(r["single_rig_realtime_factor"] for r in speed[name])
            result[name]["batch_rig_seconds_per_second"] = max(r["batch_rig_seconds_per_second"] for r in speed[name])
            result[name]["speed_run_cache_misses"] = sum(r["cache_misses"] for r in speed[name])
        return result
    finally:
        for d in dirs.values():
            shutil.rmtree(d, ignore_errors=True)


def _matched_accuracy(duration_s: float) -> dict[str, Any]:
    params = RigParameters.paper()
    hold = 1e-3
    currents = sweep_currents(duration_s, hold)
    truth = reference_run(params, currents, hold, rtol=1e-10)
    t0 = time.perf_counter()
    ours = plant_run(params, currents, hold)
    wall_ours = time.perf_counter() - t0
    err_ours = float(normalised_rms_error(params, ours, truth).max())
    rows = []
    for rtol in (1e-4, 1e-5, 1e-6, 1e-7, 1e-8):
        t0 = time.perf_counter()
        ref = reference_run(params, currents, hold, rtol=rtol)
        wall = time.perf_counter() - t0
        rows.append({"rtol": rtol, "error": float(normalised_rms_error(params, ref, truth).max()), "wall_s": wall})
    matched = next((r for r in rows if r["error"] <= err_ours), rows[-1])
    return {
        "duration_s": duration_s,
        "model_error": err_ours,
        "model_wall_s": wall_ours,
        "reference": rows,
        "matched_rtol": matched["rtol"],
        "matched_error": matched["error"],
        "matched_wall_s": matched["wall_s"],
        "speed_ratio": matched["wall_s"] / wall_ours,
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark and print the numbers (``--json PATH`` also writes them)."""
    parser = argparse.ArgumentParser(prog="plant-bench", description=__doc__.splitlines()[0])
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON to PATH")
    parser.add_argument("--seconds", type=float, default=0.2, help="simulated seconds per one-rig timing round")
    parser.add_argument("--rigs", type=int, default=1000, help="rigs in the batch timing")
    parser.add_argument(
        "--mismatched-rigs",
        type=int,
        default=200,
        help="rigs in the batch of rigs that all differ (each its own matrices)",
    )
    parser.add_argument("--batch-seconds", type=float, default=0.02, help="simulated seconds per batch timing round")
    parser.add_argument("--repeats", type=int, default=7, help="alternating timing rounds (best and median printed)")
    parser.add_argument("--sweep-seconds", type=float, default=0.1, help="length of the accuracy sweep")
    parser.add_argument(
        "--no-startup",
        action="store_true",
        help="skip the cold/warm start and NUMBA_CPU_NAME=generic measurements (child processes)",
    )
    args = parser.parse_args(argv)

    import hil.jit

    load_before = os.getloadavg()[0]
    warm = hil.jit.warm_up()
    print(f"CPU: {cpu_model()}, {os.cpu_count()} cores; kernels warmed up in {sum(warm.values()):.2f} s")
    sbs = side_by_side(args.seconds, args.rigs, args.batch_seconds, args.repeats, args.mismatched_rigs)
    best, med, speed, frac = sbs["best"], sbs["median"], sbs["speedup"], sbs["fraction_of_peak"]
    steal = sbs["steal_fraction"]
    print(
        f"{args.repeats} alternating rounds, CPU steal {100 * steal:.1f} %"
        if steal is not None
        else f"{args.repeats} alternating rounds (steal not reported)"
    )
    print(
        f"arithmetic peak (numpy float64 matmul, all BLAS threads): {sbs['peak_gflops']:.1f} GFLOP/s best, "
        f"{med['peak']:.1f} median; {FLOPS_PER_SUBSTEP} FLOPs per rig substep (14 x 24 matrix-vector)"
    )
    print(
        f"one rig, 100 us substeps, 1 ms periods: {best['single']:.0f}x real time best, {med['single']:.0f}x median "
        f"(floor {FLOORS['single_rig_realtime_factor']:.0f}x); reference {best['single_ref']:.1f}x: "
        f"{speed['single']:.1f}x faster; {sbs['gflops']['single']:.2f} GFLOP/s = "
        f"{100 * frac['single']:.1f} % of peak"
    )
    print(
        f"batch of {args.rigs} rigs alike: {best['batch']:.0f} rig-s/s best, {med['batch']:.0f} median; reference "
        f"{best['batch_ref']:.0f}: {speed['batch']:.1f}x faster (floor {FLOORS['batch_speedup']:.0f}x); "
        f"{sbs['gflops']['batch']:.1f} GFLOP/s = {100 * frac['batch']:.0f} % of peak "
        f"(floor {100 * FLOORS['batch_fraction_of_peak']:.0f} %; {GEMM_BYTES_PER_RIG_SUBSTEP / FLOPS_PER_SUBSTEP:.2f}"
        f" bytes per FLOP through the dgemm)"
    )
    print(
        f"  the same matrix products alone (numpy matmul 14 x 24 by 24 x {args.rigs}): {best['gemm']:.0f} rig-s/s = "
        f"{100 * frac['gemm']:.0f} % of peak; the batch runs at {100 * speed['batch_of_gemm_alone']:.0f} % of that, "
        f"and no batch that keeps them can beat the reference by more than {speed['bound_gemm_over_reference']:.1f}x"
    )
    print(
        f"batch of {args.mismatched_rigs} rigs all different: {best['mixed']:.0f} rig-s/s best; reference "
        f"{best['mixed_ref']:.0f}: {speed['mixed']:.1f}x faster; {sbs['gflops']['mixed']:.1f} GFLOP/s = "
        f"{100 * frac['mixed']:.0f} % of peak (scalar code, {OWN_MATRIX_BYTES_PER_RIG} B of matrices per rig)"
    )
    bc, sc, fc = sbs["best_per_cpu_second"], sbs["speedup_per_cpu_second"], sbs["fraction_of_peak_per_cpu_second"]
    print(
        f"per CPU second (this process, all threads; what other tenants do not change): one-core peak "
        f"{sbs['peak_gflops_per_cpu_second']:.1f} GFLOP/s; one rig {bc['single']:.0f}x ({sc['single']:.1f}x the "
        f"reference, {100 * fc['single']:.0f} % of peak); batch {bc['batch']:.0f} rig-s ({sc['batch']:.1f}x, "
        f"{100 * fc['batch']:.0f} %; products alone {100 * fc['gemm']:.0f} %); all different {bc['mixed']:.0f} "
        f"rig-s ({sc['mixed']:.1f}x, {100 * fc['mixed']:.0f} %)"
    )
    start: dict[str, Any] | None = None
    if not args.no_startup:
        start = startup()
        for name in ("native", "generic"):
            r = start[name]
            print(
                f"start, {name} build: cold {r['cold']['warm_up_s']:.1f} s (compile, {r['cold']['cache_misses']} "
                f"misses), warm {r['warm']['warm_up_s']:.2f} s ({r['warm']['cache_hits']} hits, "
                f"{r['warm']['cache_misses']} misses), imports {r['warm']['import_s']:.1f} s; "
                f"one rig {r['single_rig_realtime_factor']:.0f}x, "
                f"batch {r['batch_rig_seconds_per_second']:.0f} rig-s/s"
            )
    acc = _matched_accuracy(args.sweep_seconds)
    print(
        f"sine sweep {acc['duration_s']} s (1 ms ZOH currents): model error {acc['model_error']:.2e} "
        f"(max normalised RMS of F1..F3, theta vs LSODA rtol 1e-10) in {acc['model_wall_s'] * 1e3:.1f} ms"
    )
    for row in acc["reference"]:
        print(f"  solve_ivp LSODA rtol {row['rtol']:.0e}: error {row['error']:.2e}, {row['wall_s'] * 1e3:.0f} ms")
    print(
        f"matched accuracy: LSODA rtol {acc['matched_rtol']:.0e} ({acc['matched_error']:.2e}) takes "
        f"{acc['speed_ratio']:.0f}x longer than the model"
    )
    load_after = os.getloadavg()[0]
    print(f"load average (1 min) before/after: {load_before:.2f} / {load_after:.2f} on {os.cpu_count()} cores")
    if args.json:
        met = {
            "single_rig_realtime_factor": best["single"] >= FLOORS["single_rig_realtime_factor"],
            "batch_fraction_of_peak": frac["batch"] >= FLOORS["batch_fraction_of_peak"],
            "batch_speedup": speed["batch"] >= FLOORS["batch_speedup"],
        }
        result = {
            "single_rig_realtime_factor": best["single"],
            "single_rig_realtime_factor_runs": sbs["runs"]["single"],
            "single_rig_reference_realtime_factor": best["single_ref"],
            "single_rig_speedup": speed["single"],
            "batch_rigs": args.rigs,
            "batch_threads": len(BatchPlant([RigParameters.paper()] * PARALLEL_MIN_RIGS)._parts),
            "batch_command_latency_substeps": BatchPlant([RigParameters.paper()]).command_latency_substeps,
            "batch_rig_seconds_per_second": best["batch"],
            "batch_rig_seconds_per_second_runs": sbs["runs"]["batch"],
            "batch_reference_rig_seconds_per_second": best["batch_ref"],
            "batch_speedup": speed["batch"],
            "batch_gemm_alone_rig_seconds_per_second": best["gemm"],
            "batch_fraction_of_gemm_alone": speed["batch_of_gemm_alone"],
            "batch_speedup_bound_gemm_over_reference": speed["bound_gemm_over_reference"],
            "mismatched_batch_rigs": args.mismatched_rigs,
            "mismatched_batch_rig_seconds_per_second": best["mixed"],
            "mismatched_batch_reference_rig_seconds_per_second": best["mixed_ref"],
            "mismatched_batch_speedup": speed["mixed"],
            "flops_per_substep": FLOPS_PER_SUBSTEP,
            "arithmetic_peak_gflops": sbs["peak_gflops"],
            "arithmetic_peak_gflops_runs": sbs["runs"]["peak"],
            "gflops": sbs["gflops"],
            "fraction_of_peak": frac,
            "batch_fraction_of_peak": frac["batch"],
            "batch_fraction_of_peak_per_round": sbs["batch_fraction_of_peak_per_round"],
            "gemm_bytes_per_flop": GEMM_BYTES_PER_RIG_SUBSTEP / FLOPS_PER_SUBSTEP,
            "floors": FLOORS,
            "floors_met": met,
            "runs": sbs["runs"],
            "per_cpu_second": {
                k: sbs[k]
                for k in (
                    "runs_per_cpu_second",
                    "best_per_cpu_second",
                    "speedup_per_cpu_second",
                    "gflops_per_cpu_second",
                    "peak_gflops_per_cpu_second",
                    "fraction_of_peak_per_cpu_second",
                )
            },
            "startup": start,
            "accuracy": acc,
            "steal_fraction": steal,
            "cpu_model": cpu_model(),
            "load_average": [load_before, load_after],
            "cpu_count": os.cpu_count(),
        }
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(result, fh, indent=2)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
