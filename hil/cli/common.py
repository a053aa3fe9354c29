"""Arguments and set-up shared by the subcommands that run the rig.

Every running command takes a scenario (packaged name or TOML file), a law and its
settings (``--set key=value``), an optional reference override and a run directory
where the run's logs go (truth CSV, Rerun recording, candump log, summary JSON).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import signal
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hil.reference import Reference, ReferenceSpecError, from_command
from hil.scenario import CommandSpec, Scenario, ScenarioError, load_scenario

if TYPE_CHECKING:  # the design pulls in scipy.signal (seconds to import in the VM): only the controller needs it
    from hil.control.design import ControllerDesign
    from hil.control.laws import ControlLaw
    from hil.control.settings import ControllerSettings

LAW_NAMES: tuple[str, ...] = ("none", "paper", "force-eq", "paper+force-eq")
"""Mirrors :data:`hil.control.registry.LAW_NAMES` (checked by a test) without importing the design."""


class SetupError(ValueError):
    """A command-line choice that cannot be run (bad scenario, law, setting or reference)."""


def add_scenario_arguments(parser: argparse.ArgumentParser, *, law: bool = True) -> None:
    group = parser.add_argument_group("scenario")
    group.add_argument("--scenario", default="paper", help="packaged scenario name or TOML file (default: paper)")
    group.add_argument("--duration", type=float, default=None, help="run length [s] (default: the scenario's)")
    group.add_argument("--seed", type=int, default=None, help="sensor-noise seed (default: the scenario's)")
    group.add_argument(
        "--reference", default=None, metavar="KIND[:KEY=VALUE,...]",
        help="rudder command instead of the scenario's: step:amplitude_rad=0.05,start_s=0.1 | "
             "ramp:rate_rad_s=0.2,amplitude_rad=0.1 | sine:amplitude_rad=0.02,frequency_hz=2 | "
             "chirp:amplitude_rad=0.02,f0_hz=0.5,f1_hz=10 | csv:path=profile.csv",
    )
    if law:
        group.add_argument("--law", default=None, choices=LAW_NAMES, help="control law (default: the scenario's)")
        group.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=VALUE",
                           help="controller setting override, repeatable (see `hil design --help-settings`)")


def add_run_dir_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run-dir", type=Path, default=None,
                        help="where the run's logs go (default: runs/<time>-<scenario>/)")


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
            raise SetupError(f"--reference {spec!r}: unknown key {key!r} (known: "
                             f"{', '.join(n for n in fields if n != 'kind')})")
        try:
            values[key] = Path(raw) if key == "path" else float(raw)
        except ValueError:
            raise SetupError(f"--reference {spec!r}: {key} must be a number, got {raw!r}") from None
    return CommandSpec(**values)


def parse_settings(items: list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise SetupError(f"--set {item!r}: expected KEY=VALUE")
        out[key.strip()] = value.strip()
    return out


@dataclass
class RigSetup:
    """A scenario resolved for running."""

    scenario: Scenario
    duration_s: float
    reference: Reference
    law_name: str
    settings: ControllerSettings | None
    """None where no law is chosen (the emulator's command line)."""
    seed: int
    control_period_s: float

    def design(self) -> ControllerDesign:
        from hil.control.design import DesignError, build_design

        if self.settings is None:
            raise SetupError("no controller settings: this command line has no --law")
        try:
            return build_design(self.scenario.params, self.control_period_s, self.settings, law_name=self.law_name)
        except DesignError as exc:
            raise SetupError(f"design refused: {exc}") from exc

    def law(self, design: ControllerDesign | None = None) -> ControlLaw:
        from hil.control.registry import UnknownLawError, make_law

        try:
            return make_law(self.law_name, design or self.design())
        except UnknownLawError as exc:
            raise SetupError(str(exc)) from exc


def resolve(args: argparse.Namespace) -> RigSetup:
    """Scenario, reference, law and settings from the parsed arguments."""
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
    law_name = getattr(args, "law", None) or scenario.controller.law or "paper"
    settings = None
    if hasattr(args, "law"):  # only the controller side designs (the emulator does not import scipy.signal)
        from hil.control.registry import UnknownLawError, settings_for_law
        from hil.control.settings import SettingsError

        overrides: dict[str, Any] = {**dict(scenario.controller.settings),
                                     **parse_settings(getattr(args, "settings", []) or [])}
        if not getattr(args, "lockstep", False):
            # A realtime rig applies each command one period later: design (and check) for it.
            overrides.setdefault("transport_delay_ticks", 1)
        try:
            settings = settings_for_law(law_name, overrides)
        except (SettingsError, UnknownLawError) as exc:
            raise SetupError(str(exc)) from exc
    seed = int(args.seed) if getattr(args, "seed", None) is not None else scenario.seed
    period = float(getattr(args, "period", None) or scenario.control_period_s)
    if not 1e-4 <= period <= 0.1:
        raise SetupError(f"--period must be in [0.0001, 0.1] s, got {period}")
    return RigSetup(scenario, duration, reference, law_name, settings, seed, period)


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
    several can boot in parallel before the caller starts them all.
    """
    if args.rerun.disabled:
        return None, NoTelemetry()
    from hil.telemetry import TelemetryPublisher, TickBuffer, controller_schema, plant_schema

    schema = controller_schema() if schema_name == "controller" else plant_schema()
    buffer = TickBuffer(schema, capacity=16384)
    publisher = TelemetryPublisher(
        [buffer], args.rerun, recording_id=args.recording_id, default_save_path=run_dir / file_name,
        blueprint_schemas=[controller_schema(), plant_schema()],
    )
    if start:
        publisher.start()
    return buffer, publisher
