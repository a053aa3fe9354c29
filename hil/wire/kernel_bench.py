"""Benchmark: per-frame cost of the codec's paths against the compiled frame kernels, side by side.

``python -m hil.wire.kernel_bench [--frames N] [--rounds R]`` prints, per message, the
microseconds per frame of

* transmit: :meth:`MessageEncoder.frame` (values as a list) against :meth:`FrameKernel.pack`
  (values as a float64 array, into a preallocated bytearray);
* receive: :meth:`FrameCodec.decode_message` against :meth:`KernelReceiver.receive_message`
  (both: a python-can message in, the identifier checks, the classification and its count,
  the values of an accepted frame out);
* both kernels called from compiled code over a batch of frames (``in-jit``): the cost a
  compiled tick pays, without numba's dispatch from Python (about 0.15 us an argument).

The six paths run in alternating rounds over the same frames, so a busy minute of a shared
machine slows all of them alike; the median round is reported. This is a benchmark, not a
test: it prints numbers and asserts nothing.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from hil import jit
from hil.wire.codec import FrameCodec
from hil.wire.kernels import OK, PACK_OK, FrameKernel, KernelReceiver, pack_frame, unpack_frame

MESSAGES = ("CmdCurrent", "FbForce", "FbPosition", "FbSpoolStatus", "CmdCurrentFd", "FbForcePositionFd")
"""The three 1 kHz frames of the classic layout, the one with the most signals, and the two 1 kHz frames of the
CAN FD layout (the 16-byte one on the kernels' wide path)."""


@jit.kernel
def _pack_many(int_layout: Any, float_layout: Any, state: Any, rows: Any, out: Any) -> int:
    """:func:`pack_frame` of every row of ``rows`` from compiled code (no dispatch per frame)."""
    failed = 0
    for row in range(rows.shape[0]):
        failed += pack_frame(int_layout, float_layout, state, rows[row], out) != PACK_OK
    return failed


@jit.kernel
def _unpack_many(int_layout: Any, float_layout: Any, state: Any, frames: Any, out: Any) -> int:
    """:func:`unpack_frame` of every row of ``frames`` from compiled code (no dispatch per frame)."""
    accepted = 0
    for row in range(frames.shape[0]):
        accepted += unpack_frame(int_layout, float_layout, state, frames[row], out) == OK
    return accepted


def _paths(name: str, frames: int, rng: np.random.Generator) -> dict[str, Callable[[], None]]:
    """The six timed paths of message ``name``, each over the same ``frames`` frames."""
    import can

    tx_codec = FrameCodec()
    spec = tx_codec.spec(name)
    rows = [[float(rng.uniform(s.minimum, s.maximum)) for s in spec.signals] for _ in range(frames)]
    arrays = [np.array(row) for row in rows]
    matrix = np.array(rows)
    encoder = tx_codec.encoder(name)
    packer = FrameKernel(tx_codec, name)
    out_bytes = bytearray(spec.length)
    out_array = np.zeros(spec.length, dtype=np.uint8)
    # One frame stream for every receiver: consecutive counters, so every frame is 'ok'.
    sender = FrameCodec().encoder(name)
    payloads = [sender.frame(row) for row in rows]
    messages = [
        can.Message(arbitration_id=spec.frame_id, is_extended_id=spec.is_extended_id, data=data) for data in payloads
    ]
    payload_matrix = np.array([list(data) for data in payloads], dtype=np.uint8)
    rx_codec = FrameCodec()
    receiver = KernelReceiver(rx_codec)
    unpacker = FrameKernel(rx_codec, name)
    out_values = np.zeros(len(spec.signals))

    def encode() -> None:
        frame = encoder.frame
        for row in rows:
            frame(row)

    def pack() -> None:
        pack_ = packer.pack
        for values in arrays:
            pack_(values, out_bytes)

    def pack_compiled() -> None:
        _pack_many(packer.int_layout, packer.float_layout, packer.state, matrix, out_array)

    def decode() -> None:
        rx_codec.reset_receiver()
        decode_message = rx_codec.decode_message
        for msg in messages:
            decode_message(msg)

    def unpack() -> None:
        receiver.reset_receiver()
        receive_message = receiver.receive_message
        for msg in messages:
            receive_message(msg)

    def unpack_compiled() -> None:
        unpacker.reset_receiver()
        _unpack_many(unpacker.int_layout, unpacker.float_layout, unpacker.state, payload_matrix, out_values)

    return {
        "encoder_us": encode,
        "kernel_pack_us": pack,
        "compiled_pack_us": pack_compiled,
        "decode_message_us": decode,
        "kernel_unpack_us": unpack,
        "compiled_unpack_us": unpack_compiled,
    }


def run(frames: int = 2000, rounds: int = 7, messages: Sequence[str] = MESSAGES) -> dict[str, dict[str, float]]:
    """Median microseconds per frame of each path, by message, plus ``"_meta"`` (run, warm-up, steal).

    Returns
    -------
    dict
        ``{message: {"encoder_us", "kernel_pack_us", "compiled_pack_us", "decode_message_us",
        "kernel_unpack_us", "compiled_unpack_us"}, "_meta": {...}}``: medians of the rounds;
        ``"_min <message>"`` holds the fastest round of each path. ``kernel_*``:
        :meth:`FrameKernel.pack` and :meth:`KernelReceiver.receive_message` called from
        Python, one numba dispatch per frame;
        ``compiled_*``: the kernels called from compiled code, as a compiled tick would.
    """
    import psutil

    cpu_before = psutil.cpu_times()
    warm_up_s = sum(jit.warm_up().values())
    rng = np.random.default_rng(1)
    results: dict[str, dict[str, float]] = {}
    for name in messages:
        paths = _paths(name, frames, rng)
        for fn in paths.values():  # compile the batch helpers outside the clock
            fn()
        samples: dict[str, list[float]] = {key: [] for key in paths}
        for _ in range(rounds):
            for key, fn in paths.items():
                started = time.perf_counter()
                fn()
                samples[key].append((time.perf_counter() - started) / frames * 1e6)
        results[name] = {key: statistics.median(values) for key, values in samples.items()}
        results[f"_min {name}"] = {key: min(values) for key, values in samples.items()}
    cpu_after = psutil.cpu_times()
    total = sum(cpu_after) - sum(cpu_before)
    steal = getattr(cpu_after, "steal", 0.0) - getattr(cpu_before, "steal", 0.0)
    results["_meta"] = {
        "frames": float(frames),
        "rounds": float(rounds),
        "warm_up_s": warm_up_s,
        "steal_percent": 100.0 * steal / total if total > 0 else 0.0,
    }
    return results


def format_table(results: dict[str, dict[str, float]], *, best: bool = False) -> str:
    """The results as a fixed-width table: us per frame of each path, and the codec/kernel ratios.

    ``best``: the fastest round of each path instead of the median (on a shared machine the
    rounds land on quiet and busy moments; the fastest is the cost of the work itself).
    """
    head = (
        f"{'message':<18} {'encoder':>8} {'k.pack':>7} {'x':>5} {'in-jit':>7} {'x':>5}   "
        f"{'decode_msg':>10} {'k.unpack':>8} {'x':>5} {'in-jit':>7} {'x':>5}"
    )
    lines = [head]
    for key, row in results.items():
        if key.startswith("_min ") != best or (key.startswith("_") and not key.startswith("_min ")):
            continue
        name = key.removeprefix("_min ")
        enc, dec = row["encoder_us"], row["decode_message_us"]
        lines.append(
            f"{name:<18} {enc:>8.3f} {row['kernel_pack_us']:>7.3f} {enc / row['kernel_pack_us']:>5.1f} "
            f"{row['compiled_pack_us']:>7.3f} {enc / row['compiled_pack_us']:>5.0f}   "
            f"{dec:>10.3f} {row['kernel_unpack_us']:>8.3f} {dec / row['kernel_unpack_us']:>5.1f} "
            f"{row['compiled_unpack_us']:>7.3f} {dec / row['compiled_unpack_us']:>5.0f}"
        )
    meta = results.get("_meta", {})
    statistic = "fastest" if best else "median"
    lines.append(
        f"us per frame, {statistic} of {meta.get('rounds', 0):.0f} alternating rounds of "
        f"{meta.get('frames', 0):.0f} frames each; k.pack: FrameKernel.pack, k.unpack: "
        f"KernelReceiver.receive_message (one numba dispatch a frame); in-jit: the kernels "
        f"called from compiled code"
    )
    lines.append(
        f"warm-up (compile or cache load) {meta.get('warm_up_s', 0):.2f} s; "
        f"CPU steal during the run {meta.get('steal_percent', 0):.1f} %"
    )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hil.wire.kernel_bench", description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=2000, help="frames per path per round (default 2000)")
    parser.add_argument("--rounds", type=int, default=7, help="alternating rounds (default 7)")
    args = parser.parse_args(argv)
    if args.frames < 1 or args.rounds < 1:
        parser.error("--frames and --rounds must be at least 1")
    results = run(args.frames, args.rounds)
    print(format_table(results))
    print()
    print(format_table(results, best=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
