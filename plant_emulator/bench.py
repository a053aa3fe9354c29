"""Plant-model benchmark: speed of one rig, of a batch, and against ``solve_ivp`` at matched accuracy.

Run ``python -m plant_emulator.bench [--json PATH]`` (the lead wires ``hil bench plant`` to
:func:`main`).  Prints:

* real-time factor of one rig (simulated s / wall s) stepping 1 ms control periods
  at the default 100 us substep;
* batch throughput (rig-seconds per wall second) for 1000 rigs;
* accuracy of the model (normalised RMS error of forces and angle against a
  tight LSODA reference) on a current sine sweep, and the wall time of
  ``solve_ivp`` at the tolerance giving about the same error: the speed ratio.

The machine is shared: the 1-minute load average is printed with the numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from hil.params import N_CHANNELS, RigParameters

from .batch import BatchPlant
from .model import (
    N_STATES,
    POSITION,
    STATE_SCALES,
    THETA,
    ChannelMode,
    FloatArray,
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


def _time_single(seconds: float, repeats: int) -> list[float]:
    """Real-time factors of ``repeats`` runs of ``seconds`` each (1 ms periods, new current each)."""
    plant = Plant(RigParameters.paper())
    current = np.array([0.01, 0.011, 0.009])
    for _ in range(50):  # warm-up (matrices, caches)
        plant.step(current, 1e-3)
    n = round(seconds / 1e-3)
    currents = current * np.sin(np.arange(n) * 1e-3 * 20.0)[:, None]
    factors = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for k in range(n):
            plant.step(currents[k], 1e-3)
        factors.append(seconds / (time.perf_counter() - t0))
    return factors


def _time_batch(n_rigs: int, seconds: float, repeats: int) -> list[float]:
    """Rig-seconds per wall second of ``repeats`` runs of ``seconds`` each."""
    batch = BatchPlant([RigParameters.paper()] * n_rigs)
    current = np.full((n_rigs, N_CHANNELS), 0.01)
    batch.step(current, 1e-3)
    n = round(seconds / 1e-3)
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            batch.step(current, 1e-3)
        rates.append(n_rigs * seconds / (time.perf_counter() - t0))
    return rates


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
    parser.add_argument("--seconds", type=float, default=0.5, help="simulated seconds per one-rig timing run")
    parser.add_argument("--rigs", type=int, default=1000, help="rigs in the batch timing")
    parser.add_argument("--batch-seconds", type=float, default=0.05, help="simulated seconds per batch timing run")
    parser.add_argument("--repeats", type=int, default=5, help="timing runs (best and median are printed)")
    parser.add_argument("--sweep-seconds", type=float, default=0.1, help="length of the accuracy sweep")
    args = parser.parse_args(argv)

    load_before = os.getloadavg()[0]
    rtfs = _time_single(args.seconds, args.repeats)
    rtf, rtf_median = max(rtfs), float(np.median(rtfs))
    print(
        f"one rig, 100 us substep, 1 ms periods: {rtf:.1f}x real time best, {rtf_median:.1f}x median "
        f"of {args.repeats} x {args.seconds} s (floor 20x)"
    )
    rates = _time_batch(args.rigs, args.batch_seconds, args.repeats)
    throughput, throughput_median = max(rates), float(np.median(rates))
    print(
        f"batch of {args.rigs} rigs: {throughput:.0f} rig-s per wall s best, {throughput_median:.0f} median "
        f"(floor 2000)"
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
        result = {
            "single_rig_realtime_factor": rtf,
            "single_rig_realtime_factor_runs": rtfs,
            "batch_rigs": args.rigs,
            "batch_rig_seconds_per_second": throughput,
            "batch_rig_seconds_per_second_runs": rates,
            "accuracy": acc,
            "load_average": [load_before, load_after],
            "cpu_count": os.cpu_count(),
        }
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(result, fh, indent=2)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
