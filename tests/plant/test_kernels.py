"""The compiled plant kernels against their numpy reference (plant_emulator.reference), property-tested.

Tolerance: after every step, each state component of the kernel agrees with the reference to
``TOLERANCE`` times the larger of its magnitude and its typical scale (``STATE_SCALES``).  The
two sum the 24 products of a substep in different orders (BLAS against a plain loop), so they
differ by rounding; everything else (the orifice correction, the inputs) is the same IEEE
arithmetic.  Where the order is the same the tests ask for the very bits: the compiled kernel
against its own Python source, and a rig stepped in a batch against the same rig alone.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil.params import N_CHANNELS, RigParameters
from plant_emulator import kernels
from plant_emulator.batch import BatchPlant
from plant_emulator.faults import (
    CHANNEL_SENSORS,
    RUDDER_SENSORS,
    ConstantLoad,
    Fault,
    FaultSet,
    SensorBias,
    SensorDrift,
    SensorNoise,
    SensorStuck,
    SineLoad,
    SupplyPressureLoss,
    ValveJam,
    ValveNullBias,
)
from plant_emulator.model import PRESSURE, SPOOL, STATE_SCALES, ChannelMode, Plant
from plant_emulator.reference import ReferenceBatchPlant, ReferencePlant
from plant_emulator.reference import measure as reference_measure
from plant_emulator.sensors import Measurement, SensorConfig, SensorModel, SensorSpec
from tests.compiled import dispatcher

#: Agreement of kernel and reference, relative to max(|value|, STATE_SCALES) per component.
TOLERANCE = 1e-12

MODES = (ChannelMode.ACTIVE, ChannelMode.DAMPING, ChannelMode.OFF)
SETTINGS = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def assert_close(got: np.ndarray, want: np.ndarray, context: object = "") -> None:
    scale = np.maximum(np.abs(want), STATE_SCALES)
    err = np.abs(got - want) / scale
    assert np.all(np.isfinite(got)) == np.all(np.isfinite(want)), context
    assert float(np.max(err, initial=0.0)) <= TOLERANCE, (context, float(np.max(err)))


@dataclass(frozen=True)
class Scenario:
    """A rig, its faults and a schedule of currents and mode changes (one entry per 1 ms step)."""

    params: RigParameters
    faults: FaultSet
    currents_A: np.ndarray
    mode_changes: dict[int, tuple[int, ChannelMode]]


channels = st.integers(0, N_CHANNELS - 1)
times = st.floats(0.0, 0.04)
faults = st.one_of(
    st.builds(ValveJam, channels, start_s=times, end_s=st.none() | st.floats(0.045, 0.08)),
    st.builds(ValveNullBias, channels, st.floats(-0.05, 0.05), start_s=times),
    # At least 1 MPa left: with none, the orifice head sits at zero, where its square root magnifies the
    # last bit in which kernel and reference (two summation orders) differ, step after step (3.5e-10
    # of scale after 47 steps). That case is test_total_supply_loss_agrees_step_by_step's.
    st.builds(SupplyPressureLoss, channels, st.floats(1e6, 1.5e7), st.floats(0.0, 0.02), start_s=times),
    st.builds(ConstantLoad, st.floats(-6e3, 6e3), start_s=times),
    st.builds(SineLoad, st.floats(0.0, 3e3), st.floats(1.0, 80.0), start_s=times),
)


@st.composite
def rigs(draw: st.DrawFn) -> RigParameters:
    params = RigParameters.paper() if draw(st.booleans()) else RigParameters.identical()
    for ch in draw(st.lists(channels, max_size=2)):
        params = params.with_channel(ch, kqx=draw(st.floats(2.4, 3.1)))
    return params


@st.composite
def scenarios(draw: st.DrawFn, steps: int = 60) -> Scenario:
    amplitude = draw(st.sampled_from([0.0, 0.02, 0.3]))  # 0.3 A drives the spools far past the nominal flow
    seed = draw(st.integers(0, 2**32 - 1))
    currents = np.random.default_rng(seed).normal(0.0, amplitude, (steps, N_CHANNELS))
    changes = draw(st.dictionaries(st.integers(0, steps - 1), st.tuples(channels, st.sampled_from(MODES)), max_size=4))
    fault_list: list[Fault] = draw(st.lists(faults, max_size=4))
    return Scenario(draw(rigs()), FaultSet.of(*fault_list), currents, changes)


def run_side_by_side(s: Scenario) -> None:
    fast, ref = Plant(s.params, faults=s.faults), ReferencePlant(s.params, faults=s.faults)
    for k, current in enumerate(s.currents_A):
        if k in s.mode_changes:
            fast.set_mode(*s.mode_changes[k])
            ref.set_mode(*s.mode_changes[k])
        fast.step(current, 1e-3)
        ref.step(current, 1e-3)
        assert_close(fast.state_vector(), ref.state_vector(), k)
    assert fast.state.mode == ref.state.mode and fast.state.jammed == ref.state.jammed
    np.testing.assert_array_equal(fast.state.supply_pressure_Pa, ref.state.supply_pressure_Pa)


@SETTINGS
@given(scenarios())
def test_plant_kernel_follows_the_reference(s: Scenario) -> None:
    run_side_by_side(s)


def test_total_supply_loss_agrees_step_by_step() -> None:
    """Supply lost to 0 Pa under a null bias: each step from the same state agrees to TOLERANCE.

    Run on, the two plants drift apart (the orifice head stays at zero, where its square root magnifies
    rounding); from one state per step, what is compared is the arithmetic of a step.
    """
    params = RigParameters.paper()
    faults = FaultSet.of(ValveNullBias(0, 0.03125, start_s=0.0), SupplyPressureLoss(0, 0.0, 0.0, start_s=0.0))
    fast, ref = Plant(params, faults=faults), ReferencePlant(params, faults=faults)
    currents = np.random.default_rng(7).normal(0.0, 0.02, (60, N_CHANNELS))
    for k, current in enumerate(currents):
        start = fast.state_vector()
        ref.set_state_vector(start)
        fast.set_state_vector(start)
        fast.step(current, 1e-3)
        ref.step(current, 1e-3)
        assert_close(fast.state_vector(), ref.state_vector(), k)
    assert ref.state.supply_pressure_Pa[0] == 0.0


def test_saturated_orifice_follows_the_reference() -> None:
    # supply lost on channel 0 under a load that keeps its pressure up: the head Ps - sgn(xv) P
    # goes through zero (the branch -xv sqrt(Ps_nom) of the correction)
    params = RigParameters.paper()
    fs = FaultSet.of(SupplyPressureLoss(0, 0.0, 0.002, start_s=0.005), ConstantLoad(5e3))
    currents = np.tile([0.3, 0.01, -0.01], (80, 1))
    s = Scenario(params, fs, currents, {})
    run_side_by_side(s)
    plant = Plant(params, faults=fs)
    saturated = 0
    for current in currents:
        plant.step(current, 1e-3)
        z = plant.state_vector()
        supply = plant.state.supply_pressure_Pa
        saturated += int(np.any(supply - np.sign(z[SPOOL]) * z[PRESSURE] <= 0.0))
    assert saturated > 10  # the scenario really exercises the saturated branch


def test_kernel_is_bit_for_bit_its_python_source() -> None:
    # same operations in the same order: compiled code contracts no multiply-add, reorders no sum
    plant = Plant(RigParameters.paper(), faults=FaultSet.of(SupplyPressureLoss(1, 2e6, 0.0)))
    for _ in range(5):
        plant.step(np.array([0.05, -0.2, 0.01]), 1e-3)
    mats = plant._mats_t
    args = (0, 30, mats[0], mats[1], np.array([2.1e7, 2e6, 2.1e7]), np.sqrt([2.1e7, 2.1e7, 2.1e7]))
    compiled, interpreted = plant._buf.copy(), plant._buf.copy()
    row_c = kernels.rig_substeps(compiled, *args, True)
    row_i = dispatcher(kernels.rig_substeps).py_func(interpreted, *args, True)
    assert row_c == row_i
    assert compiled.tobytes() == interpreted.tobytes()
    assert not np.array_equal(compiled, plant._buf)  # it did step


@st.composite
def batches(draw: st.DrawFn) -> tuple[list[RigParameters], list[FaultSet | None], int]:
    # a big group (>= GEMM_MIN_RIGS rigs alike: one matrix product per substep) next to small,
    # mismatched ones (rig by rig)
    big = draw(st.integers(0, 2 * kernels.GEMM_MIN_RIGS))
    small = draw(st.lists(rigs(), min_size=0 if big else 1, max_size=5))
    params = [RigParameters.paper()] * big + small
    order = draw(st.permutations(range(len(params))))
    params = [params[i] for i in order]
    fault_sets: list[FaultSet | None] = [
        FaultSet.of(*draw(st.lists(faults, max_size=2))) if draw(st.booleans()) else None for _ in params
    ]
    return params, fault_sets, draw(st.integers(0, 2**32 - 1))


@SETTINGS
@given(batches())
def test_batch_kernel_follows_the_reference(batch: tuple[list[RigParameters], list[FaultSet | None], int]) -> None:
    params, fault_sets, seed = batch
    fast, ref = BatchPlant(params, faults=fault_sets), ReferenceBatchPlant(params, faults=fault_sets)
    rng = np.random.default_rng(seed)
    for k in range(40):
        current = rng.normal(0.0, 0.05, (len(params), N_CHANNELS))
        if k in (10, 25):
            rig, ch = int(rng.integers(len(params))), int(rng.integers(N_CHANNELS))
            mode = MODES[k % 3]
            fast.set_mode(rig, ch, mode)
            ref.set_mode(rig, ch, mode)
        fast.step(current, 1e-3)
        ref.step(current, 1e-3)
        got, want = fast.state_vectors(), ref.state_vectors()
        for r in range(len(params)):
            assert_close(got[r], want[r], (k, r))
    assert fast.modes == ref.modes


def test_small_groups_in_a_batch_give_the_bits_of_single_rigs() -> None:
    params = [RigParameters.paper().with_channel(0, kqx=2.6 + 0.05 * i) for i in range(5)]
    fault_sets: list[FaultSet | None] = [
        None,
        FaultSet.of(ValveJam(1, start_s=0.01)),
        None,
        FaultSet.of(SupplyPressureLoss(2, 1e6, 0.005)),
        None,
    ]
    batch = BatchPlant(params, faults=fault_sets, command_latency_s=0.0)  # Plant.step: no latency
    singles = [Plant(p, faults=f) for p, f in zip(params, fault_sets, strict=True)]
    rng = np.random.default_rng(3)
    for k in range(50):
        current = rng.normal(0.0, 0.05, (len(params), N_CHANNELS))
        if k == 20:
            batch.set_mode(3, 0, ChannelMode.DAMPING)
            singles[3].set_mode(0, ChannelMode.DAMPING)
        batch.step(current, 1e-3)
        for plant, c in zip(singles, current, strict=True):
            plant.step(c, 1e-3)
    got = batch.state_vectors()
    for r, plant in enumerate(singles):
        assert got[r].tobytes() == plant.state_vector().tobytes(), r


targets = st.one_of(
    st.tuples(st.sampled_from(CHANNEL_SENSORS), channels), st.tuples(st.sampled_from(RUDDER_SENSORS), st.none())
)
windows = st.tuples(st.floats(0.0, 0.03), st.none() | st.floats(0.031, 0.06))
sensor_faults = st.one_of(
    st.builds(
        lambda t, b, w: SensorBias(t[0], t[1], b, start_s=w[0], end_s=w[1]), targets, st.floats(-1e3, 1e3), windows
    ),
    st.builds(
        lambda t, r, w: SensorDrift(t[0], t[1], r, start_s=w[0], end_s=w[1]), targets, st.floats(-10.0, 10.0), windows
    ),
    st.builds(
        lambda t, d, w: SensorNoise(t[0], t[1], d, start_s=w[0], end_s=w[1]), targets, st.floats(0.0, 100.0), windows
    ),
    st.builds(lambda t, w: SensorStuck(t[0], t[1], start_s=w[0], end_s=w[1]), targets, windows),
)
specs = st.builds(SensorSpec, st.floats(-10.0, 10.0), st.floats(-1.0, 1.0), st.floats(0.0, 5.0))


@SETTINGS
@given(
    st.lists(sensor_faults, max_size=10),
    st.builds(SensorConfig, specs, specs, specs, specs, specs, specs),
    st.integers(0, 2**32 - 1),
)
def test_sensor_kernel_gives_the_bits_of_the_reference(
    fault_list: list[Fault], config: SensorConfig, seed: int
) -> None:
    params = RigParameters.paper()
    fs = FaultSet.of(*fault_list)
    plant = Plant(params)
    fast, ref = SensorModel(params, config, seed, faults=fs), SensorModel(params, config, seed, faults=fs)
    for k in range(70):
        state = plant.state
        got, want = fast.measure(state, plant.time_s), reference_measure(ref, state, plant.time_s)
        for name in Measurement.__dataclass_fields__:
            g, w = getattr(got, name), getattr(want, name)
            assert type(g) is type(w), name
            assert np.asarray(g).tobytes() == np.asarray(w).tobytes(), (k, name)
        plant.step(np.array([0.02, -0.01, 0.015]) * np.sin(0.2 * k), 1e-3)


_WARM_THEN_STEP = textwrap.dedent(
    """
    import json
    import numpy as np
    import hil.jit
    from hil.params import RigParameters
    from plant_emulator import kernels
    from plant_emulator.batch import BatchPlant
    from plant_emulator.faults import FaultSet, SensorBias, SensorNoise, SensorStuck, SupplyPressureLoss, ValveJam
    from plant_emulator.faults import ValveNullBias
    from plant_emulator.model import ChannelMode, Plant
    from plant_emulator.sensors import SensorConfig, SensorModel, SensorSpec

    import sys
    took = hil.jit.warm_up() if sys.argv[1] == "warm_up" else {}
    params = RigParameters.paper()
    if sys.argv[1] == "construct":  # no warm_up(): making a plant compiles what its steps need
        Plant(params)
    dispatchers = {"plant_step": kernels.plant_step, "batch_substeps": kernels.batch_substeps,
                   "rig_substeps": kernels.rig_substeps, "orifice_correction": kernels.orifice_correction,
                   "sensor_readings": kernels.sensor_readings}
    before = {name: [str(s) for s in d.signatures] for name, d in dispatchers.items()}
    faults = FaultSet.of(ValveJam(0, start_s=0.002), ValveNullBias(1, 0.01), SupplyPressureLoss(2, 1e6, 0.001))
    plant = Plant(RigParameters.paper(), faults=faults)
    plant.step([0, 0, 0], 1e-3)                     # a list of ints
    plant.step(np.array([0.01, 0.02, 0.03]), 1e-3)  # float64
    plant.step(np.array([0.01, 0.02, 0.03], dtype=np.float32), 2e-3)
    plant.step(np.zeros((3, 2))[:, 1], 1e-3)        # a strided view
    plant.set_mode(1, ChannelMode.OFF)
    plant.step((0.1, 0.2, 0.3), 1e-3)
    rigs = [RigParameters.paper()] * 12 + [RigParameters.identical()] * 3
    batch = BatchPlant(rigs, faults=[faults if k % 4 == 0 else None for k in range(len(rigs))])
    batch.step(np.zeros((len(rigs), 3), dtype=np.float32), 1e-3)
    batch.set_mode(0, 2, ChannelMode.DAMPING)
    batch.step(np.full((len(rigs), 3), 0.01), 3e-3)
    sensor_faults = FaultSet.of(SensorBias("force", 1, 3.0), SensorNoise("spool", 0, 1e-6),
                                SensorStuck("rudder_rate", None))
    sensors = SensorModel(plant.params, SensorConfig(force=SensorSpec(noise_std=2.0)), 1, faults=sensor_faults)
    sensors.measure(plant.state, plant.time_s)
    sensors.measure(batch.state(3), 0)  # an int time
    after = {name: [str(s) for s in d.signatures] for name, d in dispatchers.items()}
    print(json.dumps({"took": took, "before": before, "after": after}))
    """
)


@pytest.mark.parametrize("how", ["warm_up", "construct"])
def test_warm_up_compiles_everything_a_plant_step_needs(how: str) -> None:
    # a fresh interpreter: nothing compiled by other tests can hide a missing warm-up signature
    out = subprocess.run(
        [sys.executable, "-c", _WARM_THEN_STEP, how], capture_output=True, text=True, check=True, timeout=600
    )
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert ("plant_emulator.kernels" in result["took"]) == (how == "warm_up")
    assert all(result["before"][name] for name in ("plant_step", "batch_substeps", "sensor_readings")), result["before"]
    assert result["after"] == result["before"]


@pytest.mark.parametrize("bad", [[np.nan, 0.0, 0.0], [0.0, np.inf, 0.0]])
def test_non_finite_currents_are_refused_before_the_kernel(bad: list[float]) -> None:
    plant = Plant(RigParameters.paper())
    before = plant.state_vector()
    with pytest.raises(ValueError, match="finite"):
        plant.step(bad, 1e-3)
    np.testing.assert_array_equal(plant.state_vector(), before)
