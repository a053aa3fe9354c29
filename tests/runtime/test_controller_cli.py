"""`hil controller` options that configure the health monitor."""

from __future__ import annotations

import argparse

import pytest

from hil.cli import build_parser
from hil.cli.common import resolve
from hil.cli.controller import controller_config


def parse(*argv: str) -> argparse.Namespace:
    return build_parser().parse_args(["controller", "-i", "virtual", "-c", "cli-test", *argv])


def test_the_monitor_counts_come_from_the_command_line() -> None:
    args = parse("--failed-after", "50", "--implausible-after", "25")
    setup = resolve(args)
    health = controller_config(args, setup).health
    assert (health.timeout_ticks, health.implausible_count) == (50, 25)
    defaults = controller_config(parse(), setup).health
    assert (defaults.timeout_ticks, defaults.implausible_count) == (3, 3)


@pytest.mark.parametrize("value", ["0", "-2", "three"])
def test_a_bad_count_is_a_usage_error(value: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        parse("--implausible-after", value)
    assert exc.value.code == 2
    assert "--implausible-after" in capsys.readouterr().err
