"""``hil bench``: benchmarks that print numbers (performance claims come from here, never from tests).

* ``loop``  — the 1 kHz controller against the emulator over the in-process bus:
  ticks, overruns, wake lateness, compute / I/O / telemetry time, dropped telemetry,
  resident memory at start and end; beside it the host's floor (a bare loop on the same
  clock and deadlines, alternated with the rig in rounds) and the compiled law step
  against its readable reference, in the same run;
* ``codec`` — encode/decode cost per frame;
* ``plant`` — the plant model's real-time factor, batch throughput and speed against solve_ivp.
"""

from __future__ import annotations

import argparse
import functools
import gc
import json
import math
import os
import sys
import tempfile
import time
import timeit
from pathlib import Path
from typing import Any

from hil.rig.clock import FixedRateClock, LatencyHistogram, LoopTiming
from hil.rig.hygiene import add_scheduling_arguments


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("bench", help="benchmarks: loop timing, codec cost, plant speed")
    sub = parser.add_subparsers(dest="bench_command", metavar="WHAT")
    sub.required = True
    loop = sub.add_parser("loop", help="1 kHz loop against the emulator over the in-process bus")
    loop.add_argument(
        "--duration",
        type=float,
        default=10.0,
        help="seconds of rig (default 10); the bare-loop floor runs as long again, in alternated rounds",
    )
    loop.add_argument(
        "--round",
        type=float,
        default=2.0,
        dest="round_s",
        help="seconds per round: rig and bare loop alternate in rounds this long (default 2)",
    )
    loop.add_argument("--no-floor", action="store_true", help="rig only, in one round (no bare-loop floor)")
    loop.add_argument(
        "--bus",
        choices=("loopback", "virtual"),
        default="loopback",
        help="in-process bus: the rig's loopback (default, as hil run) or python-can's virtual "
        "(which copies every frame)",
    )
    loop.add_argument("--law", default="paper")
    loop.add_argument("--scenario", default="paper")
    loop.add_argument("--no-telemetry", action="store_true", help="run without the Rerun publisher")
    loop.add_argument(
        "--telemetry-mode",
        choices=("process", "thread", "buffers-only"),
        default="process",
        help="publisher in its own process (default), in a thread of the loop's process (the old way), "
        "or no publisher at all (rows fill the buffers and wrap: the tick's own telemetry cost)",
    )
    loop.add_argument(
        "--publisher-sched",
        choices=("idle", "normal"),
        default="normal",
        help="the telemetry publisher processes' scheduling: normal (default, nice 10) or idle (SCHED_IDLE: they "
        "run only on a CPU no other task wants; on a loaded host they may starve)",
    )
    loop.add_argument(
        "--bus-log",
        default=None,
        metavar="SUFFIX",
        help="also run every round with the controller logging the bus (e.g. .log, .blf), rounds alternated, "
        "and print the tick's cost with and without the log side by side",
    )
    loop.add_argument("--memory-every", type=float, default=10.0, help="sample RSS every S seconds")
    loop.add_argument("--json", type=Path, default=None, help="also write the results here")
    add_scheduling_arguments(loop)  # the rig and the bare loop alike
    loop.set_defaults(func=run_loop)
    codec = sub.add_parser("codec", help="codec encode/decode cost")
    codec.add_argument("--json", type=Path, default=None)
    codec.set_defaults(func=run_codec)
    sock = sub.add_parser(
        "socketcan",
        help="frame send/receive cost on SocketCAN: python-can's bus against its raw "
        "socket (needs vcan0: run it in 'hil vcan run')",
    )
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

    return {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "system": f"{platform.system()} {platform.release()}",
        "load_avg": os.getloadavg(),
    }


