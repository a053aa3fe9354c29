"""Instructions per tick, counted by valgrind's callgrind: each node's tick, compiled against the readable reference.

Wall-clock timings on a shared 2-core machine move 2-3x with the neighbours' load; an instruction
count does not. This script runs the rig's two nodes (controller and plant emulator, the ``paper``
law and scenario, on the in-process loopback bus, telemetry buffers without a publisher) tick by tick
without a clock, under ``valgrind --tool=callgrind``, twice:

* ``compiled``: the nodes as the rig runs them (numba kernels for the law, the frames, the plant
  and the sensors);
* ``reference``: the same nodes with every compiled part swapped for the readable reference it is
  tested against: ``law.step_reference``, :class:`hil.runtime.health.ReferenceHealthMonitor`, the codec's
  receive path (:class:`hil.rig.frames.ReferenceRxPath`)
  and transmit path (:class:`hil.rig.frames.EncoderKernel`), :class:`plant_emulator.reference.ReferencePlant`
  and :func:`plant_emulator.reference.measure`. The loop's accounting (:func:`hil.rig.clock.add_spans`,
  the histograms of both nodes) is the compiled one in both: it is the skeleton's bookkeeping, not the
  tick's work, and its readable form (:meth:`hil.rig.clock.LatencyHistogram.add` on numpy rows) costs
  more than the list-based Python loop it replaced, which would inflate the reference.

Only warm ticks are counted: numba's cache is built before valgrind starts and loaded in the child
before the first tick, then ``--warm`` ticks run uncounted. The start-up runs uninstrumented
(``--instr-atstart=no``, several times faster under valgrind); the child then says it is ready and
waits until the driver has turned instrumentation on (``callgrind_control --instr=on``). Collection is
off at start (``--collect-atstart=no``) and toggled on inside two C functions that only this script calls in the
measured process: ``math.fsum`` wraps each controller tick, ``math.prod`` each emulator tick (the
tick runs inside the generator the function consumes). Their inclusive counts over ``--ticks`` ticks,
less the cost of the wrapper itself (counted in a third, empty run), are the instructions per tick.

The compiled code runs under valgrind for a CPU valgrind can emulate (``NUMBA_CPU_NAME``, default
``haswell``: AVX2 without AVX-512, which valgrind 3.19 does not decode), from its own numba cache.

Usage::

    python tools/callgrind_tick.py [--ticks 400] [--warm 200] [--json OUT] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
CONTROLLER_MARKER = "math_fsum"
EMULATOR_MARKER = "math_prod"
VARIANTS = ("compiled", "reference")


# ---------------------------------------------------------------------- the measured process
def _build_rig(variant: str) -> tuple[Any, Any]:
    """The two nodes of ``hil bench loop`` (no clock, no publisher), compiled or on the reference paths."""
    import functools

    from hil.control.registry import design_law, settings_for_law
    from hil.rig.frames import COMMAND_ORDER, FEEDBACK_ORDER, EncoderKernel, ReferenceRxPath
    from hil.runtime.controller_node import ControllerConfig, ControllerNode
    from hil.runtime.health import ReferenceHealthMonitor
    from hil.scenario import load_scenario
    from hil.telemetry import TickBuffer, controller_schema, plant_schema
    from hil.wire.kernels import FrameKernel
    from hil.wire.loopback import LoopbackBus
    from plant_emulator import reference as plant_reference
    from plant_emulator.model import Plant
    from plant_emulator.node import EmulatorConfig, EmulatorNode
    from plant_emulator.sensors import SensorModel

    scenario = load_scenario("paper")
    period = scenario.control_period_s
    law = design_law("paper", scenario.params, period, settings_for_law("paper")).law
    channel = f"callgrind-{os.getpid()}"
    plant_cls = Plant if variant == "compiled" else plant_reference.ReferencePlant
    emulator = EmulatorNode(
        LoopbackBus(channel),
        plant_cls(scenario.params, faults=scenario.faults),
        SensorModel(scenario.params, scenario.sensors, scenario.seed, faults=scenario.faults),
        EmulatorConfig(control_period_s=period),
        telemetry=TickBuffer(plant_schema(), capacity=4096),
        log=lambda s: None,
    )

    def reference_input(t_s: float) -> float:  # a step each second, as hil bench loop
        return 0.05 if int(t_s) % 2 == 0 else -0.05

    controller = ControllerNode(
        LoopbackBus(channel),
        law,
        scenario.params,
        reference_input,
        ControllerConfig(control_period_s=period, duration_s=1e6),
        telemetry=TickBuffer(controller_schema(), capacity=4096),
        log=lambda s: None,
    )
    if variant == "reference":
        law.step = law.step_reference  # type: ignore[method-assign]
        monitor = ReferenceHealthMonitor(scenario.params, controller.config.health, period)
        monitor.share_healthy(controller.inputs.healthy)
        controller.monitor = monitor
        emulator.sensors.measure = functools.partial(plant_reference.measure, emulator.sensors)  # type: ignore[method-assign]
        orders = {**FEEDBACK_ORDER, **COMMAND_ORDER}
        for node in (controller, emulator):
            node.rx = ReferenceRxPath(node.codec)  # type: ignore[assignment]
            for key, value in list(vars(node).items()):  # every cached compiled transmit path
                if isinstance(value, FrameKernel):
                    setattr(node, key, EncoderKernel(node.codec, value.spec.name, orders.get(value.spec.name)))
                elif isinstance(value, dict):
                    for name, item in list(value.items()):
                        if isinstance(item, tuple) and item and isinstance(item[0], FrameKernel):
                            kernel = EncoderKernel(node.codec, item[0].spec.name, orders.get(item[0].spec.name))
                            value[name] = (kernel, *item[1:])
    return controller, emulator


def child(variant: str, ticks: int, warm: int) -> None:
    """Run in the measured process: build, warm up, then ``ticks`` counted ticks of each node."""
    import gc

    import hil.jit
    from hil.rig.clock import TickTiming

    if variant == "empty":  # the wrappers' own cost, nothing inside
        _handshake()
        for _ in range(ticks):
            math.fsum(_once(lambda: None))
            math.prod(_once(lambda: None))
        return
    controller, emulator = _build_rig(variant)
    hil.jit.warm_up()
    emulator.start_realtime(replay_overruns=False)
    controller.start_realtime()
    period = controller.config.control_period_s
    gc.collect()
    gc.freeze()
    gc.disable()  # as the loop runs: no collector pause counted in a tick
    emulator_tick, controller_tick = emulator.realtime_tick, controller.realtime_tick
    # The emulator's deadlines on the bus's clock, so the commands the controller sent in the tick
    # before arrive inside its period (on deadlines k * period they all looked late: none was applied).
    for k in range(warm):
        emulator_tick(TickTiming(k, time.perf_counter(), 0.0, 0))
        controller_tick(TickTiming(k, k * period, 0.0, 0))
    _handshake()
    for k in range(warm, warm + ticks):
        math.prod(_once(emulator_tick, TickTiming(k, time.perf_counter(), 0.0, 0)))
        math.fsum(_once(controller_tick, TickTiming(k, k * period, 0.0, 0)))
    print(
        f"{variant}: controller ticks {controller.summary.ticks}, emulator frames "
        f"{sum(emulator.codec.counts.values())} received, controller frames {sum(controller.codec.counts.values())}"
    )


def _handshake() -> None:
    """Tell the driver the counted part is next (``HIL_CALLGRIND_READY``), wait until it has turned
    callgrind's instrumentation on (``HIL_CALLGRIND_GO``); nothing to do outside valgrind."""
    ready, go = os.environ.get("HIL_CALLGRIND_READY"), os.environ.get("HIL_CALLGRIND_GO")
    if not ready or not go:
        return
    Path(ready).write_text("ready\n")
    while not Path(go).exists():
        time.sleep(0.01)


