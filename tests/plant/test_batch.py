"""A batch of N rigs steps exactly like N single rigs."""

from __future__ import annotations

import numpy as np
import pytest

from hil.params import RigParameters
from plant_emulator.batch import BatchPlant
from plant_emulator.faults import ConstantLoad, FaultSet, SupplyPressureLoss, ValveJam, ValveNullBias
from plant_emulator.model import ChannelMode, ModelError, Plant
from plant_emulator.reference import MAX_GROUPS


def _compare(params_list: list[RigParameters], faults: list[FaultSet | None], periods: int = 150) -> None:
    batch = BatchPlant(params_list, faults=faults)
    singles = [Plant(p, faults=f) for p, f in zip(params_list, faults, strict=True)]
    rng = np.random.default_rng(42)
    n = len(params_list)
    for k in range(periods):
        current = rng.normal(0.0, 0.02, (n, 3))
        if k == 50:  # mode changes on some rigs only
            batch.set_mode(0, 1, ChannelMode.DAMPING)
            singles[0].set_mode(1, ChannelMode.DAMPING)
        if k == 100:
            batch.set_mode(0, 1, ChannelMode.ACTIVE)
            singles[0].set_mode(1, ChannelMode.ACTIVE)
        batch.step(current, 1e-3)
        for j, plant in enumerate(singles):
            plant.step(current[j], 1e-3)
    expected = np.array([p.state_vector() for p in singles])
    scale = np.abs(expected).max(axis=0) + 1e-300
    np.testing.assert_allclose(batch.state_vectors() / scale, expected / scale, rtol=0, atol=1e-12)
    np.testing.assert_allclose(batch.force_N, np.array([p.state.force_N for p in singles]), rtol=1e-9, atol=1e-6)
    for j, plant in enumerate(singles):
        assert batch.state(j).mode == plant.state.mode
        assert batch.state(j).jammed == plant.state.jammed
    assert batch.time_s == pytest.approx(singles[0].time_s)


def test_grouped_batch_equals_singles() -> None:
    params = [RigParameters.paper(), RigParameters.identical(), RigParameters.paper()]
    faults: list[FaultSet | None] = [
        None,
        FaultSet.of(ValveJam(2, start_s=0.03, end_s=0.09), ConstantLoad(500.0, start_s=0.02)),
        FaultSet.of(ValveNullBias(0, 0.003, start_s=0.01), SupplyPressureLoss(1, 2e6, 0.02, start_s=0.04)),
    ]
    _compare(params, faults)


def test_stacked_batch_equals_singles() -> None:
    # more distinct parameter sets than MAX_GROUPS: per-rig matrices
    params = [RigParameters.paper().with_channel(0, kqx=2.6 + 0.05 * i) for i in range(MAX_GROUPS + 3)]
    faults: list[FaultSet | None] = [None] * len(params)
    faults[3] = FaultSet.of(ValveJam(0, start_s=0.05))
    _compare(params, faults, periods=100)


def test_batch_shapes_and_errors() -> None:
    batch = BatchPlant([RigParameters.paper()] * 5)
    batch.step(np.full((5, 3), 0.01), 2e-3)
    assert batch.state_vectors().shape == (5, 14)
    assert batch.position_m.shape == (5, 3) and batch.theta_rad.shape == (5,)
    assert batch.force_N.shape == (5, 3) and batch.external_torque_Nm.shape == (5,)
    with pytest.raises(ModelError, match="shape"):
        batch.step(np.zeros((4, 3)), 1e-3)
    with pytest.raises(ModelError, match="whole multiple"):
        batch.step(np.zeros((5, 3)), 3e-5)
