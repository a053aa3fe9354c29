"""Designs at other control periods (200-500 Hz): the defaults adapt, the loop settles."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from hil.cli import main
from hil.control.design import DesignError, build_design
from hil.control.registry import LAW_NAMES, design_law, settings_for_law
from hil.control.settings import REFERENCE_PERIOD_S, ControllerSettings, SettingsError
from hil.params import RigParameters

PARAMS = RigParameters.paper()


@pytest.mark.parametrize("period_s", [2e-3, 5e-3])
@pytest.mark.parametrize("law", LAW_NAMES)
def test_default_design_passes_the_coupled_check_at_slower_periods(law: str, period_s: float) -> None:
    design = design_law(law, PARAMS, period_s, settings_for_law(law)).design
    assert len(design.coupled) == 14
    for c in design.coupled:
        assert np.max(np.abs(c.eigenvalues_z)) < 1.0
        assert c.slowest_rad_s <= -design.settings.stability_margin_rad_s
        assert c.gain_margin_high > 1.0


def test_one_millisecond_settings_are_left_alone() -> None:
    settings = settings_for_law("paper+force-eq")
    assert settings.for_period(REFERENCE_PERIOD_S) is settings
    assert build_design(PARAMS, 1e-3, settings).settings is settings


def test_rule_slows_the_observer_and_scales_the_gains() -> None:
    base = ControllerSettings()
    at5 = base.for_period(5e-3)
    poles = np.array(at5.observer_poles_rad_s, dtype=complex)
    ratio = poles / np.array(base.observer_poles_rad_s, dtype=complex)
    np.testing.assert_allclose(ratio, ratio[0])  # one common factor: same pattern
    assert np.max(np.abs(poles.real)) * 5e-3 == pytest.approx(base.observer_max_sT)
    assert np.max(np.abs(poles.imag)) * 5e-3 < math.pi  # inside the Nyquist band
    assert at5.k_deflection == pytest.approx(base.k_deflection / 5.0)
    assert at5.kp_force == pytest.approx(base.kp_force / 5.0)
    assert at5.ki_force == pytest.approx(base.ki_force / 5.0)
    assert not at5.period_scaling and at5.for_period(5e-3) is at5  # literal: not scaled twice
    at2 = base.for_period(2e-3)
    assert at2.observer_poles_rad_s == base.observer_poles_rad_s  # |s| T <= 3 already
    assert at2.kp_force == pytest.approx(base.kp_force / 2.0)
    with pytest.raises(SettingsError, match="control period"):
        base.for_period(0.0)
    with pytest.raises(SettingsError, match="observer_max_sT"):
        ControllerSettings(observer_max_sT=4.0)


def test_without_the_rule_slower_periods_are_refused() -> None:
    literal = {"period_scaling": "false"}
    with pytest.raises(DesignError, match="observer poles not placed"):
        design_law("none", PARAMS, 5e-3, settings_for_law("none", literal))
    with pytest.raises(DesignError, match="coupled closed loop of law 'deflection'"):
        design_law("deflection", PARAMS, 2e-3, settings_for_law("deflection", literal))


@pytest.mark.parametrize("law", LAW_NAMES)
def test_hil_sim_at_five_milliseconds_settles_within_one_percent(law: str, tmp_path: Path) -> None:
    out = tmp_path / "m.json"
    assert main(["sim", "--scenario", "paper", "--law", law, "--period", "0.005", "--metrics", str(out)]) == 0
    m = json.loads(out.read_text())
    ref = m["theta_ref_final_rad"]
    assert ref == pytest.approx(0.05)
    assert abs(m["theta_final_rad"] - ref) <= 0.01 * abs(ref)
    assert m["settling_time_s"] is not None and m["settling_time_s"] < 0.5


def test_hil_sim_refuses_a_bad_period(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--period", "-1", "--duration", "0.01"]) == 2
    assert "--period" in capsys.readouterr().err
