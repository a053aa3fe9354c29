"""The realtime tick's one compiled call (period step and sample together) changes nothing a node puts out.

One emulator steps each period and then samples in two calls, in the plain order (step, truth row,
supervision, sample); the other does both in :meth:`Plant.step_bound_and_sample`, its supervision
decided before the call. Fed the same commands at the same receive times, through mode changes, fail-safe
entries and exits, plant faults and a sensor fault (during which the fused node falls back to two calls),
both must send the same frames byte for byte, write the same truth text and telemetry rows and end in the
same plant state, bit for bit.
"""

from __future__ import annotations

from collections import deque
from pathlib import Path

import can
import numpy as np
import pytest

from hil.params import RigParameters
from hil.rig.clock import TickTiming
from hil.telemetry import TickBuffer, plant_schema
from hil.wire.codec import FrameCodec
from plant_emulator import node as emulator_node
from plant_emulator.faults import (
    FaultSet,
    SensorBias,
    SensorStuck,
    SilentChannel,
    SpuriousDamping,
    SupplyPressureLoss,
    ValveJam,
)
from plant_emulator.model import Plant
from plant_emulator.node import EmulatorConfig, EmulatorNode
from plant_emulator.reference import ReferencePlant
from plant_emulator.sensors import SensorConfig, SensorModel, SensorSpec
from plant_emulator.truth import TruthWriter

PERIOD = 1e-3
T0 = 1000.0  # tick 0's deadline, perf_counter clock [s]
TICKS = 220  # past three noise blocks of 64 readings


WALL_MINUS_PERF = 1.7e9  # the scripted clocks' wall-clock time less their perf_counter time [s]


class ScriptedClock:
    """The node's ``time`` module in these tests: ``perf_counter`` reads ``now``, which the test sets, and
    ``time`` is a fixed offset from it, so receive times, deadlines and send times map exactly (the real
    clocks' mapping moves by the time between two reads, milliseconds on a loaded host)."""

    def __init__(self) -> None:
        self.now = T0

    def perf_counter(self) -> float:
        return self.now

    def time(self) -> float:
        return self.now + WALL_MINUS_PERF


class ScriptedBus(can.BusABC):
    """Receives the frames queued by the test at the receive times it gave them; keeps what is sent."""

    def __init__(self) -> None:
        super().__init__(channel="scripted")
        self.queue: deque[can.Message] = deque()
        self.sent: list[tuple[int, bytes]] = []

    def receive(self, msg: can.Message, perf_time_s: float) -> None:
        msg.timestamp = WALL_MINUS_PERF + perf_time_s
        self.queue.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self.queue.popleft() if self.queue else None), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append((msg.arbitration_id, bytes(msg.data)))


FAULTS = FaultSet.of(
    SilentChannel(0, start_s=0.030, end_s=0.045),
    SupplyPressureLoss(2, final_pressure_Pa=3e6, ramp_s=0.01, start_s=0.05, end_s=0.09),
    SpuriousDamping(1, start_s=0.1, end_s=0.11),
    ValveJam(2, start_s=0.12, end_s=0.13),
    SensorBias("force", 1, 250.0, start_s=0.14, end_s=0.15),
    SensorStuck("spool", 2, start_s=0.155, end_s=0.16),
)
SENSORS = SensorConfig(
    force=SensorSpec(bias=5.0, noise_std=30.0),
    position=SensorSpec(drift_per_s=1e-4, noise_std=1e-6),
    spool=SensorSpec(noise_std=2e-6),
    rudder_rate=SensorSpec(noise_std=1e-3),
)


def run(
    tmp_path: Path, clock: ScriptedClock, name: str, *, fused: bool, plant_cls: type[Plant] = Plant
) -> tuple[list[tuple[int, bytes]], str, np.ndarray, bytes]:
    params = RigParameters.paper()
    bus = ScriptedBus()
    telemetry = TickBuffer(plant_schema(), capacity=4096)
    node = EmulatorNode(
        bus,
        plant_cls(params, faults=FAULTS),
        SensorModel(params, SENSORS, 7, faults=FAULTS),
        EmulatorConfig(control_period_s=PERIOD, failsafe_ticks=3, supply_low_Pa=5e6),
        truth=TruthWriter(tmp_path / f"{name}.csv"),
        telemetry=telemetry,
        log=lambda _: None,
    )
    node._fused = fused
    node.start_realtime()
    codec = FrameCodec()
    for k in range(TICKS):
        silent_controller = 60 <= k < 66 or 170 <= k < 180  # fail-safe entries, then exits
        if not silent_controller:
            current = 0.02 * np.sin(0.05 * k) + 0.004 * (k % 3)
            # the command lands at a different substep each period (and twice in some),
            at = T0 + (k - 1 + 0.037 + 0.1 * (k % 9)) * PERIOD  # tens of us off the substeps: clock mapping jitter
            values = {f"ValveCurrent{n}": current * (1 + 0.1 * n) for n in (1, 2, 3)}
            bus.receive(codec.encode_message("CmdCurrent", values), at)
            if k % 7 == 3:
                values = {f"ValveCurrent{n}": -current for n in (1, 2, 3)}
                bus.receive(codec.encode_message("CmdCurrent", values), at + 0.02 * PERIOD)
        if k in (20, 90, 140):  # channel 2 to damping, then back to active
            bus.receive(
                codec.encode_message("CmdMode", {"ModeCmd1": 0, "ModeCmd2": 1, "ModeCmd3": 0}), T0 + (k - 0.5) * PERIOD
            )
        if k in (26, 97, 143):
            bus.receive(
                codec.encode_message("CmdMode", {"ModeCmd1": 0, "ModeCmd2": 0, "ModeCmd3": 0}), T0 + (k - 0.5) * PERIOD
            )
        clock.now = T0 + k * PERIOD + 3e-6  # the tick runs just after its deadline
        assert node.realtime_tick(TickTiming(k, T0 + k * PERIOD, 0.0, 0))
    node.finish()
    summary = node.summary
    assert summary.failsafe_entries >= 2 and summary.failsafe_exits >= 2
    rows = telemetry.drain().values
    return bus.sent, (tmp_path / f"{name}.csv").read_text(), rows, node.plant.state_vector().tobytes()


@pytest.mark.parametrize("plant_cls", [Plant, ReferencePlant], ids=["compiled", "reference"])
def test_the_fused_tick_sends_writes_and_steps_as_the_two_calls(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, plant_cls: type[Plant]
) -> None:
    clock = ScriptedClock()
    monkeypatch.setattr(emulator_node, "time", clock)
    fused = run(tmp_path, clock, "fused", fused=True, plant_cls=plant_cls)
    plain = run(tmp_path, clock, "plain", fused=False, plant_cls=plant_cls)
    frames, truth, rows, state = fused
    assert len(frames) > 2 * TICKS and truth.count("\n") == TICKS  # a header, then one row a period closed
    modes = [line.split(",")[23] for line in truth.splitlines()[1:]]
    assert "1" in modes[20:30] and modes[40] == "0", "channel 2 went to damping and back"
    assert frames == plain[0]
    assert truth == plain[1]
    assert rows.shape == plain[2].shape and rows.tobytes() == plain[2].tobytes()
    assert state == plain[3]
