"""``plant-emulator`` command line: bad options are one line and exit 2, before any bus is opened."""

from __future__ import annotations

import pytest

from plant_emulator.cli import main


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--substep", "0.0003"], "not a positive whole multiple"),  # 1 ms period is not whole 300 us substeps
        (["--substep", "0.01"], "substep_s must be in (0, 0.005]"),
        (["--substep=-1e-4"], "substep_s must be in (0, 0.005]"),
        (["--period", "0.0015", "--substep", "0.001"], "not a positive whole multiple"),
    ],
)
def test_a_bad_substep_is_refused_in_one_line(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["--scenario", "paper", "--rerun", "none", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("plant-emulator: --substep") and message in err and "\n" not in err


def test_a_command_latency_of_a_period_or_more_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--scenario", "paper", "--rerun", "none", "--lockstep", "--command-latency", "10"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--command-latency 10" in err and "below the 10 substeps" in err and "\n" not in err


def test_a_negative_command_latency_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--command-latency", "-1"])
    assert exc.value.code == 2 and "must be >= 0 substeps" in capsys.readouterr().err
