"""Truth CSV: the text of every row is exactly the original format (written from the journal at close), and
every row is on disk, in the journal, as soon as written."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.params import RigParameters
from plant_emulator.model import ChannelMode, Plant, PlantState
from plant_emulator.truth import TRUTH_COLUMNS, TruthWriter, journal_path, read_truth


def reference_row(
    tick: int, state: PlantState, current_A: np.ndarray, modes: np.ndarray, fail_safe: np.ndarray, command_age: int
) -> str:
    """The row as the first TruthWriter wrote it (kept here as the definition of the format)."""
    row: list[object] = [tick, repr(state.time_s), repr(state.theta_rad), repr(state.theta_dot_rad_s)]
    for arr in (state.position_m, state.velocity_m_s, state.load_pressure_Pa, state.spool_m, state.force_N, current_A):
        row += [repr(float(v)) for v in arr]
    row += [int(m) for m in modes] + [int(bool(f)) for f in fail_safe]
    row += [repr(state.external_torque_Nm), command_age]
    return ",".join(map(str, row)) + "\n"


floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -0.0, 1e-300, 5e-324, 0.1]))
triples = st.lists(floats, min_size=3, max_size=3).map(np.array)


Row = tuple[int, PlantState, np.ndarray, np.ndarray, np.ndarray, int]


@st.composite
def rows(draw: st.DrawFn) -> Row:
    state = PlantState(
        time_s=draw(floats),
        theta_rad=draw(floats),
        theta_dot_rad_s=draw(floats),
        position_m=draw(triples),
        velocity_m_s=draw(triples),
        load_pressure_Pa=draw(triples),
        spool_m=draw(triples),
        force_N=draw(triples),
        mode=(ChannelMode.ACTIVE,) * 3,
        external_torque_Nm=draw(floats),
        supply_pressure_Pa=np.full(3, 2.1e7),
        jammed=(False,) * 3,
    )
    modes = np.array(draw(st.lists(st.integers(0, 2), min_size=3, max_size=3)))
    fail_safe = np.array(draw(st.lists(st.booleans(), min_size=3, max_size=3)))
    return draw(st.integers(0, 10**9)), state, draw(triples), modes, fail_safe, draw(st.integers(-3, 10**6))


@settings(max_examples=100, deadline=None)
@given(cases=st.lists(rows(), min_size=1, max_size=5))
def test_rows_are_the_reference_text_and_on_disk_at_once(
    tmp_path_factory: pytest.TempPathFactory, cases: list[Row]
) -> None:
    folder = tmp_path_factory.mktemp("truth")
    path, sample_path = folder / "truth.csv", folder / "from_samples.csv"
    writer, sample_writer = TruthWriter(path), TruthWriter(sample_path)
    expected = ",".join(TRUTH_COLUMNS) + "\n"
    for n, (tick, state, current, modes, fail_safe, age) in enumerate(cases, 1):
        writer.write(tick, state, current, modes, fail_safe, age)
        # the node's form: the sampled state vector and forces in one array, modes a tuple of ints
        vector = np.concatenate(
            [
                [state.theta_rad, state.theta_dot_rad_s],
                state.position_m,
                state.velocity_m_s,
                state.load_pressure_Pa,
                state.spool_m,
                state.force_N,
            ]
        )
        sample_writer.write_sample(
            tick, state.time_s, vector, current, tuple(modes.tolist()), fail_safe, state.external_torque_Nm, age
        )
        expected += reference_row(tick, state, current, modes, fail_safe, age)
        # nothing waits in a buffer (a killed emulator loses no row): the journal reads back every row now
        for p in (path, sample_path):
            assert not p.exists() and len(read_truth(p)["tick"]) == n
    writer.close()
    sample_writer.close()
    assert writer.rows == sample_writer.rows == len(cases)
    assert path.read_text() == expected
    assert sample_path.read_text() == expected
    assert not journal_path(path).exists() and not journal_path(sample_path).exists()


def test_a_plant_trajectory_and_list_arguments(tmp_path: Path) -> None:
    plant = Plant(RigParameters.paper())
    writer = TruthWriter(tmp_path / "truth.csv")
    expected = ",".join(TRUTH_COLUMNS) + "\n"
    current = np.array([0.01, -0.004, 0.0])
    for k in range(30):
        state = plant.state
        modes, fail_safe = np.array([0, 1, 2]), np.array([k % 2 == 0, False, True])
        if k % 3:
            writer.write(k, state, current, modes, fail_safe, k)
        else:  # the node passes the modes as a list
            writer.write(k, state, current, modes.tolist(), fail_safe, k)
        expected += reference_row(k, state, current, modes, fail_safe, k)
        plant.step(current, 1e-3)
    writer.close()
    assert (tmp_path / "truth.csv").read_text() == expected
    assert not math.isnan(plant.state.theta_rad)
