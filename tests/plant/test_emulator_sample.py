"""The emulator's one-call sample (plant_emulator.kernels.emulator_sample) against its numpy specification
(plant_emulator.reference.emulator_sample), property-tested: the same bits in every output.

Both compute the forces, the readings and the feedback values with the same IEEE operations in the same
order, so nothing is left to a tolerance: every output array (state, forces, readings, feedback values,
the telemetry row's state and the stuck rows the call updates) must be the very bits, NaN where the
reference has NaN.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from plant_emulator import kernels, reference
from plant_emulator.kernels import (
    CTX_FAIL_SAFE,
    CTX_LEVER,
    CTX_MODE,
    CTX_SILENT,
    CTX_SIZE,
    CTX_STIFFNESS,
    CTX_SUPPLY_LOW_PA,
    FAULT_OFFSET,
    FAULT_VARIANCE,
    IO_SIZE,
    IO_SUPPLY,
    NOISE_BLOCK,
    OUT_SIZE,
    SENSOR_NOISE,
    SENSOR_ROWS,
    SENSOR_STUCK,
    SENSOR_STUCK_VALUE,
    SPEC_BIAS,
    SPEC_DRIFT,
    SPEC_SIGMA,
    SPEC_VARIANCE,
    STUCK_HOLD,
    STUCK_NO,
    STUCK_NOW,
)

Case = tuple[np.ndarray, int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, float, int]


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal bit for bit, except that any NaN equals any NaN (its payload is not specified)."""
    nan_a, nan_b = np.isnan(a), np.isnan(b)
    return bool(np.array_equal(nan_a, nan_b) and a[~nan_a].tobytes() == b[~nan_b].tobytes())


@st.composite
def cases(draw: st.DrawFn) -> Case:
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    scales = np.array([0.1, 1.0] + [0.05] * 3 + [0.5] * 3 + [1e7] * 3 + [1e-3] * 3)
    buf = rng.standard_normal(42) * np.tile(np.concatenate([scales, np.ones(10), scales]), 2)[:42]
    io = np.zeros(IO_SIZE)
    io[IO_SUPPLY : IO_SUPPLY + 3] = rng.uniform(0.0, 2.5e7, 3)
    ctx = np.zeros(CTX_SIZE)
    ctx[CTX_FAIL_SAFE : CTX_FAIL_SAFE + 3] = rng.integers(0, 2, 3)
    ctx[CTX_MODE : CTX_MODE + 3] = rng.integers(0, 3, 3)
    ctx[CTX_SILENT : CTX_SILENT + 3] = rng.integers(0, 2, 3) * draw(st.sampled_from([0, 1]))
    ctx[CTX_SUPPLY_LOW_PA] = draw(st.sampled_from([5e6, 1.5e7]))
    ctx[CTX_STIFFNESS : CTX_STIFFNESS + 3] = rng.uniform(1e7, 1e9, 3)
    ctx[CTX_LEVER] = rng.uniform(0.05, 0.5)
    sensor = np.zeros((SENSOR_ROWS, 14))
    sensor[SPEC_BIAS] = rng.standard_normal(14) * scales[[2, 3, 4, 2, 3, 4, 8, 9, 10, 11, 12, 13, 0, 1]] * 0.01
    sensor[SPEC_DRIFT] = rng.standard_normal(14) * 1e-3
    sensor[SPEC_VARIANCE] = rng.uniform(0.0, 1.0, 14) ** 2 * draw(st.sampled_from([0.0, 1e-6, 1.0]))
    sensor[SPEC_SIGMA] = np.sqrt(sensor[SPEC_VARIANCE])
    sensor[SENSOR_STUCK] = rng.choice([STUCK_NO, STUCK_HOLD, STUCK_NOW], 14, p=[0.7, 0.15, 0.15])
    sensor[SENSOR_STUCK_VALUE] = rng.standard_normal(14)
    sensor[SENSOR_NOISE:] = rng.standard_normal((NOISE_BLOCK, 14))
    n_faults = draw(st.integers(0, 6))
    fault_ids = np.zeros((2, 8), dtype=np.int64)
    fault_ids[0, :n_faults] = rng.choice([FAULT_OFFSET, FAULT_VARIANCE], n_faults)
    fault_ids[1, :n_faults] = rng.integers(0, 14, n_faults)
    fault_value = np.abs(rng.standard_normal(8))
    t_s = draw(st.floats(0.0, 1e4))
    noise_row = draw(st.sampled_from([-1, SENSOR_NOISE, SENSOR_ROWS - 1, SENSOR_NOISE + 7]))
    return buf, draw(st.integers(0, 1)), io, ctx, sensor, fault_ids, fault_value, n_faults, t_s, noise_row


@settings(max_examples=300, deadline=None)
@given(case=cases())
def test_the_sample_kernel_gives_the_bits_of_its_reference(case: Case) -> None:
    buf, cur, io, ctx, sensor, fault_ids, fault_value, n_faults, t_s, noise_row = case
    outputs = []
    for sample in (kernels.emulator_sample, reference.emulator_sample):
        out, row_state, own_sensor = np.full(OUT_SIZE, -7.0), np.full(14, -7.0), sensor.copy()
        sample(buf.copy(), cur, io, ctx, own_sensor, fault_ids, fault_value, n_faults, t_s, noise_row, out, row_state)
        outputs.append((out, row_state, own_sensor))
    (out, row_state, own_sensor), (ref_out, ref_row_state, ref_sensor) = outputs
    assert same_bits(out, ref_out)
    assert same_bits(row_state, ref_row_state)
    assert same_bits(own_sensor, ref_sensor)
    # and the call did its job: the state of row cur, and the readings only when a noise row was given
    z = buf[0:14] if cur == 0 else buf[28:42]
    assert row_state.tobytes() == z.tobytes()
    if noise_row < 0:
        assert np.all(out[kernels.OUT_READINGS :] == -7.0)
        assert own_sensor.tobytes() == sensor.tobytes()
    else:
        assert not np.any(own_sensor[SENSOR_STUCK] == STUCK_NOW)


def test_a_stuck_sensor_keeps_the_value_it_read_when_it_stuck() -> None:
    sensor = np.zeros((SENSOR_ROWS, 14))
    sensor[SPEC_SIGMA] = 1.0
    sensor[SENSOR_NOISE:] = np.random.default_rng(4).standard_normal((NOISE_BLOCK, 14))
    sensor[SENSOR_STUCK, 5] = STUCK_NOW
    ctx = np.zeros(CTX_SIZE)
    ctx[CTX_STIFFNESS : CTX_STIFFNESS + 3] = 1e8
    out, row_state, io, buf = np.zeros(OUT_SIZE), np.zeros(14), np.zeros(IO_SIZE), np.zeros(42)
    ids, values = np.zeros((2, 1), dtype=np.int64), np.zeros(1)
    readings = []
    for k in range(3):
        kernels.emulator_sample(buf, 0, io, ctx, sensor, ids, values, 0, 0.0, SENSOR_NOISE + k, out, row_state)
        readings.append(out[kernels.OUT_READINGS : kernels.OUT_READINGS + 14].copy())
    assert readings[0][5] == readings[1][5] == readings[2][5] == sensor[SENSOR_NOISE, 5]
    assert len({r[4] for r in readings}) == 3  # its neighbour reads fresh noise each time
