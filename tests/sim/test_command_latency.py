"""``hil sim`` with a command latency of L substeps: period k holds the command of sample k-1 over its
first L substeps, the command of sample k after (docs/model.md); L = 0 is the zero-delay loop."""

from __future__ import annotations

import numpy as np
import pytest

from hil.cli import main as hil_main
from hil.params import DEFAULT_COMMAND_LATENCY_S, RigParameters
from hil.reference import Step
from hil.sim import SimError, SimResult, run_closed_loop
from plant_emulator.latency import default_latency_substeps, latency_substeps
from plant_emulator.model import Plant
from tests.runtime.conftest import law

PERIOD_S = 1e-3


def run(latency: int, duration_s: float = 0.08) -> tuple[SimResult, Plant]:
    plant = Plant(RigParameters.paper())
    result = run_closed_loop(
        plant,
        law("paper"),
        Step(0.05, 0.01),
        duration_s=duration_s,
        control_period_s=PERIOD_S,
        command_latency_substeps=latency,
    )
    return result, plant


@pytest.mark.parametrize("latency", [0, 1, 3, 9])
def test_the_plant_follows_the_latency_semantics(latency: int) -> None:
    """Replaying the recorded commands by hand with the stated semantics gives the loop's states, to the bit."""
    result, _ = run(latency)
    by_hand = Plant(RigParameters.paper())
    h = by_hand.substep_s
    previous = np.zeros(3)
    n = len(result.t)
    current = result.current
    for k in range(n):
        np.testing.assert_array_equal(by_hand.state.theta_rad, result.theta[k])
        np.testing.assert_array_equal(by_hand.state.force_N, result.force[k])
        if k == n - 1:
            break
        if latency:
            by_hand.step(previous, latency * h)
            by_hand.step(current[k], (10 - latency) * h)
        else:
            by_hand.step(current[k], PERIOD_S)
        previous = current[k]


def test_the_latency_changes_the_trajectory() -> None:
    zero, _ = run(0)
    late, _ = run(3)
    assert np.abs(zero.spool - late.spool).max() > 1e-8


@pytest.mark.parametrize("latency", [-1, 10, 2.5, True])
def test_a_latency_outside_one_period_is_refused(latency: object) -> None:
    with pytest.raises(SimError, match=r"command latency must be a whole number of substeps in 0\.\.9"):
        run(latency, duration_s=0.002)  # type: ignore[arg-type]


def test_the_default_is_the_measured_realtime_latency_in_substeps() -> None:
    assert default_latency_substeps(1e-4) == latency_substeps(DEFAULT_COMMAND_LATENCY_S, 1e-4)
    assert latency_substeps(3e-4, 1e-4) == 3 and latency_substeps(3.01e-4, 1e-4) == 4
    assert latency_substeps(0.0) == 0


def test_hil_sim_takes_the_flag_and_refuses_a_bad_one(capsys: pytest.CaptureFixture[str]) -> None:
    assert hil_main(["sim", "--law", "none", "--duration", "0.05", "--command-latency", "12"]) == 2
    assert "command latency must be" in capsys.readouterr().err
    assert hil_main(["sim", "--law", "none", "--duration", "0.05", "--command-latency", "2"]) == 0
    assert "peak_force_spread_N" in capsys.readouterr().out
