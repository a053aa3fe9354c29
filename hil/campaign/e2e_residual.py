"""The residual risk of the E2E profile, measured: a long flood of random payloads into a node's receive path.

AUTOSAR E2E Profile 1 protects each frame with a CRC-8 (over the data ID and bytes 1..n-1) and a
4-bit alive counter (0..14; 15 is invalid). A random payload under a protected identifier passes
the CRC with probability 1/256, and then the counter check when its counter is 1..3 ahead of the
receiver's last accepted one (``DEFAULT_MAX_DELTA_COUNTER``): 3 of the 16 nibble values, about 1 in
5. Such a frame is *accepted* and its values reach the node; what happens then is up to the node's
plausibility checks (the controller's health monitor, the emulator's command handling).

:func:`run_e2e_residual` measures it on the closed loop: the controller and the emulator on one
in-process channel, their own tick bodies driven back to back (no wall clock; as ``hil fuzz`` runs
them), and a third bus sending ``frames_per_tick`` random 8-byte payloads under one identifier before
each tick: a feedback identifier (``FbForce``: into the controller) or a command one (``CmdCurrent``:
into the emulator). The receiving node's own receive path (:class:`ResidualRxPath`, classification
unchanged) tallies each random frame's status, and the values of the accepted ones; the CRC of every
random payload is also computed by the ``autosar-e2e`` library (:func:`hil.wire.e2e.p01_crc`), so the
rig's CRC pass count (its compiled kernels) is checked against an independent count of the same frames.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import can
import numpy as np

from hil.rig.clock import TickTiming
from hil.rig.frames import RxFrame, RxPath
from hil.runtime.health import HealthSettings, HealthState
from hil.wire import e2e
from hil.wire.kernels import RX_STATUSES, S_RX_LAST

ACCEPTED = ("ok", "skipped")


class RandomFrame(can.Message):
    """A frame of the flood (random payload): the receive path tallies these apart from the nodes' own."""

    __slots__ = ()


class ResidualRxPath(RxPath):
    """A node's receive path (classification and counts unchanged) that tallies the flood's frames by status
    and keeps the values of the accepted ones."""

    def __init__(self, codec: Any) -> None:
        super().__init__(codec)
        self.by_status: dict[str, int] = {s.value: 0 for s in RX_STATUSES}
        self.accepted_values: list[tuple[str, list[float]]] = []
        self.accepted_on_resync = 0
        """Random frames accepted while the receiver had no last counter (after a wrong sequence): any valid
        counter passes then."""
        self.valid_on_resync = 0
        """Random frames with a right CRC and a valid counter (0..14) that came while the receiver resynchronised."""

    def take(self, msg: can.Message) -> RxFrame | None:
        entry = self._by_id.get(msg.arbitration_id)
        resync = entry is not None and int(entry[2][S_RX_LAST]) < 0
        code, frame = self._classify(msg)
        self._counts[RX_STATUSES[code]] += 1
        if type(msg) is RandomFrame:
            self.by_status[RX_STATUSES[code].value] += 1
            if frame is not None:
                self.accepted_values.append((frame[0], [float(v) for v in frame[1]]))
                self.accepted_on_resync += resync
            if resync and RX_STATUSES[code].value not in ("bad_crc", "bad_length"):
                self.valid_on_resync += 1
        return frame

    def drain(
        self, poll: Callable[[], can.Message | None], accept: Callable[[RxFrame, float], bool], budget: int
    ) -> int:
        return self.drain_each(poll, accept, budget)  # through take: every frame seen here


