"""What the fault pipeline costs a frame: ``python -m hil.fiu.bench [--frames N] [--rounds R]``.

A benchmark, not a test: it prints microseconds per frame (``receive`` + ``advance``, the gateway's
work for one FbForce frame, bus I/O excluded) for no faults and for the packaged catalogue outside
its windows (before every one, and after the last one closed), the cases alternating round by
round so a loaded machine weighs on each alike.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

from hil.fiu.faults import BusFault, Frame, Side
from hil.fiu.injector import FaultInjector
from hil.fiu.plan import load_fault_plan
from hil.wire.codec import FrameCodec


def per_frame_us(faults: Sequence[BusFault], t_s: float, frames: int) -> float:
    """Mean cost of one FbForce frame through ``faults`` at gateway time ``t_s`` [us]."""
    codec = FrameCodec()
    values = {**{f"Force{n}": 100.0 for n in (1, 2, 3)}, **{f"FailSafe{n}": 0.0 for n in (1, 2, 3)}}
    stream = [Frame(codec.spec("FbForce").frame_id, codec.encode("FbForce", values)) for _ in range(15)]
    injector = FaultInjector(faults)
    receive, advance = injector.receive, injector.advance
    started = time.perf_counter()
    for k in range(frames):
        receive(Side.EMULATOR, stream[k % 15], 0, t_s)
        advance(0, t_s)
    return (time.perf_counter() - started) / frames * 1e6


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hil.fiu.bench", description=__doc__)
    parser.add_argument("--frames", type=int, default=30_000)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args(argv)
    catalogue = load_fault_plan("catalogue").faults
    cases = (
        ("no faults", (), 10.0),
        ("catalogue (14 faults), before every window", catalogue, 0.03),
        ("catalogue (14 faults), every window closed", catalogue, 10.0),
    )
    for r in range(args.rounds):
        for name, faults, t_s in cases:
            print(f"round {r}: {name}: {per_frame_us(faults, t_s, args.frames):.1f} us a frame", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
