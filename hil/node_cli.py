"""Command-line pieces both node commands share: ``hil controller`` and ``plant-emulator``.

Every running command takes a scenario (packaged name or TOML file), an optional reference
override and a run directory where the run's logs go (truth CSV, Rerun recording, candump
log, summary JSON). This module is below both nodes' CLIs: it imports neither the
controller side (:mod:`hil.control`, :mod:`hil.runtime`, :mod:`hil.cli`) nor the plant
(the scenario's faults come with :mod:`hil.scenario`). The controller's law arguments are
in :mod:`hil.cli.common`; the bus arguments are python-can's (:mod:`hil.wire.bus`).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import signal
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.reference import Reference, ReferenceSpecError, from_command
from hil.scenario import CommandSpec, Scenario, ScenarioError, load_scenario


class SetupError(ValueError):
    """A command-line choice that cannot be run (bad scenario, law, setting, reference or file)."""


def add_scenario_arguments(parser: argparse.ArgumentParser) -> argparse._ArgumentGroup:
    """The ``scenario`` group: ``--scenario``, ``--duration``, ``--seed``, ``--reference`` (returned for more)."""
    group = parser.add_argument_group("scenario")
    group.add_argument("--scenario", default="paper", help="packaged scenario name or TOML file (default: paper)")
    group.add_argument("--duration", type=float, default=None, help="run length [s] (default: the scenario's)")
    group.add_argument("--seed", type=int, default=None, help="sensor-noise seed (default: the scenario's)")
    group.add_argument(
        "--reference",
        default=None,
        metavar="KIND[:KEY=VALUE,...]",
        help="rudder command instead of the scenario's: step:amplitude_rad=0.05,start_s=0.1 | "
        "ramp:rate_rad_s=0.2,amplitude_rad=0.1 | sine:amplitude_rad=0.02,frequency_hz=2 | "
        "chirp:amplitude_rad=0.02,f0_hz=0.5,f1_hz=10 | csv:path=profile.csv",
    )
    return group


def add_run_dir_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--run-dir", type=Path, default=None, help="where the run's logs go (default: runs/<time>-<scenario>/)"
    )


def parse_reference(spec: str) -> CommandSpec:
    """``KIND[:KEY=VALUE,...]`` -> :class:`CommandSpec` (e.g. ``step:amplitude_rad=0.05``)."""
    kind, _, rest = spec.partition(":")
    kind = kind.strip()
    fields = {f.name: f for f in dataclasses.fields(CommandSpec)}
    values: dict[str, Any] = {"kind": kind}
    for item in filter(None, (p.strip() for p in rest.split(","))):
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep:
            # a bare number is the amplitude: "step:0.05"
            key, raw = "amplitude_rad", item
        if key not in fields or key == "kind":
            raise SetupError(
                f"--reference {spec!r}: unknown key {key!r} (known: {', '.join(n for n in fields if n != 'kind')})"
            )
        try:
            values[key] = Path(raw) if key == "path" else float(raw)
        except ValueError:
            raise SetupError(f"--reference {spec!r}: {key} must be a number, got {raw!r}") from None
    return CommandSpec(**values)


@dataclass
class ScenarioSetup:
    """A scenario resolved for running (what both nodes need)."""

    scenario: Scenario
    duration_s: float
    reference: Reference
    seed: int
    control_period_s: float


def resolve_scenario(args: argparse.Namespace) -> ScenarioSetup:
    """Scenario, duration, reference, seed and control period from the parsed arguments.

    Raises
    ------
    SetupError
        For a scenario that does not load, a bad ``--duration``, ``--reference`` or ``--period``.
    """
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        raise SetupError(str(exc)) from exc
    except FileNotFoundError as exc:
        raise SetupError(f"scenario {args.scenario!r}: {exc}") from exc
    duration = float(args.duration) if getattr(args, "duration", None) is not None else scenario.duration_s
    if not duration > 0:
        raise SetupError(f"--duration must be > 0 s, got {duration}")
    command = parse_reference(args.reference) if getattr(args, "reference", None) else scenario.command
    try:
        reference = from_command(command, duration)
    except (ReferenceSpecError, OSError) as exc:
        raise SetupError(f"reference: {exc}") from exc
    seed = int(args.seed) if getattr(args, "seed", None) is not None else scenario.seed
    period = float(getattr(args, "period", None) or scenario.control_period_s)
    if not 1e-4 <= period <= 0.1:
        raise SetupError(f"--period must be in [0.0001, 0.1] s, got {period}")
    return ScenarioSetup(scenario, duration, reference, seed, period)


def make_run_dir(args: argparse.Namespace, name: str) -> Path:
    path: Path | None = getattr(args, "run_dir", None)
    if path is None:
        stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
        path = Path("runs") / f"{stamp}-{name}"
    path.mkdir(parents=True, exist_ok=True)
    return path


def write_json(path: Path, data: Any) -> None:
    path.write_text(json.dumps(data, indent=2, default=str) + "\n")


def install_stop_handlers(*stoppables: Any) -> None:
    """SIGINT/SIGTERM ask the loops to stop after their current tick (summaries still print)."""

    def handler(signum: int, frame: object) -> None:
        for s in stoppables:
            s.stop()

    if threading.current_thread() is not threading.main_thread():
        return  # only the main thread may install handlers (nodes run in threads in tests)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)


def fail(command: str, exc: BaseException) -> int:
    """Print one line for a setup error and return the exit status 2."""
    print(f"{command}: {exc}", file=sys.stderr)
    return 2


@dataclass
class _NoTelemetryStats:
    rows_sent: dict[str, int]
    rows_dropped: dict[str, int]


class NoTelemetry:
    """Stands in for the publisher with ``--rerun none``: no worker process, nothing imported."""

    events = None

    def start(self) -> NoTelemetry:
        return self

    def close(self) -> _NoTelemetryStats:
        return _NoTelemetryStats({}, {})


def start_telemetry(
    args: argparse.Namespace, schema_name: str, run_dir: Path, file_name: str, *, start: bool = True
) -> tuple[Any, Any]:
    """A tick buffer and a running publisher for ``--rerun`` (save next to the run's logs by default).

    The publisher runs in its own process; ``start=False`` returns it not yet started, so
    several can boot in parallel before the caller starts them all. The node never waits
    for it beyond :data:`~hil.telemetry.publisher.START_WAIT_S`: a publisher late to start,
    failed or killed costs recordings (warned once on stderr, counted in its stats), never the loop.
    """
    if args.rerun.disabled:
        return None, NoTelemetry()
    from hil.telemetry import TelemetryPublisher, TickBuffer, controller_schema, plant_schema

    schema = controller_schema() if schema_name == "controller" else plant_schema()
    buffer = TickBuffer(schema, capacity=16384)
    publisher = TelemetryPublisher(
        [buffer],
        args.rerun,
        recording_id=args.recording_id,
        default_save_path=run_dir / file_name,
        blueprint_schemas=[controller_schema(), plant_schema()],
        warn=lambda text: print(text, file=sys.stderr, flush=True),
    )
    if start:
        publisher.start()
    return buffer, publisher


def add_log_argument(parser: argparse.ArgumentParser, default_name: str) -> None:
    """``--log FILE``: the node's bus log (format by suffix, as :class:`can.Logger`); ``none`` for no log."""
    parser.add_argument(
        "--log",
        default=None,
        metavar="FILE",
        help=f"log every frame sent and received here, the format by the suffix as python-can's can.Logger "
        f"picks it (.log candump, .asc, .blf, .trc, .csv, .mf4 with asammdf); default: <run-dir>/{default_name}; "
        "'none': no log",
    )


def bus_log_path(args: argparse.Namespace, run_dir: Path, default_name: str) -> Path | None:
    """The bus log ``--log`` names (the run folder's candump log by default; None for ``--log none``).

    Raises
    ------
    SetupError
        For a file name whose format is unknown (or needs a package not installed).
    """
    from hil.wire.buslog import BusLogError, log_format

    given = getattr(args, "log", None)
    if given is not None and str(given).lower() == "none":
        return None
    path = Path(given) if given is not None else run_dir / default_name
    try:
        log_format(path)
    except BusLogError as exc:
        raise SetupError(f"--log: {exc}") from exc
    return path


def open_bus_log(path: Path | None) -> Any:
    """A started :class:`~hil.wire.buslog.BusLogger` on ``path`` (None for None).

    Raises
    ------
    SetupError
        If the file cannot be written.
    """
    if path is None:
        return None
    from hil.wire.buslog import BusLogError, BusLogger

    try:
        return BusLogger(path)
    except BusLogError as exc:
        raise SetupError(f"--log: {exc}") from exc


def close_bus_log(logger: Any) -> str | None:
    """Close the node's bus log; the one line that reports it (frames, drops), or None without a log."""
    if logger is None:
        return None
    return "  " + str(logger.close().format())


def open_node_bus(args: argparse.Namespace, run_dir: Path, default_log_name: str) -> tuple[Any, Any]:
    """The node's bus (``--interface``/``--channel``, the in-process bus by default) and its started bus log.

    Raises
    ------
    SetupError
        For a ``--log`` file that cannot be written or whose format is unknown.
    hil.wire.bus.BusUnavailableError
        If the bus cannot be opened.
    """
    from hil.wire.bus import open_bus

    log_path = bus_log_path(args, run_dir, default_log_name)
    bus = open_bus(args, default_interface="virtual", default_channel="rudder-hil")
    try:
        bus_log = open_bus_log(log_path)
    except SetupError:
        bus.shutdown()
        raise
    return bus, bus_log


def report_node_run(
    args: argparse.Namespace, summary_text: str, log_line: str | None, stats: Any, summary: dict[str, Any]
) -> None:
    """Print a node's end of run (summary, bus log, telemetry counts); write ``--summary-json``."""
    print(summary_text, flush=True)
    if log_line:
        print(log_line, flush=True)
    print(
        "  telemetry: off (--rerun none)"
        if args.rerun.disabled
        else f"  telemetry: rows sent {stats.rows_sent}, dropped {stats.rows_dropped}",
        flush=True,
    )
    if args.summary_json:
        write_json(args.summary_json, summary)


def run_and_report(
    node: Any,
    args: argparse.Namespace,
    *,
    bus: Any,
    bus_log: Any,
    publisher: Any,
    summary_dict: Callable[[Any], dict[str, Any]],
    after_loop: Callable[[], None],
) -> int:
    """Run a node until it stops; whatever ends it, call ``after_loop`` (undo the loop's hygiene), close
    the publisher, the bus and the bus log; then :func:`report_node_run`. Returns the exit status 0."""
    try:
        summary = node.run()
    finally:
        after_loop()
        stats = publisher.close()
        bus.shutdown()
        log_line = close_bus_log(bus_log)
    report_node_run(args, summary.format(), log_line, stats, summary_dict(summary))
    return 0


def prepare_node(node: Any, args: argparse.Namespace, bus_log: Any) -> None:
    """Attach the bus log, switch to CAN FD frames for ``--fd`` and let SIGINT/SIGTERM stop the node."""
    if bus_log is not None:
        node.log_bus(bus_log)
    if getattr(args, "fd", False):
        node.use_fd()
    install_stop_handlers(node)


def whole_number_type(noun: str, minimum: int, least: str) -> Callable[[str], int]:
    """An argparse type for a count of ``noun`` >= ``minimum`` (a bad value is a usage error, not a traceback).

    ``least`` is the lower bound as the error says it (``"1 tick"``, ``"0 substeps"``).
    """

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number of {noun}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {least}, got {value}")
        return value

    return parse
