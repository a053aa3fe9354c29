"""The coupled check with one period of transport delay (a realtime rig).

Found on the rig: the zero-delay defaults of paper / force-eq / paper+force-eq ran into a
force-fight limit cycle of 50-75 kN in realtime, the rudder angle staying on command.
"""

from __future__ import annotations

import pytest

from hil.control.design import DesignError
from hil.control.registry import design_law, settings_for_law
from hil.params import RigParameters

PARAMS = RigParameters.paper()


def test_zero_delay_paper_gains_are_refused_when_the_delay_is_modelled() -> None:
    settings = settings_for_law("paper", {"transport_delay_ticks": 1, "k_deflection": 500})
    with pytest.raises(DesignError, match="unstable"):
        design_law("paper", PARAMS, 1e-3, settings)


@pytest.mark.parametrize("law", ["none", "paper", "force-eq", "paper+force-eq"])
def test_realtime_defaults_pass_with_the_delay(law: str) -> None:
    design = design_law(law, PARAMS, 1e-3, settings_for_law(law, {"transport_delay_ticks": 1})).design
    assert design.settings.transport_delay_ticks == 1
    assert all(c.slowest_rad_s < -5.0 for c in design.coupled)


def test_explicit_overrides_win_over_realtime_defaults() -> None:
    settings = settings_for_law("paper", {"transport_delay_ticks": "1", "k_deflection": "100"})
    assert settings.k_deflection == 100.0
    assert settings_for_law("paper").k_deflection == 500.0, "sim / lockstep keep the zero-delay defaults"
