"""The emulator's bound feedback transmit sends what the frame-by-frame path sends.

A realtime tick packs its feedback frames in one compiled call (:func:`plant_emulator.node.pack_feedback`, on
the plan bound from the schedule) and fills their Messages slot by slot; the readable path looks each frame up
by name and packs it with :func:`hil.rig.frames.kernel_message`. Two emulators sampling the same plant, one on
each path, must put the same frames on the bus (every Message field and payload byte, so the alive counters
too) over several schedule cycles and the heartbeat, in the classic and the CAN FD layout; a value the DBC
cannot encode must raise the same error on both, after the same frames went out.
"""

from __future__ import annotations

import math
from typing import Any

import can
import numpy as np
import pytest

from hil.params import RigParameters
from hil.wire.codec import EncodeRangeError
from plant_emulator.kernels import FB_SPOOL_STATUS
from plant_emulator.model import Plant
from plant_emulator.node import EmulatorConfig, EmulatorNode
from plant_emulator.sensors import SensorConfig, SensorModel, SensorSpec

PERIOD = 1e-3
SENSORS = SensorConfig(force=SensorSpec(noise_std=30.0), position=SensorSpec(noise_std=1e-6))


class CaptureBus(can.BusABC):
    """Keeps every Message sent, field by field."""

    def __init__(self) -> None:
        super().__init__(channel="capture")
        self.sent: list[tuple[Any, ...]] = []

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(
            (
                msg.arbitration_id,
                msg.is_extended_id,
                msg.is_fd,
                msg.bitrate_switch,
                msg.is_remote_frame,
                msg.is_error_frame,
                msg.error_state_indicator,
                msg.is_rx,
                msg.dlc,
                msg.channel,
                msg.timestamp,
                type(msg.data),
                bytes(msg.data),
            )
        )


def node(fd: bool) -> tuple[EmulatorNode, CaptureBus]:
    params = RigParameters.paper()
    bus = CaptureBus()
    emulator = EmulatorNode(
        bus,
        Plant(params),
        SensorModel(params, SENSORS, 11),
        EmulatorConfig(control_period_s=PERIOD),
        log=lambda _: None,
    )
    emulator.use_fd(fd)
    return emulator, bus


def step_both(nodes: tuple[EmulatorNode, ...], tick: int) -> None:
    """Both plants through the same period, then both samples of tick ``tick`` (the same readings)."""
    current = np.array([0.01, -0.02, 0.015]) * math.sin(0.07 * tick)
    for emulator in nodes:
        emulator.plant.step(current, PERIOD)
        emulator._sample_now(tick * PERIOD, measure=True)


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_the_bound_plan_sends_the_frames_of_the_frame_by_frame_path(fd: bool) -> None:
    planned, planned_bus = node(fd)
    each, each_bus = node(fd)
    for tick in range(230):  # 23 cycles of the 10-tick schedule, two heartbeats
        step_both((planned, each), tick)
        if tick % 13 == 6:  # far out of range: clipped to the signals' ends by both
            planned._feedback[:] *= 1e4
            each._feedback[:] *= 1e4
        planned._send_feedback(tick)
        each._send_feedback_each(tick)
    assert planned._tx_plan is not None  # the bound path sent these
    assert len(planned_bus.sent) > 300
    assert planned_bus.sent == each_bus.sent


def test_a_refused_value_raises_as_frame_by_frame_after_the_same_frames() -> None:
    planned, planned_bus = node(False)
    each, each_bus = node(False)
    spool_status_due = next(k for k in range(10) if "FbSpoolStatus" in planned.tx.due(k))
    for tick in range(spool_status_due):
        step_both((planned, each), tick)
        planned._send_feedback(tick)
        each._send_feedback_each(tick)
    step_both((planned, each), spool_status_due)
    mode1 = FB_SPOOL_STATUS + 3  # FbSpoolStatus: three spools, then ChannelMode1 (no SNA value: NaN is refused)
    planned._feedback[mode1] = each._feedback[mode1] = math.nan
    with pytest.raises(EncodeRangeError) as planned_error:
        planned._send_feedback(spool_status_due)
    with pytest.raises(EncodeRangeError) as each_error:
        each._send_feedback_each(spool_status_due)
    assert str(planned_error.value) == str(each_error.value)
    assert planned_bus.sent == each_bus.sent
    assert planned_bus.sent[-1][0] != planned.tx.kernel("FbSpoolStatus").spec.frame_id  # it never went out
    # The refused frame's counter did not advance on either path: the next frames match again.
    planned._feedback[mode1] = each._feedback[mode1] = 0.0
    for tick in range(spool_status_due + 1, spool_status_due + 30):
        step_both((planned, each), tick)
        planned._send_feedback(tick)
        each._send_feedback_each(tick)
    assert planned_bus.sent == each_bus.sent
