"""The node skeleton (hil.rig.node): how a run starts, ends and hands steps over, for both nodes."""

from __future__ import annotations

import dataclasses
import threading
import time
from typing import Any

import can
import pytest

from hil import jit
from hil.params import RigParameters
from hil.rig.clock import TickTiming
from hil.rig.frames import MODE_DAMPING, NODE_STOPPING
from hil.rig.node import LockstepTimeoutError, StartupTimeoutError
from hil.runtime.controller_node import ControllerConfig, ControllerNode
from hil.wire.codec import FrameCodec
from tests.runtime.conftest import law

FAULT_LOCKSTEP_TIMEOUT = 1  # the emulator's heartbeat fault code for a missing SimStep


class RefusesOneId(can.BusABC):
    """A bus whose sends of one frame ID fail (a full transmit queue, say); it keeps what it sent."""

    def __init__(self, refused_id: int) -> None:
        super().__init__(channel="refuses-one-id")
        self.refused_id = refused_id
        self.sent: list[can.Message] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id == self.refused_id:
            raise can.CanOperationError("transmit buffer full")
        self.sent.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False


def controller_on(bus: can.BusABC, **config: Any) -> ControllerNode:
    return ControllerNode(
        bus, law(), RigParameters.paper(), lambda t: 0.0, ControllerConfig(spin_s=0.0, **config), log=lambda s: None
    )


@pytest.mark.parametrize("refused", ["HeartbeatCtrl", "CmdMode"])
def test_finish_commands_damping_whatever_the_other_send_does(refused: str) -> None:
    """The damping command and the stopping heartbeat are sent each on its own: a failed heartbeat
    (a full queue) must not leave the actuators active, and a failed damping send still says goodbye."""
    codec = FrameCodec()
    bus = RefusesOneId(codec.spec(refused).frame_id)
    node = controller_on(bus)
    node.finish()
    decoded = {r.name: r.values for r in (FrameCodec().decode_message(m) for m in bus.sent)}
    if refused == "HeartbeatCtrl":
        assert decoded["CmdMode"] == {f"ModeCmd{n}": MODE_DAMPING for n in (1, 2, 3)}
        assert "HeartbeatCtrl" not in decoded
    else:
        assert "CmdMode" not in decoded
        assert decoded["HeartbeatCtrl"] is not None and decoded["HeartbeatCtrl"]["CtrlNodeState"] == NODE_STOPPING
    assert node.summary.frames["tx_error"] == 1, "the failed send is counted"
    bus.shutdown()


def test_finish_sends_damping_before_the_heartbeat() -> None:
    bus = RefusesOneId(-1)
    controller_on(bus).finish()
    assert [FrameCodec().decode_message(m).name for m in bus.sent] == ["CmdMode", "HeartbeatCtrl"]
    bus.shutdown()


def test_a_realtime_start_without_actuators_is_a_startup_timeout(rigs: Any) -> None:
    rig = rigs(lockstep=False, duration_s=None)
    node = controller_on(rig.buses[0], startup_timeout_s=0.2)
    with pytest.raises(StartupTimeoutError, match=r"no feedback from channel\(s\) \[1, 2, 3\]") as caught:
        node._wait_for_feedback()
    assert not isinstance(caught.value, LockstepTimeoutError), "a realtime start-up is no lockstep step"
    summary = node.run()
    assert summary.stop_reason.startswith("no feedback from channel(s) [1, 2, 3]") and summary.ticks == 0


def test_a_lockstep_start_without_emulator_is_a_startup_timeout(rigs: Any) -> None:
    rig = rigs(lockstep=True)
    node = controller_on(rig.buses[0], lockstep=True, startup_timeout_s=0.6)
    summary = node.run()
    assert "did not acknowledge a reset within 0.6 s" in summary.stop_reason
    assert summary.lockstep_retries >= 2 and summary.ticks == 0


def test_a_lost_lockstep_step_ends_the_run_with_a_lockstep_timeout(rigs: Any) -> None:
    """The emulator plays 50 periods and stops answering: the controller's tick 51 never comes."""
    rig = rigs(lockstep=True, duration_s=0.3)
    rig.emulator.config = dataclasses.replace(rig.emulator.config, duration_s=0.05)
    rig.controller.config = dataclasses.replace(rig.controller.config, lockstep_timeout_s=0.3)
    rig.run_lockstep()
    s = rig.controller.summary
    assert s.stop_reason == "lockstep: no SimAck for tick 51 within 0.3 s (emulator stopped?)", s.stop_reason
    assert s.ticks == 51
    assert rig.emulator.summary.stop_reason == "duration 0.05 s reached" and rig.emulator.summary.ticks == 50


class Stepper:
    """Plays the controller's side of the lockstep handshake by hand, on its own bus."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus, self.codec = bus, FrameCodec()

    def send(self, tick: int, *, reset: bool = False, stop: bool = False) -> None:
        self.bus.send(
            self.codec.encode_message(
                "SimStep", {"SimStepTick": tick, "SimScenarioId": 7, "SimReset": float(reset), "SimStop": float(stop)}
            )
        )

    def ack(self, timeout_s: float = 2.0) -> dict[str, float] | None:
        """The next SimAck's values (None: none within ``timeout_s``)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.bus.recv(0.05)
            if msg is not None:
                result = self.codec.decode_message(msg)
                if result.name == "SimAck":
                    return result.values
        return None


def start_emulator(rig: Any, **config: Any) -> tuple[threading.Thread, list[str], Stepper]:
    lines: list[str] = []
    rig.emulator.log = lines.append
    rig.emulator.config = dataclasses.replace(rig.emulator.config, **config)
    thread = threading.Thread(target=rig.emulator.run, daemon=True)
    thread.start()
    return thread, lines, Stepper(rig.extra_bus())


