"""Controller and emulator nodes over the in-process bus: both clock modes, fail-safe, faults, bad frames."""

from __future__ import annotations

import threading
import time
from typing import Any

import can
import numpy as np
import pytest

from hil.runtime.health import HealthSettings, HealthState
from hil.runtime.together import run_together
from hil.wire import e2e
from hil.wire.codec import FrameCodec, RxStatus
from hil.wire.raw_socketcan import frame_io
from plant_emulator.faults import (
    ConstantLoad,
    FaultSet,
    SensorBias,
    SensorDrift,
    SensorNoise,
    SensorStuck,
    SilentChannel,
    SineLoad,
    SupplyPressureLoss,
    ValveJam,
    ValveNullBias,
)
from plant_emulator.truth import read_truth


def truth(rig: Any) -> dict[str, np.ndarray]:
    return read_truth(rig.truth_path)


def test_lockstep_closes_the_loop_and_is_deterministic(rigs: Any) -> None:
    a, b = rigs(duration_s=0.3), rigs(duration_s=0.3)
    a.run_lockstep()
    b.run_lockstep()
    ta, tb = truth(a), truth(b)
    assert a.controller.summary.ticks == 300 and len(ta["t"]) == 300
    assert abs(ta["theta"][-1] - 0.05) < 0.05 * 0.05, "rudder within 5% of the 0.05 rad command"
    for key in ("theta", "F1", "F2", "F3", "i1"):
        np.testing.assert_array_equal(ta[key], tb[key], err_msg=f"lockstep run not deterministic in {key}")
    assert a.controller.summary.frames["bad_crc"] == 0


def test_realtime_together_follows_the_command(rigs: Any) -> None:
    rig = rigs(lockstep=False, duration_s=1.0)
    run_together(rig.controller, rig.emulator, spin_s=0.0)
    t = truth(rig)
    # A loaded machine may skip ticks (counted as overruns, not asserted on: that is the benchmark's job);
    # the loop must still close without false health failures.
    assert rig.controller.summary.ticks >= 10, rig.controller.summary.format()
    assert not any(e.new is HealthState.FAILED for e in rig.controller.summary.health_events), (
        rig.controller.summary.format()
    )
    assert abs(t["theta"][-1] - 0.05) < 0.05 * 0.05
    timing = rig.controller.summary.timing.summary()
    assert timing["ticks"] == rig.controller.summary.ticks
    assert np.isfinite(timing["compute_us"]["p99"])


def test_in_one_process_a_host_stall_holds_the_command_and_fails_nothing(rigs: Any) -> None:
    """One clock for both nodes: a 30 ms stall (in the controller's tick, 30 periods) is the host's, and
    the controller held its command over it. The emulator holds it too instead of replaying 30 periods
    without commands (which went to fail-safe and failed every channel on a loaded CI host)."""
    stalled: list[float] = []

    def reference(t_s: float) -> float:
        if t_s >= 0.3 and not stalled:
            stalled.append(t_s)
            time.sleep(0.030)
        return 0.05 if t_s >= 0.01 else 0.0

    rig = rigs(lockstep=False, duration_s=0.6, reference=reference)
    run_together(rig.controller, rig.emulator, spin_s=0.0)
    s, e = rig.controller.summary, rig.emulator.summary
    assert stalled and s.timing.skipped_ticks >= 25, s.format()
    assert e.failsafe_entries == 0 and e.replayed_ticks == 0 and e.held_ticks >= 25
    assert not any(ev.new is HealthState.FAILED for ev in s.health_events), s.format()
    assert abs(truth(rig)["theta"][-1] - 0.05) < 0.05 * 0.05