def run_e2e_residual(
    frames: int,
    *,
    target: str = "FbForce",
    frames_per_tick: int = 48,
    seed: int = 0,
    scenario_ref: str = "sine",
    law: str = "paper-diag",
) -> dict[str, Any]:
    """Flood ``frames`` random payloads under ``target``'s identifier into the closed loop; returns the counts.

    Parameters
    ----------
    frames : int
        Random frames to send.
    target : str
        A protected DBC message: a feedback one (the controller receives it) or a command one (the emulator).
    frames_per_tick : int
        Random frames sent before each tick (1..48: a tick reads at most 64 frames).
    seed : int
        Seed of the payloads.
    scenario_ref, law : str
        The rig, reference and law (designed as the campaign designs it).

    Returns
    -------
    dict
        ``frames``, ``crc_pass_reference`` (by the wire's readable CRC), ``by_status`` (the rig's
        classification of the flood), ``accepted``, the expected counts, and what the nodes did
        (health events by reason and state, fail-safe entries, worst tracking error).
    """
    from hil.campaign.setup import rig_setup as _setup
    from hil.control.registry import make_law
    from hil.rig.node import warm_up_kernels
    from hil.runtime.controller_node import ControllerConfig, ControllerNode
    from hil.wire.loopback import LoopbackBus
    from plant_emulator.model import Plant
    from plant_emulator.node import EmulatorConfig, EmulatorNode
    from plant_emulator.sensors import SensorConfig, SensorModel

    if not 1 <= frames_per_tick <= 48:
        raise ValueError(f"frames_per_tick must be in 1..48, got {frames_per_tick}")
    s = _setup(scenario_ref, law, None)
    if s.design is None:
        raise ValueError(f"law {law} on {scenario_ref}: {s.refused}")
    period_s, params = s.sim.control_period_s, s.sim.params
    channel = f"campaign-e2e-{id(object())}"
    ctrl_bus, emu_bus, flood_bus = LoopbackBus(channel), LoopbackBus(channel), LoopbackBus(channel)
    health = HealthSettings(auto_readmit=True)  # failed channels come back: the monitors keep judging the flood
    controller = ControllerNode(
        ctrl_bus,
        make_law(law, s.design),
        params,
        s.sim.reference,
        ControllerConfig(control_period_s=period_s, spin_s=0.0, stop_after_all_failed_s=None, health=health),
        log=lambda line: None,
    )
    emulator = EmulatorNode(
        emu_bus,
        Plant(params),
        SensorModel(params, SensorConfig.ideal(), seed),
        EmulatorConfig(control_period_s=period_s, spin_s=0.0),
        log=lambda line: None,
    )
    spec = controller.codec.spec(target)
    if spec.data_id is None:
        raise ValueError(f"{target} carries no E2E protection: nothing to measure")
    receiver_is_controller = "CTRL" not in spec.senders
    node = controller if receiver_is_controller else emulator
    rx = ResidualRxPath(node.codec)
    node.rx = rx
    rng = np.random.default_rng(seed)
    frame_id, length, data_id = spec.frame_id, spec.length, spec.data_id
    crc_pass_reference = 0
    counter_15 = 0
    sent = tick = 0
    worst_tracking = 0.0
    failsafe_ticks = 0
    unhealthy_ticks = 0
    warm_up_kernels()
    emulator.start_realtime(replay_overruns=False)
    controller.start_realtime()
    started = time.perf_counter()
    send = flood_bus.send
    try:
        while sent < frames:
            n = min(frames_per_tick, frames - sent)
            payloads = rng.integers(0, 256, size=(n, length), dtype=np.uint8)
            for row in payloads:
                data = row.tobytes()
                if e2e.p01_crc(data, data_id) == data[0]:
                    crc_pass_reference += 1
                    counter_15 += (data[1] & 0x0F) == 0x0F
                send(RandomFrame(arbitration_id=frame_id, data=data, is_extended_id=False, check=False))
            sent += n
            tt = TickTiming(tick, time.perf_counter(), 0.0, 0)
            emulator.realtime_tick(tt)
            controller.realtime_tick(TickTiming(tick, tick * period_s, 0.0, 0))
            tick += 1
            flood_bus.queue.clear()  # the flood's bus hears the nodes' frames: not needed
            worst_tracking = max(worst_tracking, abs(float(emulator.plant._z[0]) - s.sim.reference(tick * period_s)))
            failsafe_ticks += bool(emulator.fail_safe.any())
            unhealthy_ticks += not bool(controller.monitor.healthy.all())
        for _ in range(3):  # the last frames read
            emulator.realtime_tick(TickTiming(tick, time.perf_counter(), 0.0, 0))
            controller.realtime_tick(TickTiming(tick, tick * period_s, 0.0, 0))
            tick += 1
        wall_s = time.perf_counter() - started
    finally:
        for bus in (ctrl_bus, emu_bus, flood_bus):
            bus.shutdown()
    events = controller.monitor.events
    failed_by: dict[str, int] = {}
    for e in events:
        if e.new is HealthState.FAILED:
            failed_by[e.reason] = failed_by.get(e.reason, 0) + 1
    by_status = {k: v for k, v in rx.by_status.items() if v}
    accepted = sum(rx.by_status[k] for k in ACCEPTED)
    fail_safe_flags = 0
    if target == "FbForce":
        fail_safe_flags = sum(1 for name, values in rx.accepted_values if any(v >= 0.5 for v in values[3:6]))
    return {
        "target": target,
        "receiver": "controller" if receiver_is_controller else "emulator",
        "frames": sent,
        "frames_per_tick": frames_per_tick,
        "ticks": tick,
        "seed": seed,
        "crc_pass_reference": crc_pass_reference,
        "crc_pass_counter_15": int(counter_15),
        # the kernels count a counter of 15 as a bad CRC (Profile 1 refuses it): add those back to compare
        "crc_pass_rig": sent - rx.by_status["bad_crc"] - rx.by_status["bad_length"] + int(counter_15),
        "by_status": by_status,
        "accepted": accepted,
        "accepted_on_resync": rx.accepted_on_resync,
        "valid_on_resync": rx.valid_on_resync,
        "expected_crc_pass": sent / 256,
        # in step, 3 of the 15 valid counters are 1..3 ahead of the receiver's last: about 1 in 5
        "expected_accepted_in_step": (crc_pass_reference - int(counter_15) - rx.valid_on_resync) * 3 / 15,
        "accepted_with_fail_safe_flag": fail_safe_flags,
        "health_events": len(events),
        "channels_failed_by_reason": failed_by,
        "ticks_not_all_healthy": unhealthy_ticks,
        "emulator_failsafe_entries": int(emulator.summary.failsafe_entries),
        "emulator_failsafe_ticks": failsafe_ticks,
        "worst_tracking_error_rad": worst_tracking,
        "genuine_rejected": {
            k.value: int(v) - rx.by_status[k.value]
            for k, v in node.codec.counts.items()
            if k.value not in ACCEPTED and int(v) - rx.by_status[k.value] > 0
        },
        "law": law,
        "scenario": scenario_ref,
        "wall_s": wall_s,
    }


__all__ = ["RandomFrame", "ResidualRxPath", "run_e2e_residual"]
