"""``hil bench``: benchmarks that print numbers (performance claims come from here, never from tests).

* ``loop``  — the 1 kHz controller against the emulator over the in-process bus:
  ticks, overruns, wake lateness, compute / I/O / telemetry time, dropped telemetry,
  resident memory at start and end;
* ``codec`` — encode/decode cost per frame;
* ``plant`` — the plant model's real-time factor, batch throughput and speed against solve_ivp.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import sys
import tempfile
import time
import timeit
from pathlib import Path
from typing import Any


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("bench", help="benchmarks: loop timing, codec cost, plant speed")
    sub = parser.add_subparsers(dest="bench_command", metavar="WHAT")
    sub.required = True
    loop = sub.add_parser("loop", help="1 kHz loop against the emulator over the in-process bus")
    loop.add_argument("--duration", type=float, default=10.0, help="seconds (default 10)")
    loop.add_argument("--law", default="paper")
    loop.add_argument("--scenario", default="paper")
    loop.add_argument("--no-telemetry", action="store_true", help="run without the Rerun publisher")
    loop.add_argument("--telemetry-mode", choices=("process", "thread", "buffers-only"), default="process",
                      help="publisher in its own process (default), in a thread of the loop's process (the old way), "
                           "or no publisher at all (rows fill the buffers and wrap: the tick's own telemetry cost)")
    loop.add_argument("--memory-every", type=float, default=10.0, help="sample RSS every S seconds")
    loop.add_argument("--json", type=Path, default=None, help="also write the results here")
    loop.add_argument("--fifo", type=int, default=None, metavar="PRIO",
                      help="run the loop under SCHED_FIFO at this priority (needs root; reported)")
    loop.add_argument("--cpu", type=int, default=None, help="pin the loop to this CPU (reported)")
    loop.set_defaults(func=run_loop)
    codec = sub.add_parser("codec", help="codec encode/decode cost")
    codec.add_argument("--json", type=Path, default=None)
    codec.set_defaults(func=run_codec)
    sock = sub.add_parser("socketcan", help="frame send/receive cost on SocketCAN: python-can's bus against its raw "
                                            "socket (needs vcan0: run it in 'hil vcan run')")
    sock.add_argument("-c", "--channel", default="vcan0")
    sock.add_argument("-n", "--frames", type=int, default=500, help="frames per measurement (default 500)")
    sock.add_argument("--json", type=Path, default=None)
    sock.set_defaults(func=run_socketcan)
    plant = sub.add_parser("plant", help="plant real-time factor, batch throughput, speed against solve_ivp")
    for flag in _PLANT_FLAGS:  # the options of plant_emulator.bench (not imported here: it loads numba)
        plant.add_argument(flag, default=None, help="see python -m plant_emulator.bench --help")
    plant.add_argument("--no-startup", action="store_true", help="skip the cold/warm start measurements")
    plant.add_argument("rest", nargs=argparse.REMAINDER, help="passed to plant_emulator.bench")
    plant.set_defaults(func=run_plant)


def steal_fraction(before: Any, after: Any) -> float | None:
    """Share of CPU time the hypervisor took between two ``psutil.cpu_times()`` (None if not reported).

    On a shared virtual machine this is what makes a real-time loop miss deadlines that its own
    work does not explain: a stolen slice of half a period is an overrun.
    """
    if not hasattr(before, "steal"):
        return None
    total = sum(after) - sum(before)
    return (after.steal - before.steal) / total if total > 0 else None


def machine() -> dict[str, Any]:
    import platform

    return {"python": platform.python_version(), "machine": platform.machine(), "cpus": os.cpu_count(),
            "system": f"{platform.system()} {platform.release()}", "load_avg": os.getloadavg()}


def run_loop(args: argparse.Namespace) -> int:
    import can
    import psutil

    from hil.control.design import build_design
    from hil.control.registry import make_law, settings_for_law
    from hil.reference import from_command
    from hil.runtime.controller_node import ControllerConfig, ControllerNode
    from hil.runtime.hygiene import apply_hygiene, release_gc
    from hil.runtime.together import run_together
    from hil.scenario import load_scenario
    from plant_emulator.model import Plant
    from plant_emulator.node import EmulatorConfig, EmulatorNode
    from plant_emulator.sensors import SensorModel

    scenario = load_scenario(args.scenario)
    period = scenario.control_period_s
    # Realtime: the emulator applies each command one period later, so the design is checked with that delay.
    settings = settings_for_law(args.law, {"transport_delay_ticks": 1})
    law = make_law(args.law, build_design(scenario.params, period, settings, law_name=args.law))
    # A step every second keeps the loop busy over the whole run.
    amplitude = scenario.command.amplitude_rad or 0.05

    def reference(t_s: float) -> float:
        return amplitude if int(t_s) % 2 == 0 else -amplitude

    _ = from_command  # the scenario's command is replaced by the square wave above
    process = psutil.Process()
    channel = f"bench-{os.getpid()}"
    ctrl_bus, emu_bus = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    publishers: list[Any] = []
    buffers: list[Any] = [None, None]
    tmp = tempfile.TemporaryDirectory(prefix="hil-bench-")
    if not args.no_telemetry:
        from hil.telemetry import (
            TelemetryPublisher,
            TickBuffer,
            controller_schema,
            new_recording_id,
            parse_rerun_spec,
            plant_schema,
        )

        rid = new_recording_id()
        for i, (schema, name) in enumerate(((controller_schema(), "controller"), (plant_schema(), "plant"))):
            buffers[i] = TickBuffer(schema, capacity=16384)
            if args.telemetry_mode == "buffers-only":
                continue
            publishers.append(TelemetryPublisher([buffers[i]], parse_rerun_spec(f"save:{tmp.name}/{name}.rrd"),
                                                 recording_id=rid, mode=args.telemetry_mode))
        for publisher in publishers:  # both publisher processes boot in parallel, then start
            publisher.start()
    emulator = EmulatorNode(emu_bus, Plant(scenario.params, faults=scenario.faults),
                            SensorModel(scenario.params, scenario.sensors, scenario.seed, faults=scenario.faults),
                            EmulatorConfig(control_period_s=period), telemetry=buffers[1],
                            events=publishers[1].events if publishers else None, log=lambda s: None)
    controller = ControllerNode(ctrl_bus, law, scenario.params, reference,
                                ControllerConfig(control_period_s=period, duration_s=args.duration),
                                telemetry=buffers[0], events=publishers[0].events if publishers else None,
                                log=lambda s: None)
    rss: list[tuple[float, float]] = [(0.0, process.memory_info().rss / 2**20)]
    sys.setswitchinterval(2e-4)
    hygiene = apply_hygiene(freeze_gc=True, fifo_priority=args.fifo, cpu=args.cpu)
    # RSS is sampled from a thread so the loop itself stays untouched.
    import threading

    done = threading.Event()
    cpu_before = psutil.cpu_times()
    t_start = time.perf_counter()

    def sample() -> None:
        while not done.wait(args.memory_every):
            rss.append((time.perf_counter() - t_start, process.memory_info().rss / 2**20))

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    try:
        run_together(controller, emulator)
    finally:
        done.set()
        release_gc()
        stats = [p.close() for p in publishers]
        ctrl_bus.shutdown()
        emu_bus.shutdown()
    rss.append((time.perf_counter() - t_start, process.memory_info().rss / 2**20))
    steal = steal_fraction(cpu_before, psutil.cpu_times())
    warm = _warm_handover_us(controller) if buffers[0] is not None else None
    summary: dict[str, Any] = controller.summary.timing.summary()
    # Memory growth after warm-up (the first sample after 10% of the run), to ignore one-time allocations.
    after_warmup = [m for t, m in rss if t >= 0.1 * args.duration] or [rss[-1][1]]
    result = {
        "machine": machine(),
        "duration_s": args.duration,
        "law": args.law,
        "hygiene": hygiene.format(),
        "controller": summary,
        "emulator": emulator.summary.timing.summary(),
        "telemetry_mode": None if args.no_telemetry else args.telemetry_mode,
        "telemetry_rows_sent": [s.rows_sent for s in stats],
        "telemetry_rows_dropped": [s.rows_dropped for s in stats],
        "rss_mb": rss,
        "rss_growth_after_warmup_mb": after_warmup[-1] - after_warmup[0],
        "telemetry_handover_warm_us": warm,
        "cpu_steal_fraction": steal,
    }
    tmp.cleanup()
    c = summary
    print(f"hil bench loop: {args.duration:g} s at {1 / period:g} Hz, law {args.law}, in-process bus, "
          f"telemetry {'off' if args.no_telemetry else f'on (save sinks, publisher {args.telemetry_mode})'}")
    print(f"  machine: {result['machine']}")
    if steal is not None:
        print(f"  CPU time stolen by the hypervisor during the run: {100 * steal:.1f} % (deadlines missed because of "
              "it are the host's, not the loop's; compare runs at similar steal)")
    print(controller.summary.timing.format())
    print(f"  emulator compute p50 {result['emulator']['compute_us']['p50']:.1f} us, "
          f"p99 {result['emulator']['compute_us']['p99']:.1f} us")
    print(f"  overruns {c['overruns']} of {c['ticks']} ticks ({c['overrun_pct']:.3f}%)")
    print(f"  telemetry cost in tick p50 {c['telemetry_us']['p50']:.1f} us, p99 {c['telemetry_us']['p99']:.1f} us "
          f"(events + tick scalars + push of the working row), push alone p99 {c['telemetry_push_us']['p99']:.1f} "
          f"us; rows dropped {result['telemetry_rows_dropped']}")
    if warm is not None:
        print(f"  the same hand-over with warm caches (5000 back-to-back calls after the run): p50 {warm['p50']:.1f} "
              f"us, p99 {warm['p99']:.1f} us; in the loop the emulator's tick runs in between, in this thread")
    print(f"  RSS {rss[0][1]:.1f} MB at start, {rss[-1][1]:.1f} MB at end, growth after warm-up "
          f"{result['rss_growth_after_warmup_mb']:.2f} MB")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2, default=float) + "\n")
    return 0


def _warm_handover_us(controller: Any, n: int = 5000) -> dict[str, float]:
    """The controller's telemetry hand-over (events + row + push) called back to back: the code's own
    cost, without the cache misses the co-scheduled emulator causes in the loop. Pushes continue
    the run's ticks into the (already drained) buffer; nothing reads them."""
    perf = time.perf_counter
    samples = []
    tick0 = controller.summary.ticks + 1
    for k in range(n):
        t0 = perf()
        controller._post_events(tick0 + k, 0.0)
        controller._push_telemetry(tick0 + k, 0.0, 0.0, 0.0, 0.0)
        samples.append(perf() - t0)
    us = sorted(x * 1e6 for x in samples)
    return {"p50": us[n // 2], "p99": us[int(0.99 * n)], "max": us[-1]}


def run_codec(args: argparse.Namespace) -> int:
    from hil.wire.codec import FrameCodec

    results: dict[str, dict[str, float]] = {}
    n = 20000
    for name in ("CmdCurrent", "FbForce", "FbPosition", "FbSpoolStatus"):
        row: dict[str, float] = {}
        # Both packings side by side in one run (the machine is shared: compare ratios, not runs).
        for label, compiled in (("", True), ("cantools_", False)):
            tx, rx = FrameCodec(compiled=compiled), FrameCodec(compiled=compiled)
            spec = tx.spec(name)
            values = {s.name: 0.25 * (s.minimum + 3 * s.maximum) / 4 for s in spec.signals}
            enc = timeit.repeat(functools.partial(tx.encode, name, values), number=n, repeat=3)
            frames = [tx.encode(name, values) for _ in range(n)]
            dec = timeit.repeat(functools.partial(_decode_all, rx, spec.frame_id, frames), number=1, repeat=3)
            row[f"{label}encode_us"] = min(enc) / n * 1e6
            row[f"{label}decode_us"] = min(dec) / n * 1e6
            row["signals"] = len(spec.signals)
        results[name] = row
    print("hil bench codec (best of 3, us per frame, E2E included; compiled layout vs cantools packing):")
    for name, r in results.items():
        print(f"  {name:<14} {int(r['signals']):2d} signals  encode {r['encode_us']:6.2f} us "
              f"(cantools {r['cantools_encode_us']:6.2f}, x{r['cantools_encode_us'] / r['encode_us']:.1f})  "
              f"decode {r['decode_us']:6.2f} us (cantools {r['cantools_decode_us']:6.2f}, "
              f"x{r['cantools_decode_us'] / r['decode_us']:.1f})")
    if args.json:
        args.json.write_text(json.dumps({"machine": machine(), "codec": results}, indent=2) + "\n")
    return 0


def run_socketcan(args: argparse.Namespace) -> int:
    """Both frame paths side by side on one SocketCAN channel, alternating rounds (the machine is shared)."""
    import can

    from hil.wire.codec import FrameCodec
    from hil.wire.raw_socketcan import BusIO, FrameIO, RawSocketcanIO

    try:
        tx_bus = can.Bus(interface="socketcan", channel=args.channel)
        rx_bus = can.Bus(interface="socketcan", channel=args.channel)
    except (OSError, can.CanError) as exc:
        print(f"hil bench socketcan: cannot open socketcan channel {args.channel!r}: {exc} "
              "(no SocketCAN here? run it inside the VM: hil vcan run -- python -m hil bench socketcan)")
        return 2
    codec = FrameCodec()
    msg = codec.encode_message("FbForce", {"Force1": 1e3, "Force2": 2e3, "Force3": 3e3,
                                           "FailSafe1": 0, "FailSafe2": 0, "FailSafe3": 0})
    n = args.frames
    paths: dict[str, tuple[FrameIO, FrameIO]] = {
             "python-can": (BusIO(tx_bus), BusIO(rx_bus)),
             "raw socket": (RawSocketcanIO(tx_bus), RawSocketcanIO(rx_bus))}
    best: dict[str, dict[str, float]] = {name: {"send_us": math.inf, "recv_us": math.inf} for name in paths}
    batch = 50  # frames in flight at once: a socket's receive buffer holds a few hundred
    try:
        for _ in range(3):
            for name, (tx, rx) in paths.items():
                send_s = recv_s = 0.0
                for _ in range(max(1, n // batch)):
                    t0 = time.perf_counter()
                    for _ in range(batch):
                        tx.send(msg)
                    t1 = time.perf_counter()
                    got, give_up = 0, t1 + 1.0
                    while got < batch and time.perf_counter() < give_up:
                        got += rx.poll() is not None
                    t2 = time.perf_counter()
                    if got != batch:
                        print(f"hil bench socketcan: {name}: sent {batch} frames, received {got}")
                        return 1
                    send_s, recv_s = send_s + t1 - t0, recv_s + t2 - t1
                frames = max(1, n // batch) * batch
                best[name]["send_us"] = min(best[name]["send_us"], send_s / frames * 1e6)
                best[name]["recv_us"] = min(best[name]["recv_us"], recv_s / frames * 1e6)
        ticks = _emulator_tick_ms(tx_bus, rx_bus, paths)
    finally:
        tx_bus.shutdown()
        rx_bus.shutdown()
    base = best["python-can"]
    print(f"hil bench socketcan on {args.channel} (best of 3 rounds of {n} frames, us per frame):")
    for name, r in best.items():
        print(f"  {name:<11} send {r['send_us']:8.2f} (x{base['send_us'] / r['send_us']:.1f})   "
              f"receive {r['recv_us']:8.2f} (x{base['recv_us'] / r['recv_us']:.1f})")
    print("  emulator realtime tick (20 ms period, 5 ms substeps, a reader draining the bus; best of 4 "
          "alternating rounds of 40 ticks): " + ", ".join(f"{name} {ms:.2f} ms" for name, ms in ticks.items()))
    if args.json:
        args.json.write_text(json.dumps({"machine": machine(), "socketcan": best, "emulator_tick_ms": ticks},
                                        indent=2) + "\n")
    return 0


def _emulator_tick_ms(bus: Any, reader: Any, paths: dict[str, Any]) -> dict[str, float]:
    """The emulator node's whole tick with each frame path (the tier's VM configuration)."""
    from hil.rig.clock import TickTiming
    from hil.scenario import load_scenario
    from plant_emulator.model import Plant
    from plant_emulator.node import EmulatorConfig, EmulatorNode
    from plant_emulator.sensors import SensorModel

    sc = load_scenario("paper")
    node = EmulatorNode(bus, Plant(sc.params, substep_s=5e-3, faults=sc.faults),
                        SensorModel(sc.params, sc.sensors, 1, faults=sc.faults),
                        EmulatorConfig(control_period_s=0.02), log=lambda s: None)
    node.start_realtime()
    tick = 0
    best = {name: math.inf for name in paths}
    for _ in range(4):
        for name, (io, _) in paths.items():
            node.io = io
            t0 = time.perf_counter()
            for _ in range(40):
                node.realtime_tick(TickTiming(tick, 0.0, 0.0, 0))
                tick += 1
                while reader.recv(0.0) is not None:
                    pass
            best[name] = min(best[name], (time.perf_counter() - t0) / 40 * 1e3)
    return best


def _decode_all(codec: Any, frame_id: int, frames: list[bytes]) -> None:
    codec.reset_receiver()
    for data in frames:
        codec.decode(frame_id, data)


_PLANT_FLAGS = ("--json", "--seconds", "--rigs", "--mismatched-rigs", "--batch-seconds", "--repeats",
                "--sweep-seconds")


def run_plant(args: argparse.Namespace) -> int:
    from plant_emulator import bench

    rest = [a for a in args.rest if a != "--"]
    for flag in _PLANT_FLAGS:
        value = getattr(args, flag[2:].replace("-", "_"))
        if value is not None:
            rest += [flag, str(value)]
    if args.no_startup:
        rest.append("--no-startup")
    return int(bench.main(rest) or 0)