def test_emulator_goes_to_damping_when_commands_stop_and_recovers_on_valid_ones(rigs: Any) -> None:
    rig = rigs(lockstep=True)
    codec = FrameCodec()
    bus = rig.extra_bus()
    emu = rig.emulator
    thread = threading.Thread(target=emu.run, daemon=True)
    thread.start()

    # Drive the emulator by hand: reset, then steps with and without commands.
    def step(tick: int, *, command: bool, reset: bool = False) -> None:
        if command:
            bus.send(codec.encode_message("CmdCurrent", {f"ValveCurrent{n}": 0.01 for n in (1, 2, 3)}))
        bus.send(
            codec.encode_message(
                "SimStep", {"SimStepTick": tick, "SimScenarioId": 0, "SimReset": float(reset), "SimStop": 0}
            )
        )
        deadline = time.monotonic() + 2
        while time.monotonic() < deadline:
            msg = bus.recv(0.5)
            if msg is not None and msg.arbitration_id == 0x7F1:
                return
        raise AssertionError(f"no SimAck for step {tick}")

    step(0, command=False, reset=True)
    for k in range(5):
        step(k, command=True)
    assert not emu.fail_safe.any()
    for k in range(5, 8):
        step(k, command=False)
    assert emu.fail_safe.all(), "3 periods without valid commands: fail-safe damping"
    # The last valid command came with step 4: tick 7 is the third period without one.
    assert (emu.summary.last_valid_command_tick, emu.summary.first_failsafe_tick) == (4, 7)
    assert [m.name for m in emu.plant.modes] == ["DAMPING"] * 3
    # Frames with a bad CRC are not valid commands: still fail-safe.
    bad = bytearray(codec.encode("CmdCurrent", {f"ValveCurrent{n}": 0.01 for n in (1, 2, 3)}))
    bad[3] ^= 0xFF
    bus.send(can.Message(arbitration_id=0x100, data=bytes(bad), is_extended_id=False))
    step(8, command=False)
    assert emu.fail_safe.all()
    step(9, command=True)
    assert not emu.fail_safe.any(), "valid commands again: fail-safe left"
    assert [m.name for m in emu.plant.modes] == ["ACTIVE"] * 3
    emu.stop()
    thread.join(5)
    assert emu.summary.frames["bad_crc"] >= 1


@pytest.mark.parametrize(
    ("fault", "channel"),
    [
        (SilentChannel(channel=1, start_s=0.1), 2),
        (ValveJam(channel=2, start_s=0.1), 3),
        (SupplyPressureLoss(channel=0, start_s=0.1), 1),
    ],
    ids=["silent", "valve_jam", "pressure_loss"],
)
def test_faults_over_the_bus(rigs: Any, fault: Any, channel: int) -> None:
    rig = rigs(duration_s=0.4, faults=FaultSet.of(fault))
    rig.run_lockstep()
    t = truth(rig)
    assert abs(t["theta"][-1] - 0.05) < 0.1 * 0.05, "the remaining channels keep the rudder on command"
    if isinstance(fault, SilentChannel):
        failed = [e for e in rig.controller.summary.health_events if e.new is HealthState.FAILED]
        assert failed and failed[0].channel == channel
        # Last valid feedback at tick 99 (silent from 0.1 s): failed exactly 3 periods later (lockstep).
        assert failed[0].tick - 99 == 3
        assert t[f"mode{channel}"][-1] == 1, "the failed channel was commanded to damping"


def test_a_biased_rudder_sensor_fails_no_channel_and_is_counted(rigs: Any) -> None:
    """An RVDT 5 mrad off (2.7 mm at the horn, beyond the 0.5 mm tolerance) disagrees with every channel
    alike: the channels agree with each other, so none is failed (before the cross-channel vote, all three
    were, and the surface was lost); the controller counts the ticks and says so."""
    rig = rigs(duration_s=0.3, faults=FaultSet.of(SensorBias(sensor="rudder_angle", channel=None, bias=5e-3)))
    rig.run_lockstep()
    s = rig.controller.summary
    assert [e for e in s.health_events if e.new is HealthState.FAILED] == []
    # FbRudder comes each 4th period at 1 kHz; only frames of one sample (by receive time) are counted, and a
    # loaded host's lockstep exchange spreads some.
    assert s.angle_disagreements >= s.ticks // 8, "most FbRudder frames counted"
    assert "rudder angle off every channel alike" in s.format()
    t = truth(rig)
    assert abs(t["theta"][-1] - (0.05 - 5e-3)) < 0.1 * 0.05, "the loop follows the angle it is given"