def run_loop(args: argparse.Namespace) -> int:
    import can
    import psutil

    from hil.control.registry import design_law, settings_for_law
    from hil.reference import from_command
    from hil.rig.hygiene import apply_hygiene, release_gc
    from hil.runtime.controller_node import ControllerConfig, ControllerNode
    from hil.runtime.together import run_together
    from hil.scenario import load_scenario
    from plant_emulator.model import Plant
    from plant_emulator.node import EmulatorConfig, EmulatorNode
    from plant_emulator.sensors import SensorModel

    scenario = load_scenario(args.scenario)
    period = scenario.control_period_s
    # The design is checked for the rig's command latency (the settings' default, as in every mode).
    settings = settings_for_law(args.law)
    law = design_law(args.law, scenario.params, period, settings).law
    # A step every second keeps the loop busy over the whole run.
    amplitude = scenario.command.amplitude_rad or 0.05

    def reference(t_s: float) -> float:
        return amplitude if int(t_s) % 2 == 0 else -amplitude

    _ = from_command  # the scenario's command is replaced by the square wave above
    process = psutil.Process()
    channel = f"bench-{os.getpid()}"
    ctrl_bus: can.BusABC
    emu_bus: can.BusABC
    if args.bus == "loopback":
        from hil.wire.loopback import LoopbackBus

        ctrl_bus, emu_bus = LoopbackBus(channel), LoopbackBus(channel)
    else:
        ctrl_bus, emu_bus = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    publishers: list[Any] = []
    publisher_sched = "normal (nice 10)" if args.publisher_sched == "normal" else "none running"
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
            publishers.append(
                TelemetryPublisher(
                    [buffers[i]],
                    parse_rerun_spec(f"save:{tmp.name}/{name}.rrd"),
                    recording_id=rid,
                    mode=args.telemetry_mode,
                )
            )
        for publisher in publishers:  # both publisher processes boot in parallel, then start
            publisher.start()
        if args.publisher_sched == "idle":
            publisher_sched = idle_publishers(publishers)

    def rig_round(duration_s: float, bus_log: Any = None) -> tuple[Any, Any]:
        """Fresh nodes (and law state) on the same design, buses and telemetry buffers, for one round
        (with ``bus_log``, a :class:`~hil.wire.buslog.BusLogger`, the controller logs every frame)."""
        law.reset()
        emulator = EmulatorNode(
            emu_bus,
            Plant(scenario.params, faults=scenario.faults),
            SensorModel(scenario.params, scenario.sensors, scenario.seed, faults=scenario.faults),
            EmulatorConfig(control_period_s=period),
            telemetry=buffers[1],
            events=publishers[1].events if publishers else None,
            log=lambda s: None,
        )
        controller = ControllerNode(
            ctrl_bus,
            law,
            scenario.params,
            reference,
            ControllerConfig(control_period_s=period, duration_s=duration_s),
            telemetry=buffers[0],
            events=publishers[0].events if publishers else None,
            log=lambda s: None,
        )
        if bus_log is not None:
            controller.log_bus(bus_log)
        run_together(controller, emulator, spin_s=SPIN_S)
        return controller, emulator

    import hil.jit

    compile_s = hil.jit.warm_up()  # every kernel imported so far, before any clock starts
    rounds = [args.duration] if args.no_floor else round_lengths(args.duration, args.round_s)
    rig_ctrl, rig_emu, floor = LoopTiming.new(), LoopTiming.new(), LoopTiming.new()
    latency = LatencyHistogram()  # feedback sample -> command applied at the plant, every round
    logged_ctrl, log_stats = LoopTiming.new(), []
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
        for round_s in rounds:
            controller, emulator = rig_round(round_s)
            merge_timing(rig_ctrl, controller.summary.timing)
            merge_timing(rig_emu, emulator.summary.timing)
            latency.merge(emulator.summary.command_latency)
            collect_between_rounds()
            if args.bus_log is not None:  # the same round with the bus logged, right after: side by side
                from hil.wire.buslog import BusLogger

                logger = BusLogger(Path(tmp.name) / f"bus{args.bus_log}")
                logged, _ = rig_round(round_s, logger)
                log_stats.append(logger.close())
                merge_timing(logged_ctrl, logged.summary.timing)
                collect_between_rounds()
            if not args.no_floor:
                merge_timing(floor, bare_loop(period, round_s))
    finally:
        done.set()
        release_gc()
        stats = [p.close() for p in publishers]
        ctrl_bus.shutdown()
        emu_bus.shutdown()
    rss.append((time.perf_counter() - t_start, process.memory_info().rss / 2**20))
    steal = steal_fraction(cpu_before, psutil.cpu_times())
    warm = _warm_handover_us(controller) if buffers[0] is not None else None
    summary: dict[str, Any] = rig_ctrl.summary()
    law_step = law_step_cost(law)
    # Memory growth after warm-up (the first sample after 10% of the run), to ignore one-time allocations.
    after_warmup = [m for t, m in rss if t >= 0.1 * args.duration] or [rss[-1][1]]
    result = {
        "machine": machine(),
        "duration_s": args.duration,
        "law": args.law,
        "hygiene": hygiene.format(),
        "rounds": len(rounds),
        "round_s": rounds[0],
        "controller": summary,
        "emulator": rig_emu.summary(),
        "command_latency_us": latency.summary_us(),
        "commands_applied": latency.count,
        "floor": None if args.no_floor else floor.summary(),
        "floor_ratio": None if args.no_floor else floor_ratios(rig_ctrl, floor),
        "law_step_us": law_step,
        "jit_warm_up_s": compile_s,
        "telemetry_mode": None if args.no_telemetry else args.telemetry_mode,
        "publisher_sched": publisher_sched,
        "telemetry_rows_sent": [s.rows_sent for s in stats],
        "telemetry_rows_dropped": [s.rows_dropped for s in stats],
        "rss_mb": rss,
        "rss_growth_after_warmup_mb": after_warmup[-1] - after_warmup[0],
        "telemetry_handover_warm_us": warm,
        "cpu_steal_fraction": steal,
        "bus_log": None
        if args.bus_log is None
        else {
            "format": args.bus_log,
            "controller": logged_ctrl.summary(),
            "frames_written": sum(st.written for st in log_stats),
            "frames_dropped": sum(st.dropped for st in log_stats),
        },
    }
    tmp.cleanup()
    c = summary
    print(
        f"hil bench loop: {args.duration:g} s at {1 / period:g} Hz, law {args.law}, in-process bus, "
        f"telemetry {'off' if args.no_telemetry else f'on (save sinks, publisher {args.telemetry_mode})'}"
    )
    print(f"  machine: {result['machine']}")
    print(f"  telemetry publishers: {publisher_sched}")
    if steal is not None:
        print(
            f"  CPU time stolen by the hypervisor during the run: {100 * steal:.1f} % (deadlines missed because of "
            "it are the host's, not the loop's; compare runs at similar steal)"
        )
    print(
        f"  kernels compiled or loaded before the clock: "
        f"{', '.join(f'{k} {v:.2f} s' for k, v in compile_s.items()) or 'none'}"
    )
    print(
        f"  rig: {len(rounds)} round(s) of {rounds[0]:g} s"
        + (
            ""
            if args.no_floor
            else ", each followed by the bare loop (same clock, same deadlines, no work) as long: the host's floor"
        )
    )
    print(rig_ctrl.format())
    print(
        f"  emulator compute p50 {result['emulator']['compute_us']['p50']:.1f} us, "
        f"p99 {result['emulator']['compute_us']['p99']:.1f} us"
    )
    lat = result["command_latency_us"]
    print(
        f"  command latency (feedback sample -> applied at the plant): p50 {lat['p50']:.0f} us, "
        f"p99 {lat['p99']:.0f} us, max {lat['max']:.0f} us over {latency.count} commands"
    )
    print(f"  overruns {c['overruns']} of {c['ticks']} ticks ({c['overrun_pct']:.3f}%)")
    if result["floor"] is not None:
        f, r = result["floor"], result["floor_ratio"]
        print(
            f"  floor (bare loop): overruns {f['overruns']} of {f['ticks']} ticks ({f['overrun_pct']:.3f}%), "
            f"wake lateness p99 {f['wake_lateness_us']['p99']:.1f} us"
        )
        print(
            f"  rig / floor: overrun rate {c['overrun_pct']:.3f}% / {f['overrun_pct']:.3f}% = "
            f"{_ratio_text(r['overrun_rate'])}, wake lateness p99 {c['wake_lateness_us']['p99']:.1f} / "
            f"{f['wake_lateness_us']['p99']:.1f} us = {_ratio_text(r['wake_lateness_p99'])}; "
            f"rig <= 1.2 x floor + 0.01 pp: {'yes' if r['within_floor'] else 'no'}"
        )
    print(
        f"  law step ({args.law}), back to back, alternated: compiled {law_step['kernel']:.2f} us, "
        f"reference {law_step['reference']:.2f} us per call (x{law_step['ratio']:.1f})"
    )
    print(
        f"  telemetry cost in tick p50 {c['telemetry_us']['p50']:.1f} us, p99 {c['telemetry_us']['p99']:.1f} us "
        f"(events + tick scalars + push of the working row), push alone p99 {c['telemetry_push_us']['p99']:.1f} "
        f"us; rows dropped {result['telemetry_rows_dropped']}"
    )
    if warm is not None:
        print(
            f"  the same hand-over with warm caches (5000 back-to-back calls after the run): p50 {warm['p50']:.1f} "
            f"us, p99 {warm['p99']:.1f} us; in the loop the emulator's tick runs in between, in this thread"
        )
    print(
        f"  RSS {rss[0][1]:.1f} MB at start, {rss[-1][1]:.1f} MB at end, growth after warm-up "
        f"{result['rss_growth_after_warmup_mb']:.2f} MB"
    )
    if result["bus_log"] is not None:
        b = result["bus_log"]
        lc = b["controller"]
        print(f"  bus log ({b['format']}, the controller's every frame), the same rounds alternated, without | with:")
        for key, name in (("io_us", "I/O"), ("compute_us", "compute"), ("wake_lateness_us", "wake lateness")):
            print(
                f"    {name:<14} p50 {c[key]['p50']:7.1f} | {lc[key]['p50']:7.1f} us   "
                f"p99 {c[key]['p99']:7.1f} | {lc[key]['p99']:7.1f} us"
            )
        print(
            f"    overruns {c['overrun_pct']:.3f}% | {lc['overrun_pct']:.3f}%; frames logged {b['frames_written']}, "
            f"dropped {b['frames_dropped']}"
        )
    if args.json:
        args.json.write_text(json.dumps(result, indent=2, default=float) + "\n")
    return 0


