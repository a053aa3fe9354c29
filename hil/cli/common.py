"""Arguments and set-up shared by the ``hil`` subcommands that run the controller.

What both nodes' commands share (scenario, reference, run directory, telemetry, stop
handlers) is in :mod:`hil.node_cli` and re-exported here; this module adds the law and its
settings (``--law``, ``--set key=value``) and :meth:`RigSetup.designed_law`, the one place
a subcommand gets its checked design and law (designed now, or loaded from a design file).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hil.node_cli import (
    NoTelemetry,
    ScenarioSetup,
    SetupError,
    add_run_dir_argument,
    fail,
    install_stop_handlers,
    make_run_dir,
    parse_reference,
    resolve_scenario,
    start_telemetry,
    write_json,
)
from hil.node_cli import add_scenario_arguments as add_node_scenario_arguments

if TYPE_CHECKING:
    from hil.control.registry import DesignedLaw
    from hil.control.settings import ControllerSettings

__all__ = [
    "LAW_NAMES",
    "NoTelemetry",
    "RigSetup",
    "SetupError",
    "add_decoder_arguments",
    "add_run_dir_argument",
    "add_scenario_arguments",
    "fail",
    "install_stop_handlers",
    "make_run_dir",
    "parse_reference",
    "parse_settings",
    "resolve",
    "start_telemetry",
    "write_json",
]

LAW_NAMES: tuple[str, ...] = ("none", "paper", "paper-diag", "deflection", "force-eq", "paper+force-eq", "lqr")
"""Mirrors :data:`hil.control.registry.LAW_NAMES` (checked by a test): ``--help`` loads no control code."""


def add_decoder_arguments(parser: argparse.ArgumentParser, summary: str) -> None:
    """The options of a command that decodes frames with the DBC into the dashboard (``hil monitor``,
    ``hil replay``): the bus (python-can's ``-i``/``-c``/``-b``...), ``--dbc``, ``--summary-json`` (``summary``
    says what is written), the run folder and ``--rerun``. Imported when a command registers, not with
    this module: the CLI's start-up stays light."""
    from hil.telemetry.sinks import add_rerun_argument
    from hil.wire.bus import add_bus_arguments

    add_bus_arguments(parser)
    parser.add_argument("--dbc", type=Path, default=None, help="DBC file (default: the rig's)")
    parser.add_argument("--summary-json", type=Path, default=None, metavar="FILE", help=f"write {summary} here")
    add_run_dir_argument(parser)
    add_rerun_argument(parser)


def add_scenario_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``scenario`` group of :func:`hil.node_cli.add_scenario_arguments` plus ``--law`` and ``--set``."""
    group = add_node_scenario_arguments(parser)
    group.add_argument(
        "--law", default=None, choices=LAW_NAMES, help="control law (default: the scenario's, else paper-diag)"
    )
    group.add_argument(
        "--set",
        dest="settings",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="controller setting override, repeatable (see `hil design --help-settings`)",
    )


def parse_settings(items: list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise SetupError(f"--set {item!r}: expected KEY=VALUE")
        out[key.strip()] = value.strip()
    return out


@dataclass
class RigSetup(ScenarioSetup):
    """A scenario resolved for running the controller: the law and its settings too."""

    law_name: str
    settings: ControllerSettings

    def designed_law(self, design_file: Path | None = None) -> DesignedLaw:
        """The checked design and its law: designed now (scipy), or loaded from ``design_file`` (numpy only).

        Raises
        ------
        SetupError
            If the design is refused, or the file does not match this set-up (one line each).
        """
        from hil.control.design import DesignError
        from hil.control.design_file import DesignFileError
        from hil.control.registry import UnknownLawError, design_law, saved_law

        params, period = self.scenario.params, self.control_period_s
        try:
            if design_file is not None:
                return saved_law(design_file, self.law_name, params, period, self.settings)
            return design_law(self.law_name, params, period, self.settings)
        except DesignFileError as exc:
            raise SetupError(f"--design {exc}") from exc
        except DesignError as exc:
            raise SetupError(f"design refused: {exc}") from exc
        except UnknownLawError as exc:
            raise SetupError(str(exc)) from exc


def resolve(args: argparse.Namespace) -> RigSetup:
    """Scenario, reference, law and settings from the parsed arguments.

    Raises
    ------
    SetupError
        For anything :func:`hil.node_cli.resolve_scenario` refuses, an unknown law or a bad setting.
    """
    from hil.control.registry import UnknownLawError, settings_for_law
    from hil.control.settings import SettingsError
    from hil.scenario import DEFAULT_LAW

    base = resolve_scenario(args)
    scenario = base.scenario
    law_name = getattr(args, "law", None) or scenario.controller.law or DEFAULT_LAW
    overrides: dict[str, Any] = {
        **dict(scenario.controller.settings),
        **parse_settings(getattr(args, "settings", []) or []),
    }
    try:
        settings = settings_for_law(law_name, overrides)
    except (SettingsError, UnknownLawError) as exc:
        raise SetupError(str(exc)) from exc
    return RigSetup(
        base.scenario, base.duration_s, base.reference, base.seed, base.control_period_s, law_name, settings
    )
