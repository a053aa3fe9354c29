"""The plant's state layout (hil.params) is the one the plant model reads and writes."""

from __future__ import annotations

import numpy as np

from hil.params import N_STATES, POSITION, PRESSURE, SPOOL, STATE_NAMES, THETA, THETA_DOT, VELOCITY, RigParameters
from plant_emulator.model import Plant


def test_the_layout_covers_the_state_vector_once() -> None:
    blocks = (POSITION, VELOCITY, PRESSURE, SPOOL)
    covered = [THETA, THETA_DOT, *(i for block in blocks for i in range(N_STATES)[block])]
    assert sorted(covered) == list(range(N_STATES)) and len(STATE_NAMES) == N_STATES
    assert [STATE_NAMES[i] for i in (THETA, THETA_DOT)] == ["theta", "theta_dot"]
    for block, stem in ((POSITION, "x"), (VELOCITY, "xdot"), (PRESSURE, "P"), (SPOOL, "xv")):
        assert STATE_NAMES[block] == tuple(f"{stem}_{n}" for n in (1, 2, 3))


def test_the_plant_state_reads_each_quantity_where_the_layout_puts_it() -> None:
    plant = Plant(RigParameters.paper())
    z = np.arange(1.0, N_STATES + 1.0) * 1e-3
    plant.set_state_vector(z)
    state = plant.state
    assert (state.theta_rad, state.theta_dot_rad_s) == (z[THETA], z[THETA_DOT])
    for got, block in (
        (state.position_m, POSITION),
        (state.velocity_m_s, VELOCITY),
        (state.load_pressure_Pa, PRESSURE),
        (state.spool_m, SPOOL),
    ):
        np.testing.assert_array_equal(got, z[block])