def idle_publishers(publishers: list[Any]) -> str:
    """Put every thread of the publisher processes under ``SCHED_IDLE``; what was done, as text.

    Process-mode publishers only (a thread-mode publisher is a thread of the loop's own process).
    """
    tids, refused = 0, []
    for publisher in publishers:
        pid = publisher.worker_pid
        if pid is None:
            continue
        try:
            threads = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
        except OSError as exc:
            refused.append(str(exc))
            continue
        for tid in threads:
            try:
                os.sched_setscheduler(tid, os.SCHED_IDLE, os.sched_param(0))
                tids += 1
            except OSError as exc:
                refused.append(f"thread {tid}: {exc}")
    text = f"SCHED_IDLE ({tids} threads)"
    return text + (f", refused: {'; '.join(refused)}" if refused else "")


SPIN_S = 200e-6
"""Spin before each deadline [s], for the rig's clock and the floor's alike."""


def round_lengths(duration_s: float, round_s: float) -> list[float]:
    """``duration_s`` cut into rounds of ``round_s`` (the last one shorter if need be).

    Raises
    ------
    ValueError
        If either is not > 0.
    """
    if not (duration_s > 0 and round_s > 0):
        raise ValueError(f"duration and round must be > 0 s, got {duration_s} and {round_s}")
    full = int(duration_s // round_s)
    rest = duration_s - full * round_s
    lengths = [round_s] * full
    if rest > 1e-9 * round_s:
        lengths.append(rest)
    return lengths


def bare_loop(period_s: float, duration_s: float, *, spin_s: float = SPIN_S) -> LoopTiming:
    """The host's floor: a loop on the rig's clock and deadlines that does no work.

    Ticks, overruns and wake lateness are counted exactly as the rig's (``FixedRateClock``:
    a deadline woken more than one period late is an overrun, the missed ones are skipped).
    """
    clock = FixedRateClock(period_s, spin_s=spin_s)
    timing = LoopTiming.new()
    last = round(duration_s / period_s)
    clock.start()
    while True:
        tt = clock.wait_next()
        if tt.tick >= last:
            break
        timing.ticks += 1
        timing.lateness.add(tt.lateness_s)
    timing.overruns = clock.overruns
    timing.skipped_ticks = clock.skipped_ticks
    return timing


def merge_timing(into: LoopTiming, part: LoopTiming) -> None:
    """Add one round's timing to the run's (counts summed, histograms merged bin by bin)."""
    into.ticks += part.ticks
    into.overruns += part.overruns
    into.skipped_ticks += part.skipped_ticks
    for name in ("lateness", "compute", "io", "telemetry", "telemetry_push"):
        try:
            getattr(into, name).merge(getattr(part, name))
        except ValueError as exc:
            raise ValueError(f"{name}: {exc}") from None


def floor_ratios(rig: LoopTiming, floor: LoopTiming) -> dict[str, Any]:
    """The rig against the host's floor: overrun-rate and wake-lateness-p99 ratios, and the floor criterion.

    ``within_floor``: the rig's overrun rate is at most 1.2 x the floor's plus 0.01 percentage
    points. A ratio over a floor of 0 is None (infinite, or undefined when both are 0).
    """
    rig_pct = 100.0 * rig.overruns / rig.ticks if rig.ticks else 0.0
    floor_pct = 100.0 * floor.overruns / floor.ticks if floor.ticks else 0.0
    rig_p99 = rig.lateness.percentile_s(99)
    floor_p99 = floor.lateness.percentile_s(99)
    return {
        "overrun_rate": rig_pct / floor_pct if floor_pct > 0 else None,
        "wake_lateness_p99": rig_p99 / floor_p99 if floor_p99 > 0 else None,
        "within_floor": rig_pct <= 1.2 * floor_pct + 0.01,
    }


def _ratio_text(ratio: float | None) -> str:
    return "n/a (floor 0)" if ratio is None else f"{ratio:.2f}x"


def law_step_cost(law: Any, calls: int = 2000, rounds: int = 5) -> dict[str, float]:
    """Compiled ``step`` against ``step_reference`` on the same law, blocks alternated; best block [us/call].

    The law sees a held all-healthy tick (its state is reset before and after).
    """
    law.reset()
    inp = law.inputs
    inp.theta_ref_rad = 0.05
    inp.position_m[:] = 1e-4
    inp.force_N[:] = 100.0
    inp.pressure_Pa[:] = math.nan
    inp.spool_m[:] = math.nan
    inp.healthy[:] = True
    best = {"kernel": math.inf, "reference": math.inf}
    for _ in range(rounds):
        for name, step in (("kernel", law.step), ("reference", law.step_reference)):
            t0 = time.perf_counter()
            for _ in range(calls):
                step(inp)
            best[name] = min(best[name], (time.perf_counter() - t0) / calls * 1e6)
    law.reset()
    return {**best, "ratio": best["reference"] / best["kernel"]}


def collect_between_rounds() -> None:
    """Free the finished rounds' nodes, outside any timed loop (the collector is off inside a round).

    Unfrozen first: ``gc.freeze`` moves every live object into a generation the collector never
    looks at, so a round's nodes frozen while still referenced (the round just run) were never freed
    once they became garbage: the RSS "growth after warm-up" this benchmark reported was those nodes,
    about 1 MB a round (their timing histograms and buffers).
    """
    gc.unfreeze()
    gc.collect()
    gc.freeze()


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
        print(
            f"  {name:<14} {int(r['signals']):2d} signals  encode {r['encode_us']:6.2f} us "
            f"(cantools {r['cantools_encode_us']:6.2f}, x{r['cantools_encode_us'] / r['encode_us']:.1f})  "
            f"decode {r['decode_us']:6.2f} us (cantools {r['cantools_decode_us']:6.2f}, "
            f"x{r['cantools_decode_us'] / r['decode_us']:.1f})"
        )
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
        print(
            f"hil bench socketcan: cannot open socketcan channel {args.channel!r}: {exc} "
            "(no SocketCAN here? run it inside the VM: hil vcan run -- python -m hil bench socketcan)"
        )
        return 2
    codec = FrameCodec()
    msg = codec.encode_message(
        "FbForce", {"Force1": 1e3, "Force2": 2e3, "Force3": 3e3, "FailSafe1": 0, "FailSafe2": 0, "FailSafe3": 0}
    )
    n = args.frames
    paths: dict[str, tuple[FrameIO, FrameIO]] = {
        "python-can": (BusIO(tx_bus), BusIO(rx_bus)),
        "raw socket": (RawSocketcanIO(tx_bus), RawSocketcanIO(rx_bus)),
    }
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
        print(
            f"  {name:<11} send {r['send_us']:8.2f} (x{base['send_us'] / r['send_us']:.1f})   "
            f"receive {r['recv_us']:8.2f} (x{base['recv_us'] / r['recv_us']:.1f})"
        )
    print(
        "  emulator realtime tick (20 ms period, 5 ms substeps, a reader draining the bus; best of 4 "
        "alternating rounds of 40 ticks): " + ", ".join(f"{name} {ms:.2f} ms" for name, ms in ticks.items())
    )
    if args.json:
        args.json.write_text(
            json.dumps({"machine": machine(), "socketcan": best, "emulator_tick_ms": ticks}, indent=2) + "\n"
        )
    return 0


def _emulator_tick_ms(bus: Any, reader: Any, paths: dict[str, Any]) -> dict[str, float]:
    """The emulator node's whole tick with each frame path (the tier's VM configuration)."""
    from hil.rig.clock import TickTiming
    from hil.scenario import load_scenario
    from plant_emulator.model import Plant
    from plant_emulator.node import EmulatorConfig, EmulatorNode
    from plant_emulator.sensors import SensorModel

    sc = load_scenario("paper")
    node = EmulatorNode(
        bus,
        Plant(sc.params, substep_s=5e-3, faults=sc.faults),
        SensorModel(sc.params, sc.sensors, 1, faults=sc.faults),
        EmulatorConfig(control_period_s=0.02),
        log=lambda s: None,
    )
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


_PLANT_FLAGS = ("--json", "--seconds", "--rigs", "--mismatched-rigs", "--batch-seconds", "--repeats", "--sweep-seconds")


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