def test_foreign_frames_are_rejected_and_counted_and_the_loop_keeps_running(rigs: Any) -> None:
    rig = rigs(duration_s=0.3)
    intruder = rig.extra_bus()
    codec = FrameCodec()
    stop = threading.Event()

    def inject() -> None:
        replay = codec.encode(
            "FbForce", {"Force1": 0, "Force2": 0, "Force3": 0, "FailSafe1": 0, "FailSafe2": 0, "FailSafe3": 0}
        )
        while not stop.is_set():
            bad = bytearray(replay)
            bad[4] ^= 0x5A
            for msg in (
                can.Message(arbitration_id=0x100, data=bytes(bad), is_extended_id=False),  # bad CRC command
                can.Message(arbitration_id=0x110, data=bytes(bad), is_extended_id=False),  # bad CRC feedback
                can.Message(arbitration_id=0x110, data=replay, is_extended_id=False),  # replayed counter
                can.Message(arbitration_id=0x123, data=b"\x00" * 8, is_extended_id=False),  # unknown id
                can.Message(arbitration_id=0x100, data=b"\x00" * 3, is_extended_id=False),  # wrong length
                can.Message(arbitration_id=0x110, data=replay, is_extended_id=True),  # id type confusion
            ):
                intruder.send(msg)
            time.sleep(0.0005)

    thread = threading.Thread(target=inject, daemon=True)
    thread.start()
    try:
        rig.run_lockstep()
    finally:
        stop.set()
        thread.join(2)
    c, e = rig.controller.summary.frames, rig.emulator.summary.frames
    assert rig.controller.summary.ticks == 300
    for counts in (c, e):
        assert counts["bad_crc"] > 0 and counts["unknown_id"] > 0 and counts["bad_length"] > 0
        assert counts["id_type_mismatch"] > 0
    assert c["repeated"] + c["wrong_sequence"] > 0
    assert abs(truth(rig)["theta"][-1] - 0.05) < 0.05 * 0.05


def test_controller_ends_cleanly_when_the_actuators_fall_silent(rigs: Any) -> None:
    rig = rigs(lockstep=False, duration_s=None, health=HealthSettings(timeout_ticks=3))
    rig.controller.config = type(rig.controller.config)(
        lockstep=False, duration_s=5.0, spin_s=0.0, stop_after_all_failed_s=0.05, startup_timeout_s=1.0
    )

    # The emulator runs 0.3 s of wall time in the shared loop, then its node stops answering.
    class StopsAfter:
        def __init__(self, node: Any, ticks: int) -> None:
            self.node, self.ticks = node, ticks

        def start_realtime(self, **kw: Any) -> None:
            self.node.start_realtime(**kw)

        last_tick = -1

        def realtime_tick(self, tt: Any) -> bool:
            if tt.tick < self.ticks:
                self.node.realtime_tick(tt)
                self.last_tick = tt.tick
            return True

        def finish(self) -> None:
            self.node.finish()

        @property
        def summary(self) -> Any:
            return self.node.summary

    emulator = StopsAfter(rig.emulator, 300)
    run_together(rig.controller, emulator, spin_s=0.0)  # type: ignore[arg-type]
    s = rig.controller.summary
    assert "every channel failed" in s.stop_reason
    failed = [ev for ev in s.health_events if ev.new is HealthState.FAILED]
    assert len({ev.channel for ev in failed}) == 3
    # Declared failed 3 periods after the last feedback; ticks skipped by overruns on a loaded host shift it.
    delay = max(ev.tick for ev in failed) - emulator.last_tick
    assert 3 <= delay <= 3 + 1 + s.timing.skipped_ticks, s.format()


def test_counter_supervision_detects_a_babbling_replay() -> None:
    codec = FrameCodec()
    frame = codec.encode("CmdCurrent", {"ValveCurrent1": 0, "ValveCurrent2": 0, "ValveCurrent3": 0})
    rx = FrameCodec()
    statuses = [rx.decode(0x100, frame).status.value for _ in range(100)]
    assert statuses[0] == "ok" and set(statuses[1:]) == {"repeated"}
    assert e2e.COUNTER_MODULUS == 15


def _recorded(rig: Any, message: str, signal: str) -> np.ndarray:
    """Values of ``signal`` as they crossed the bus (a passive listener's decode)."""
    return np.array(rig.listener_values[message][signal])


