"""The actuator and sensor faults monitors are built for, played by the emulator node in lockstep over the bus
exactly as the offline loop plays them (the node and ``hil sim`` share the plant and sensor models)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from hil.faults import (
    FaultSet,
    HardOver,
    OscillatoryFailure,
    SensorFault,
    SensorGain,
    SensorSpike,
    SpuriousDamping,
    TimedFault,
)
from hil.params import RigParameters
from hil.reference import Step
from hil.runtime.health import HealthState
from hil.sim import run_closed_loop
from hil.wire.inprocess import WireImage
from plant_emulator.model import Plant
from plant_emulator.sensors import SensorConfig, SensorModel
from plant_emulator.truth import read_truth

DURATION_S = 0.25
REFERENCE = Step(0.05, 0.01)


def simulate_like_the_wire(faults: FaultSet) -> Any:
    """``hil sim``'s loop with the codec's quantisation, the same faults in the plant and the sensors."""
    from tests.runtime.conftest import law

    params = RigParameters.paper()
    wire = WireImage()
    sensors = SensorModel(params, SensorConfig.ideal(), 1, faults=faults)
    return run_closed_loop(
        Plant(params, faults=faults),
        law("paper"),
        REFERENCE,
        duration_s=DURATION_S,
        control_period_s=1e-3,
        measure=sensors.measure,
        measurement_filter=wire.measurement,
        command_filter=wire.command,
    )


FAULTS: list[TimedFault] = [
    HardOver(1, 1.0, start_s=0.1),
    OscillatoryFailure(0, 0.05, 20.0, start_s=0.1),
    SpuriousDamping(2, start_s=0.1, end_s=0.2),
    SensorGain("position", 0, 1.5, start_s=0.1),
    SensorSpike("position", 1, 2e-3, width_s=0.002, period_s=0.003, start_s=0.1),
]


@pytest.mark.parametrize("fault", FAULTS, ids=[type(f).__name__ for f in FAULTS])
def test_the_emulator_in_lockstep_plays_the_fault_as_the_offline_loop(rigs: Any, fault: TimedFault) -> None:
    faults = FaultSet.of(fault)  # type: ignore[arg-type]
    rig = rigs(duration_s=DURATION_S, reference=REFERENCE, faults=faults)
    rig.run_lockstep()
    wire = read_truth(rig.truth_path)
    sim = simulate_like_the_wire(faults)
    n = len(wire["t"])
    assert n == round(DURATION_S / 1e-3)
    node_failed = [(e.tick, e.channel) for e in rig.controller.summary.health_events if e.new is HealthState.FAILED]
    sim_failed = [(e.tick, e.channel) for e in sim.health_events if e.new is HealthState.FAILED]
    # The valve check (the actuator faults here) does not depend on frame receive times: the node fails the
    # same channels on the same ticks as the offline loop, and the runs are the same to the bit. The
    # plausibility checks of the sensors judge only frames received within half a period of each other; on a
    # loaded host the lockstep exchange can spread a tick's frames, and a tick not judged neither counts nor
    # resets a check's run of bad ticks (so spikes two ticks on, one off, can then confirm). There the runs are
    # the same to the bit until the first failure in either, and only the faulty channel may fail.
    if isinstance(fault, SensorFault):
        assert {c for _, c in node_failed + sim_failed} <= {(fault.channel or 0) + 1}
        same = min([t for t, _ in node_failed + sim_failed], default=n)  # up to the tick before
    else:
        assert node_failed == sim_failed
        same = n
    np.testing.assert_allclose(wire["theta"][:same], sim.theta[:same], rtol=0, atol=1e-12)
    for i in range(3):
        np.testing.assert_allclose(wire[f"i{i + 1}"][:same], sim.current[:same, i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(wire[f"xv{i + 1}"][:same], sim.spool[:same, i], rtol=0, atol=1e-12)
    if isinstance(fault, (HardOver, SensorGain)):  # detected in this short run (docs/results.md, fault matrix)
        assert fault.channel is not None
        assert [c for _, c in node_failed] == [c for _, c in sim_failed] == [fault.channel + 1]
    if isinstance(fault, SpuriousDamping):
        # The actuator reports the mode it runs: damping (raw 1) while held there, then as commanded again.
        mode = wire["mode3"]
        assert set(mode[105:200]) == {1.0}
        assert mode[95] == 0.0
