"""No spurious force fight with identical channels; a real one with the paper's mismatch."""

from __future__ import annotations

import numpy as np

from hil.params import RigParameters
from plant_emulator.model import Plant


def _forces(params: RigParameters, current: list[float], periods: int) -> np.ndarray:
    plant = Plant(params)
    out = []
    for _ in range(periods):
        plant.step(np.array(current), 1e-3)
        out.append(plant.state.force_N)
    return np.array(out)


def test_identical_channels_identical_forces() -> None:
    forces = _forces(RigParameters.identical(), [0.02, 0.02, 0.02], 200)
    spread = np.ptp(forces, axis=1)
    assert np.abs(forces).max() > 1.0  # forces are not all zero
    # F = K (x - r theta) with K = 4e8 N/m: 1e-6 N is 2.5e-15 m of piston travel, the
    # round-off of positions ~1e-2 m; a real asymmetry gives newtons to kilonewtons.
    assert spread.max() <= 1e-6


def test_paper_mismatch_fights() -> None:
    forces = _forces(RigParameters.paper(), [0.02, 0.02, 0.02], 200)
    spread = np.ptp(forces, axis=1)
    # KQx 2.7 / 2.8 / 2.9: channel 3 pushes, channel 1 holds back (several kN)
    assert spread.max() > 1000.0
    assert forces[-1, 2] > forces[-1, 1] > forces[-1, 0]
