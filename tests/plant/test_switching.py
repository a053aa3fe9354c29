"""A step whose currents switch inside it (commands applied on arrival, a fixed command latency):
the compiled kernel against its numpy reference, and against plain steps where the bits must agree."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.params import N_CHANNELS, RigParameters
from plant_emulator.faults import FaultSet, ValveNullBias
from plant_emulator.model import ChannelMode, ModelError, Plant
from plant_emulator.reference import ReferencePlant
from tests.plant.test_kernels import SETTINGS, assert_close

PERIOD_S, SUBSTEPS = 1e-3, 10


@st.composite
def switch_schedules(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray]:
    """Up to 4 segments per period: sorted starts from 0 (repeats allowed: empty segments), random currents."""
    m = draw(st.integers(1, 4))
    starts = sorted(draw(st.lists(st.integers(0, SUBSTEPS - 1), min_size=m - 1, max_size=m - 1)))
    amplitude = draw(st.sampled_from([0.01, 0.3]))
    seed = draw(st.integers(0, 2**32 - 1))
    currents = np.random.default_rng(seed).normal(0.0, amplitude, (m, N_CHANNELS))
    return currents, np.array([0, *starts], dtype=np.int64)


@SETTINGS
@given(
    st.lists(switch_schedules(), min_size=5, max_size=30),
    st.booleans(),
    st.sampled_from([None, 1]),
)
def test_switching_kernel_follows_the_reference(
    periods: list[tuple[np.ndarray, np.ndarray]], bias: bool, damped: int | None
) -> None:
    faults = FaultSet.of(ValveNullBias(1, 0.02, start_s=0.002)) if bias else FaultSet()
    params = RigParameters.paper()
    fast, ref = Plant(params, faults=faults), ReferencePlant(params, faults=faults)
    for k, (currents, starts) in enumerate(periods):
        if damped is not None and k == 3:
            fast.set_mode(damped, ChannelMode.DAMPING)
            ref.set_mode(damped, ChannelMode.DAMPING)
        fast.step_switching(currents, starts, PERIOD_S)
        ref.step_switching(currents, starts, PERIOD_S)
        assert_close(fast.state_vector(), ref.state_vector(), k)
    assert fast.time_s == pytest.approx(len(periods) * PERIOD_S)


@SETTINGS
@given(st.lists(switch_schedules(), min_size=3, max_size=20))
def test_segments_give_the_bits_of_plain_steps(periods: list[tuple[np.ndarray, np.ndarray]]) -> None:
    """Without faults, m segments are m plain steps of the segments' lengths, to the bit."""
    params = RigParameters.paper()
    switching, plain = Plant(params), Plant(params)
    for currents, starts in periods:
        switching.step_switching(currents, starts, PERIOD_S)
        bounds = [*starts.tolist(), SUBSTEPS]
        for s in range(len(starts)):
            length = bounds[s + 1] - bounds[s]
            if length:
                plain.step(currents[s], length * plain.substep_s)
        np.testing.assert_array_equal(switching.state_vector(), plain.state_vector())


def test_one_segment_is_a_plain_step_and_a_late_switch_differs() -> None:
    params = RigParameters.paper()
    one, plain, late = Plant(params), Plant(params), Plant(params)
    cmd = np.array([[0.05, 0.04, 0.06]])
    previous_and_cmd = np.array([[0.0, 0.0, 0.0], [0.05, 0.04, 0.06]])
    for _ in range(20):
        one.step_switching(cmd, np.array([0], dtype=np.int64), PERIOD_S)
        plain.step(cmd[0], PERIOD_S)
        late.step_switching(previous_and_cmd, np.array([0, 3], dtype=np.int64), PERIOD_S)
    np.testing.assert_array_equal(one.state_vector(), plain.state_vector())
    assert np.abs(late.state.spool_m - plain.state.spool_m).max() > 1e-7  # the latency is visible


@pytest.mark.parametrize(
    ("currents", "starts", "match"),
    [
        (np.zeros((2, 3)), np.array([1, 3], dtype=np.int64), "start at 0"),
        (np.zeros((2, 3)), np.array([0, 10], dtype=np.int64), "below 10"),
        (np.zeros((3, 3)), np.array([0, 5, 2], dtype=np.int64), "not decrease"),
        (np.full((1, 3), np.nan), np.array([0], dtype=np.int64), "finite"),
        (np.zeros((2, 2)), np.array([0, 1], dtype=np.int64), r"\(m, 3\)"),
        (np.zeros((2, 3)), np.array([0, 1]).astype(np.int32), "int64"),
    ],
)
def test_bad_switches_are_refused(currents: np.ndarray, starts: np.ndarray, match: str) -> None:
    plant = Plant(RigParameters.paper())
    before = plant.state_vector()
    with pytest.raises(ModelError, match=match):
        plant.step_switching(currents, starts, PERIOD_S)
    np.testing.assert_array_equal(plant.state_vector(), before)
    assert plant.time_s == 0.0
