"""The stepping model against a tight solve_ivp solution of the same nonlinear ODE."""

from __future__ import annotations

import numpy as np

from hil.params import RigParameters
from plant_emulator.bench import normalised_rms_error, plant_run, reference_run, sweep_currents

TOLERANCE = 0.01  # normalised RMS error of F_1..F_3 and theta


def test_current_step_matches_reference() -> None:
    # different currents per channel: the rudder moves and the channels fight
    params = RigParameters.paper()
    hold = 5e-3
    currents = np.tile([0.010, 0.012, 0.008], (40, 1))  # 0.2 s
    ours = plant_run(params, currents, hold)
    ref = reference_run(params, currents, hold, rtol=1e-8)
    err = normalised_rms_error(params, ours, ref)
    assert np.all(err <= TOLERANCE), err
    # the run is not trivial: the rudder moved and the forces are large
    assert abs(ref[-1, 0]) > 1e-3
    assert np.abs(ref[:, 2:5]).max() > 0.0


def test_current_sine_sweep_matches_reference() -> None:
    params = RigParameters.paper()
    hold = 5e-3
    currents = sweep_currents(0.2, hold)
    ours = plant_run(params, currents, hold)
    ref = reference_run(params, currents, hold, rtol=1e-8)
    err = normalised_rms_error(params, ours, ref)
    assert np.all(err <= TOLERANCE), err


def test_error_falls_with_the_substep() -> None:
    # second-order scheme: halving the substep cuts the error (would fail for a broken correction)
    params = RigParameters.paper()
    hold = 5e-3
    currents = sweep_currents(0.1, hold)
    ref = reference_run(params, currents, hold, rtol=1e-10)
    coarse = normalised_rms_error(params, plant_run(params, currents, hold, substep_s=2e-4), ref).max()
    fine = normalised_rms_error(params, plant_run(params, currents, hold, substep_s=1e-4), ref).max()
    assert fine < coarse / 2.5


def test_saturated_orifice_and_reversing_spool_match_reference() -> None:
    # big alternating currents: the spool reverses and the load pressure approaches supply
    params = RigParameters.paper()
    hold = 5e-3
    currents = np.repeat([[0.3, -0.3, 0.3], [-0.3, 0.3, -0.3]], 10, axis=0)
    ours = plant_run(params, currents, hold)
    ref = reference_run(params, currents, hold, rtol=1e-8)
    assert np.abs(ref[:, 8:11]).max() > 0.3 * params.channels[0].supply_pressure
    err = normalised_rms_error(params, ours, ref)
    assert np.all(err <= TOLERANCE), err
