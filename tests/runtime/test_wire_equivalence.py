"""Lockstep over a bus == offline simulation with the codec's quantisation applied in process."""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np
import pytest

from hil.params import RigParameters
from hil.reference import Step
from hil.sim import run_closed_loop
from hil.wire.codec import FrameCodec
from hil.wire.inprocess import WireImage
from hil.wire.schedule import layout_messages
from plant_emulator.model import Plant
from plant_emulator.sensors import SensorConfig, SensorModel
from plant_emulator.truth import read_truth


def simulate_like_the_wire(
    law_name: str, duration_s: float, reference: Any, command_latency_substeps: int = 0, *, fd: bool = False
) -> Any:
    """The offline loop with the wire's quantisation of one frame layout (``fd``: the CAN FD layout's)."""
    from tests.runtime.conftest import law

    params = RigParameters.paper()
    wire = WireImage(fd=fd)
    sensors = SensorModel(params, SensorConfig.ideal(), 1)
    return run_closed_loop(
        Plant(params),
        law(law_name),
        reference,
        duration_s=duration_s,
        control_period_s=1e-3,
        measure=sensors.measure,
        measurement_filter=wire.measurement,
        command_filter=wire.command,
        command_latency_substeps=command_latency_substeps,
    )


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_lockstep_over_the_bus_equals_sim_with_quantisation(rigs: Any, fd: bool) -> None:
    """Either frame layout (``--fd``: the DBC's CAN FD frames, fewer per tick, the same schedule, the piston
    positions at 0.1 um) gives the very trajectory of the offline loop with that layout's quantisation; and
    the other layout's quantisation does not (the FD positions reach the loop)."""
    reference = Step(0.05, 0.01)
    rig = rigs(duration_s=0.25, reference=reference, fd=fd)
    sniffer = rig.extra_bus()  # every frame of the run, as a third node on the bus sees it
    rig.run_lockstep()
    codec = FrameCodec()
    sent: Counter[str] = Counter()
    while (msg := sniffer.recv(0)) is not None:
        spec = codec.spec_by_id(msg.arbitration_id)
        assert spec is not None and msg.is_fd == spec.is_fd, f"{msg}: not in the DBC's frame format"
        sent[spec.name] += 1
    assert set(sent) <= set(layout_messages(codec, fd=fd))
    every_tick = {"CmdCurrentFd", "FbForcePositionFd"} if fd else {"CmdCurrent", "FbForce", "FbPosition"}
    assert all(sent[name] >= 250 for name in every_tick), sent
    wire = read_truth(rig.truth_path)
    sim = simulate_like_the_wire("paper", 0.25, reference, fd=fd)
    n = len(wire["t"])
    assert n == 250
    np.testing.assert_allclose(wire["theta"], sim.theta[:n], rtol=0, atol=1e-12)
    for i in range(3):
        np.testing.assert_allclose(wire[f"F{i + 1}"], sim.force[:n, i], rtol=0, atol=1e-6)
        np.testing.assert_allclose(wire[f"i{i + 1}"], sim.current[:n, i], rtol=0, atol=1e-12)
    other = simulate_like_the_wire("paper", 0.25, reference, fd=not fd)
    assert np.abs(wire["i1"] - other.current[:n, 0]).max() > 1e-7


def test_without_quantisation_the_sim_differs(rigs: Any) -> None:
    """The comparison above can fail: the wire's quantisation is visible in the trajectories."""
    from tests.runtime.conftest import law

    reference = Step(0.05, 0.01)
    rig = rigs(duration_s=0.1, reference=reference)
    rig.run_lockstep()
    wire = read_truth(rig.truth_path)
    params = RigParameters.paper()
    sensors = SensorModel(params, SensorConfig.ideal(), 1)
    plain = run_closed_loop(
        Plant(params), law("paper"), reference, duration_s=0.1, control_period_s=1e-3, measure=sensors.measure
    )
    assert np.abs(wire["i1"] - plain.current[: len(wire["i1"]), 0]).max() > 1e-7


def test_lockstep_with_a_command_latency_equals_sim_with_it_to_the_bit(rigs: Any) -> None:
    """The emulator's fixed lockstep latency is ``hil sim``'s: the same plant steps, the same bits; and the
    latency shows (the zero-latency simulation differs)."""
    reference = Step(0.05, 0.01)
    rig = rigs(duration_s=0.15, reference=reference, command_latency_substeps=3)
    rig.run_lockstep()
    wire = read_truth(rig.truth_path)
    sim = simulate_like_the_wire("paper", 0.15, reference, command_latency_substeps=3)
    n = len(wire["t"])
    assert n == 150
    for column, values in (("theta", sim.theta), ("x1", sim.position[:, 0]), ("xv2", sim.spool[:, 1])):
        np.testing.assert_array_equal(wire[column], values[:n], err_msg=column)
    for i in range(3):
        np.testing.assert_array_equal(wire[f"F{i + 1}"], sim.force[:n, i])
        np.testing.assert_array_equal(wire[f"i{i + 1}"], sim.current[:n, i])
    latency = rig.emulator.summary.command_latency
    assert latency.count == n and latency.max_s == pytest.approx(3e-4, abs=1e-12)
    no_latency = simulate_like_the_wire("paper", 0.15, reference)
    assert np.abs(wire["xv1"] - no_latency.spool[:n, 0]).max() > 1e-9
