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
    batch = BatchPlant(params_list, faults=faults, command_latency_s=0.0)  # Plant.step: no latency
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


# -- command latency -------------------------------------------------------------------------
def test_latency_applies_the_previous_command_for_the_first_substeps() -> None:
    """Latency L of S substeps == L substeps on the previous command, then S - L on the new one."""
    from hil.params import DEFAULT_COMMAND_LATENCY_S

    params = [RigParameters.paper()] * 6 + [RigParameters.identical()] * 2  # a big group and a small one
    late = BatchPlant(params)  # the default latency
    assert late.command_latency_substeps == round(DEFAULT_COMMAND_LATENCY_S / late.substep_s) > 0
    latency_s = late.command_latency_substeps * late.substep_s
    split = BatchPlant(params, command_latency_s=0.0)
    rng = np.random.default_rng(7)
    previous = np.zeros((len(params), 3))  # after reset the held command is zero
    for _ in range(25):
        current = rng.normal(0.0, 0.03, (len(params), 3))
        late.step(current, 1e-3)
        split.step(previous, latency_s)
        split.step(current, 1e-3 - latency_s)
        previous = current
    assert late.state_vectors().tobytes() == split.state_vectors().tobytes()
    assert late.time_s == pytest.approx(split.time_s)


def test_latency_zero_and_latency_differ() -> None:
    """The comparison above can fail: a latency changes the trajectory."""
    params = [RigParameters.paper()] * 5
    late, prompt = BatchPlant(params), BatchPlant(params, command_latency_s=0.0)
    for plant in (late, prompt):
        plant.step(np.full((5, 3), 0.02), 1e-3)
    assert not np.allclose(late.state_vectors(), prompt.state_vectors(), rtol=1e-6, atol=0)


def test_latency_errors() -> None:
    params = [RigParameters.paper()] * 2
    for bad in (-1e-4, 1.5e-4, float("nan")):
        with pytest.raises(ModelError, match="whole number"):
            BatchPlant(params, command_latency_s=bad)
    batch = BatchPlant(params, command_latency_s=3e-4)
    with pytest.raises(ModelError, match="longer than the latency"):
        batch.step(np.zeros((2, 3)), 3e-4)
    batch.step(np.zeros((2, 3)), 4e-4)  # one substep more than the latency is a step
    with pytest.raises(ModelError, match="threads"):
        BatchPlant(params, threads=0)


# -- threads ---------------------------------------------------------------------------------
def test_threads_step_every_rig_alike() -> None:
    """Parts stepped at once give every rig the states of one thread's step (to rounding: BLAS blocks)."""
    from plant_emulator.batch import PARALLEL_MIN_RIGS

    params = [RigParameters.paper()] * (PARALLEL_MIN_RIGS + 40) + [RigParameters.identical()] * 9
    params += [RigParameters.paper().with_channel(0, kqx=2.6 + 0.05 * i) for i in range(3)]  # groups of one
    faults: list[FaultSet | None] = [None] * len(params)
    faults[5] = FaultSet.of(ValveJam(1, start_s=0.004))
    one, two = BatchPlant(params, faults=faults, threads=1), BatchPlant(params, faults=faults, threads=3)
    assert len(two._parts) == 3 and len(one._parts) == 1
    rng = np.random.default_rng(11)
    for k in range(20):
        current = rng.normal(0.0, 0.03, (len(params), 3))
        if k == 8:
            for plant in (one, two):
                plant.set_mode(len(params) - 1, 2, ChannelMode.DAMPING)
        one.step(current, 1e-3)
        two.step(current, 1e-3)
    expected = one.state_vectors()
    scale = np.abs(expected).max(axis=0) + 1e-300
    np.testing.assert_allclose(two.state_vectors() / scale, expected / scale, rtol=0, atol=1e-12)


def test_split_groups_gives_each_part_a_share_of_every_group() -> None:
    from plant_emulator.batch import _split_groups
    from plant_emulator.kernels import GEMM_MIN_RIGS

    order = list(range(600))
    group_start = [0, 500, 503, 600]  # a big group, a small one, a middle one
    parts = _split_groups(order, group_start, 2)
    assert len(parts) == 2
    assert sorted(int(k) for o, _ in parts for k in o) == order, "every rig in exactly one part"
    for part_order, part_start in parts:
        assert len(part_start) == len(group_start), "every part lists every group"
        sizes = np.diff(part_start)
        assert all(s == 0 or s >= GEMM_MIN_RIGS or g == 1 for g, s in enumerate(sizes))
        for g in range(3):  # a part's share of group g are rigs of group g
            share = part_order[part_start[g] : part_start[g + 1]]
            assert all(group_start[g] <= k < group_start[g + 1] for k in share)
    assert len(_split_groups(order[:100], [0, 100], 2)) == 1, "a small batch stays on one thread"