def _run_with_listener(rig: Any) -> None:
    listener = rig.extra_bus()
    codec = FrameCodec()
    values: dict[str, dict[str, list[float]]] = {}
    stop = threading.Event()

    def listen() -> None:
        while not stop.is_set():
            msg = listener.recv(0.05)
            if msg is None:
                continue
            result = codec.decode_message(msg)
            if result.values is not None and result.name is not None:
                for key, value in result.values.items():
                    values.setdefault(result.name, {}).setdefault(key, []).append(value)

    thread = threading.Thread(target=listen, daemon=True)
    thread.start()
    rig.run_lockstep()
    time.sleep(0.2)
    stop.set()
    thread.join(2)
    rig.listener_values = values


@pytest.mark.parametrize(
    "fault",
    [
        SensorBias(sensor="position", channel=0, bias=10e-6, start_s=0.0),
        SensorDrift(sensor="force", channel=1, rate_per_s=2000.0, start_s=0.1),
        SensorStuck(sensor="pressure", channel=2, start_s=0.1),
        SensorNoise(sensor="force", channel=0, std=50.0, start_s=0.0),
        ValveNullBias(channel=1, current_A=0.01, start_s=0.0),
        ConstantLoad(torque_Nm=2000.0, start_s=0.15),
        SineLoad(amplitude_Nm=1000.0, frequency_hz=10.0, start_s=0.0),
    ],
    ids=["position_bias", "force_drift", "pressure_stuck", "force_noise", "null_bias", "load_step", "load_sine"],
)
def test_every_other_fault_is_played_through_the_node(rigs: Any, fault: Any) -> None:
    rig = rigs(duration_s=0.3, faults=FaultSet.of(fault))
    _run_with_listener(rig)
    t = truth(rig)
    assert rig.controller.summary.ticks == 300
    on_wire = rig.listener_values
    if isinstance(fault, SensorBias):
        offset = np.array(on_wire["FbPosition"]["Position1"][:300]) - t["x1"][:300]
        assert abs(np.median(offset) - 10e-6) <= 1e-6, "the LVDT of channel 1 reads 10 um high on the wire"
    elif isinstance(fault, SensorDrift):
        err = np.array(on_wire["FbForce"]["Force2"][:300]) - t["F2"][:300]
        assert err[250] - err[150] == pytest.approx(2000.0 * 0.1, abs=25.0), "2 kN/s drift after 0.1 s"
    elif isinstance(fault, SensorStuck):
        stuck = np.array(on_wire["FbPressure"]["LoadPressure3"])
        assert np.ptp(stuck[-40:]) == 0.0 and np.ptp(t["P3"][100:]) > 1e4
    elif isinstance(fault, SensorNoise):
        err = np.array(on_wire["FbForce"]["Force1"][:300]) - t["F1"][:300]
        assert 30.0 < np.std(err) < 80.0
    elif isinstance(fault, ValveNullBias):
        # At rest the spool of channel 2 sits k * i_null away from k * i_commanded.
        k = 3.04e-3
        assert abs((t["xv2"][-1] - k * t["i2"][-1]) - k * 0.01) < 0.2 * k * 0.01 + 2e-6
    else:
        assert np.ptp(t["M_L"]) > 0 and np.max(np.abs(t["M_L"])) <= 2000.0 + 1e-9
        assert abs(t["theta"][-1] - 0.05) < 0.2 * 0.05, "the loop holds the rudder against the load"


def test_realtime_start_reads_the_backlog_so_tick_0_sees_fresh_feedback(rigs: Any) -> None:
    """A controller that starts slowly (seconds, on a slow host) while the actuators already send
    finds a backlog queued on its socket; it must read it before tick 0, or its first ticks mix old
    samples with new ones (seen in the VM: all channels failed as implausible at tick 14)."""
    rig = rigs(lockstep=False, duration_s=None)
    rig.emulator.start_realtime()
    for tick in range(200):  # 200 periods of feedback queued before the controller starts
        rig.emulator._sample_and_send(tick)
    rig.controller._wait_for_feedback()
    s = rig.controller.summary
    assert s.stale_at_start > 200 * 2, s.stale_at_start  # force and position frames of 200 periods at least
    assert rig.buses[0].recv(0.0) is None, "the backlog was left for the ticks"
    assert "stale frames read before tick 0" in s.format()