def test_the_follower_answers_the_steps_ignores_others_and_stops_on_simstop(rigs: Any) -> None:
    rig = rigs(lockstep=True)
    thread, lines, stepper = start_emulator(rig)
    stepper.send(91, reset=True)
    reset_ack = stepper.ack()
    assert reset_ack is not None and reset_ack["SimAckTick"] == 91 and reset_ack["SimResetDone"] == 1
    stepper.send(5)  # not the tick the emulator is at
    assert stepper.ack(0.3) is None, "a step for another tick is not answered"
    assert "plant emulator: lockstep: SimStep(5) while at tick 0; ignored" in lines, lines
    stepper.send(0)
    ack = stepper.ack()
    assert ack is not None and ack["SimAckTick"] == 1 and ack["SimAckScenarioId"] == 7
    assert ack["SimCmdMissing"] == 1, "no CmdCurrent came with step 0"
    stepper.send(1, stop=True)
    thread.join(5)
    assert not thread.is_alive()
    assert rig.emulator.summary.stop_reason == "SimStop received" and rig.emulator.summary.ticks == 1


def test_the_follower_waits_for_a_first_controller_and_leaves_an_idle_one(rigs: Any) -> None:
    rig = rigs(lockstep=True)
    listener = rig.extra_bus()
    thread, _, stepper = start_emulator(rig, lockstep_timeout_s=0.1, idle_exit_s=0.3)
    time.sleep(0.6)
    assert thread.is_alive(), "before any controller stepped it, the emulator keeps waiting"
    stepper.send(3, reset=True)
    assert stepper.ack() is not None
    thread.join(5)
    assert not thread.is_alive()
    s = rig.emulator.summary
    assert s.stop_reason == "no SimStep for 0.3 s" and s.lockstep_timeouts > 3, (s.stop_reason, s.lockstep_timeouts)
    codec = FrameCodec()
    faults = []
    while (msg := listener.recv(0.0)) is not None:
        result = codec.decode_message(msg)
        if result.name == "HeartbeatAct" and result.values is not None:
            faults.append(result.values["ActFaultCode"])
    assert FAULT_LOCKSTEP_TIMEOUT in faults, "each late step is said on the bus too"


def test_a_node_warms_its_kernels_up_before_its_first_tick(rigs: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    rig = rigs(lockstep=True, duration_s=0.02)
    ticks_at_warm_up: list[tuple[int, int]] = []

    def hook() -> None:
        ticks_at_warm_up.append((rig.controller.summary.ticks, rig.emulator.summary.ticks))

    monkeypatch.setitem(jit._WARM_UPS, "tests.runtime.test_node_skeleton", hook)
    rig.run_lockstep()
    assert rig.controller.summary.ticks == 20
    assert ticks_at_warm_up == [(0, 0), (0, 0)], "each node warmed up once, before any tick of either"


def test_co_scheduled_nodes_warm_up_once_before_the_shared_clock(rigs: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    from hil.runtime.together import run_together

    rig = rigs(lockstep=False, duration_s=0.05)
    ticks_at_warm_up: list[tuple[int, int]] = []
    monkeypatch.setitem(
        jit._WARM_UPS,
        "tests.runtime.test_node_skeleton",
        lambda: ticks_at_warm_up.append((rig.controller.summary.ticks, rig.emulator.summary.ticks)),
    )
    run_together(rig.controller, rig.emulator, spin_s=0.0)
    assert rig.controller.summary.ticks > 0
    assert ticks_at_warm_up == [(0, 0)]


class ScriptedClock:
    """A realtime clock whose ticks the test gives (a host's stalls, exactly where the test wants them)."""

    reads_frames = True
    hand_over = None

    def __init__(self, ticks: list[TickTiming]) -> None:
        self.ticks = iter(ticks)
        self.overruns = sum(1 for t in ticks if t.skipped)
        self.skipped_ticks = sum(t.skipped for t in ticks)

    def start(self) -> None:
        pass

    def begin(self) -> None:
        pass

    def wait_next(self) -> TickTiming | None:
        return next(self.ticks, None)


def test_an_overrun_past_the_end_counts_only_the_runs_periods(rigs: Any) -> None:
    """The last overrun jumps from tick 95 to tick 105 of a 100-tick run: of its 9 skipped periods only
    96-99 are the run's, so ticks run + ticks skipped = the run's periods (before, 5 too many)."""
    rig = rigs(lockstep=False, duration_s=0.1)
    node = rig.controller
    node.run_ticks(
        ScriptedClock([TickTiming(k, k * 1e-3, 0.0, 0) for k in range(96)] + [TickTiming(105, 0.105, 0.0, 9)])
    )
    s = node.summary
    assert s.stop_reason == "duration 0.1 s reached"
    assert (s.ticks, s.timing.overruns, s.timing.skipped_ticks) == (96, 1, 4)


def test_co_scheduled_nodes_count_the_runs_periods_whatever_the_host_skips(rigs: Any) -> None:
    """However a busy host makes the shared clock skip (here a stall in the last ticks, likely past the
    end), every period of the run is run or skipped, and both nodes count the same skipped periods."""
    from hil.runtime.together import run_together

    def reference(t_s: float) -> float:
        if 0.095 <= t_s < 0.096:
            time.sleep(0.012)
        return 0.0

    rig = rigs(lockstep=False, duration_s=0.1, reference=reference)
    run_together(rig.controller, rig.emulator, spin_s=0.0)
    s = rig.controller.summary
    assert s.stop_reason == "duration 0.1 s reached", s.format()
    assert s.ticks + s.timing.skipped_ticks == 100, s.format()
    assert rig.emulator.summary.timing.skipped_ticks == s.timing.skipped_ticks