def _once(fn: Any, *args: Any) -> Any:
    fn(*args)
    yield 1.0


# ---------------------------------------------------------------------- the driver
def _inclusive(annotated: str, function: str) -> int:
    """Inclusive instructions of ``function`` in ``callgrind_annotate --inclusive=yes`` output."""
    best = 0
    for line in annotated.splitlines():
        m = re.match(r"\s*([\d,]+)\s.*:" + re.escape(function) + r"(\s|$)", line)
        if m:
            best = max(best, int(m.group(1).replace(",", "")))
    return best


def count(variant: str, ticks: int, warm: int, env: dict[str, str], out_dir: Path) -> tuple[int, int, float]:
    """(controller, emulator) instructions over the counted ticks, and the run's wall time [s]."""
    out = out_dir / f"callgrind.{variant}.out"
    ready, go = out_dir / f"{variant}.ready", out_dir / f"{variant}.go"
    cmd = [
        "valgrind",
        "--tool=callgrind",
        "--instr-atstart=no",  # start-up (imports, numba's cache, the design) at the uninstrumented speed
        "--collect-atstart=no",
        f"--toggle-collect={CONTROLLER_MARKER}",
        f"--toggle-collect={EMULATOR_MARKER}",
        f"--callgrind-out-file={out}",
        sys.executable,
        str(Path(__file__).resolve()),
        "--child",
        variant,
        "--ticks",
        str(ticks),
        "--warm",
        str(warm),
    ]
    t0 = time.perf_counter()
    child_env = {**env, "HIL_CALLGRIND_READY": str(ready), "HIL_CALLGRIND_GO": str(go)}
    with subprocess.Popen(
        cmd, env=child_env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    ) as proc:
        while not ready.exists() and proc.poll() is None:
            time.sleep(0.1)
        if proc.poll() is None:  # warm: instrument from here on (counting stays inside the markers)
            subprocess.run(["callgrind_control", "--instr=on", str(proc.pid)], check=True, capture_output=True)
            go.write_text("go\n")
        stdout, stderr = proc.communicate()
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"callgrind run {variant} failed ({proc.returncode}):\n{stdout}\n{stderr[-3000:]}")
    for line in stdout.splitlines():
        print(f"  {line}")
    annotated = subprocess.run(
        ["callgrind_annotate", "--inclusive=yes", "--threshold=100", str(out)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return _inclusive(annotated, CONTROLLER_MARKER), _inclusive(annotated, EMULATOR_MARKER), wall


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--ticks", type=int, default=400, help="ticks counted per node and variant (default 400)")
    parser.add_argument("--warm", type=int, default=200, help="ticks run first, not counted (default 200)")
    parser.add_argument("--cpu-name", default="haswell", help="NUMBA_CPU_NAME under valgrind (default haswell)")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    parser.add_argument(
        "--keep", type=Path, default=None, help="copy callgrind's output files here (for callgrind_annotate)"
    )
    parser.add_argument("--child", choices=(*VARIANTS, "empty"), default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.ticks < 1 or args.warm < 0:
        parser.error("--ticks must be >= 1 and --warm >= 0")
    if args.child is not None:
        child(args.child, args.ticks, args.warm)
        return 0
    if shutil.which("valgrind") is None or shutil.which("callgrind_annotate") is None:
        print("callgrind_tick: valgrind is not installed (apt-get install valgrind)", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="hil-callgrind-") as tmp:
        out_dir = Path(tmp)
        env = {**os.environ, "NUMBA_CPU_NAME": args.cpu_name, "NUMBA_CACHE_DIR": str(out_dir / "numba")}
        env.pop("NUMBA_CPU_FEATURES", None)
        t0 = time.perf_counter()
        # Build the cache outside valgrind: the counted process only loads it.
        subprocess.run(
            [sys.executable, str(Path(__file__).resolve()), "--child", "compiled", "--ticks", "2", "--warm", "0"],
            env=env,
            cwd=ROOT,
            check=True,
            capture_output=True,
        )
        print(f"numba cache for CPU {args.cpu_name} built in {time.perf_counter() - t0:.1f} s (outside valgrind)")
        empty_ctrl, empty_emu, _ = count("empty", args.ticks, 0, env, out_dir)
        results: dict[str, Any] = {}
        for variant in VARIANTS:
            ctrl, emu, wall = count(variant, args.ticks, args.warm, env, out_dir)
            results[variant] = {
                "controller_instructions_per_tick": (ctrl - empty_ctrl) / args.ticks,
                "emulator_instructions_per_tick": (emu - empty_emu) / args.ticks,
                "valgrind_wall_s": wall,
            }
        if args.keep is not None:
            args.keep.mkdir(parents=True, exist_ok=True)
            for out in out_dir.glob("callgrind.*.out"):
                shutil.copy(out, args.keep / out.name)
    ratio = {
        node: results["reference"][f"{node}_instructions_per_tick"]
        / results["compiled"][f"{node}_instructions_per_tick"]
        for node in ("controller", "emulator")
    }
    summary = {
        "ticks": args.ticks,
        "warm_ticks": args.warm,
        "numba_cpu_name": args.cpu_name,
        "wrapper_instructions_per_call": {"controller": empty_ctrl / args.ticks, "emulator": empty_emu / args.ticks},
        **results,
        "reference_over_compiled": ratio,
        "python": sys.version.split()[0],
    }
    print(
        f"instructions per warm tick (callgrind, {args.ticks} ticks after {args.warm} uncounted, "
        f"NUMBA_CPU_NAME={args.cpu_name}; wrapper cost subtracted)"
    )
    print(f"  {'node':<11} {'compiled':>12} {'reference':>12} {'reference/compiled':>19}")
    for node in ("controller", "emulator"):
        c = results["compiled"][f"{node}_instructions_per_tick"]
        r = results["reference"][f"{node}_instructions_per_tick"]
        print(f"  {node:<11} {c:12,.0f} {r:12,.0f} {ratio[node]:18.2f}x")
    if args.json:
        args.json.write_text(json.dumps(summary, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
