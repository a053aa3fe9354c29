"""The coupled design check and ``hil design``."""

from __future__ import annotations

import numpy as np
import pytest

from hil.cli import main
from hil.control.check import check_coupled
from hil.control.design import DesignError, build_design
from hil.control.registry import LAW_NAMES, design_law, law_factory, settings_for_law
from hil.control.settings import ControllerSettings, SettingsError
from hil.params import RigParameters

PARAMS = RigParameters.paper()


@pytest.mark.parametrize("law", LAW_NAMES)
def test_default_design_is_stable_when_coupled(law: str) -> None:
    design = design_law(law, PARAMS, 1e-3, settings_for_law(law)).design
    # 2 operating points x 7 subsets of healthy channels.
    assert len(design.coupled) == 14
    for c in design.coupled:
        assert np.max(np.abs(c.eigenvalues_z)) < 1.0
        assert c.slowest_rad_s <= -design.settings.stability_margin_rad_s
        assert c.gain_margin_high > 1.0


def test_coupled_loop_has_plant_observer_and_reference_states() -> None:
    design = build_design(PARAMS, 1e-3)
    c = check_coupled(design, law_factory("none"))
    # plant, three observers, reference model, and the commands in flight (one per channel at 300 us)
    assert c.eigenvalues_z.shape == (14 + 18 + 6 + 3,)


def test_unstable_coupled_design_is_refused() -> None:
    # A per-channel-stable design whose coupled loop is unstable: a high force-eq gain.
    settings = ControllerSettings(kp_force=2e-4, ki_force=0.0)
    with pytest.raises(DesignError, match="unstable"):
        design_law("force-eq", PARAMS, 1e-3, settings)


def test_moving_hydraulic_poles_is_checked_not_assumed() -> None:
    # A strongly synchronising per-channel design can be unstable coupled.
    settings = settings_for_law("deflection", {"k_deflection": 5000.0})
    with pytest.raises(DesignError, match="coupled closed loop"):
        design_law("deflection", PARAMS, 1e-3, settings)


def test_invalid_settings_are_refused() -> None:
    with pytest.raises(SettingsError, match="spool_pole_rad_s"):
        ControllerSettings(spool_pole_rad_s=10.0)
    with pytest.raises(SettingsError, match="unknown controller setting"):
        ControllerSettings().with_overrides({"no_such_gain": "1"})
    with pytest.raises(SettingsError, match="observer poles must be stable"):
        ControllerSettings().with_overrides({"observer_poles_rad_s": "1,-2,-3,-4,-5,-6"})


def test_hil_design_prints_and_refuses(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["design"]) == 0
    out = capsys.readouterr().out
    assert "modal poles" in out and "coupled eigenvalues" in out and "P (scaled) eigenvalues" in out
    assert main(["design", "--law", "force-eq", "--set", "kp_force=2e-4", "--set", "ki_force=0"]) == 2
    err = capsys.readouterr().err
    assert "design refused" in err and "unstable" in err


def test_h_from_bound_and_per_law_defaults() -> None:
    design = build_design(PARAMS, 1e-3, ControllerSettings(h_from_bound=True))
    assert design.h_A == pytest.approx(design.for_n(3).h_bound_A)
    assert design.h_A > design.settings.current_limit_A  # the bound is far too conservative here
    combo = settings_for_law("paper+force-eq", {"ki_force": "2e-4"})
    assert combo.k_s == 10.0 and combo.k_deflection == 0.0, "the paper's law as written"
    assert combo.kp_force == ControllerSettings().kp_force and combo.ki_force == pytest.approx(2e-4)