def test_emulator_telemetry_row_decodes_to_its_truth_rows(rigs: Any) -> None:
    """The emulator pushes the raw state and its currents and modes; after the publisher's derivation
    every plotted series equals the truth CSV of the same tick."""
    from hil.rig.clock import TickTiming
    from hil.rig.frames import current_values, mode_values
    from hil.telemetry import TickBuffer, plant_schema

    rig = rigs(lockstep=False, duration_s=None)
    schema = plant_schema()
    buf = TickBuffer(schema, capacity=256)
    emu = type(rig.emulator)(
        rig.buses[1],
        rig.emulator.plant,
        rig.emulator.sensors,
        rig.emulator.config,
        truth=rig.emulator.truth,
        telemetry=buf,
        log=lambda s: None,
    )
    codec = FrameCodec()
    emu.start_realtime()
    for tick in range(60):
        currents = np.array([0.010, 0.012, 0.008]) * (tick >= 5)
        rig.buses[0].send(codec.encode_message("CmdCurrent", current_values(currents)))
        rig.buses[0].send(codec.encode_message("CmdMode", mode_values([0, 0, 1 if tick >= 40 else 0])))
        emu.realtime_tick(TickTiming(tick, time.perf_counter(), 0.0, 0))  # the frames came before its deadline
    emu.finish()
    rows = buf.drain()
    values = rows.values.copy()
    assert schema.derive is not None
    schema.derive(schema, values)
    truth_rows = truth(rig)
    # A period's row goes when the period closes: 60 ticks close 59 periods.
    assert len(rows) == 59 and np.array_equal(rows.ticks, truth_rows["tick"].astype(int))
    for stem, column in (
        ("force", "F"),
        ("position", "x"),
        ("pressure", "P"),
        ("spool", "xv"),
        ("current", "i"),
        ("mode", "mode"),
    ):
        for n in (1, 2, 3):
            np.testing.assert_array_equal(
                values[:, schema.index(f"{stem}_{n}")], truth_rows[f"{column}{n}"], err_msg=f"{stem}_{n}"
            )
    np.testing.assert_array_equal(values[:, schema.index("rudder_truth")], truth_rows["theta"])
    assert values[-1, schema.index("mode_3")] == 1.0 and np.ptp(values[:, schema.index("force_1")]) > 0


def test_drain_reads_at_most_its_budget_and_says_how_many(rigs: Any) -> None:
    from hil.rig.clock import TickTiming
    from hil.rig.frames import RxFrame, RxPath, drain, heartbeat_values

    rig = rigs(lockstep=False, duration_s=None)
    codec, receiver = FrameCodec(), FrameCodec()
    rx = RxPath(receiver)
    for _ in range(10):
        rig.buses[0].send(codec.encode_message("HeartbeatCtrl", heartbeat_values("Ctrl", 0, 0, codec)))
    accepted: list[str] = []

    def accept(frame: RxFrame, receive_time_s: float) -> bool:
        accepted.append(frame[0])
        return True

    assert drain(frame_io(rig.buses[1]).poll, rx, accept, 4) == 4
    assert drain(frame_io(rig.buses[1]).poll, rx, accept, 100) == 6
    assert drain(frame_io(rig.buses[1]).poll, rx, lambda f, t: True, 100) == 0
    assert accepted == ["HeartbeatCtrl"] * 10, "every frame accepted and handed over"
    assert receiver.counts[RxStatus.OK] == 10, "and counted in the codec's counts"
    # A node whose tick meets more frames than its budget counts that tick.
    for _ in range(rig.emulator.config.max_rx_per_tick + 5):
        rig.buses[0].send(codec.encode_message("HeartbeatCtrl", heartbeat_values("Ctrl", 0, 0, codec)))
    rig.emulator.start_realtime()
    rig.emulator.realtime_tick(TickTiming(0, time.perf_counter(), 0.0, 0))
    assert rig.emulator.summary.rx_budget_exhausted == 1
    rig.emulator.realtime_tick(TickTiming(1, time.perf_counter(), 0.0, 0))
    assert rig.emulator.summary.rx_budget_exhausted == 1
