"""The fault insertion unit in the closed loop, in one process: both nodes count what it did and survive.

* realtime: both nodes on the co-scheduled clock (:func:`run_together`), the gateway pumped by
  their tick (:class:`InProcessFiu`), as ``hil run --fiu`` runs it;
* lockstep: controller and emulator in their lockstep roles (threads), the gateway between two
  in-process channels on its lockstep clock (:class:`BusGateway`, as ``hil fiu --clock lockstep``
  runs between vcan0 and vcan1): the same faults give the same events and the same rudder.
"""

from __future__ import annotations

import itertools
import json
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil.control.registry import design_law, make_law, settings_for_law
from hil.fiu.gateway import BusGateway, FaultEventLog, InProcessFiu
from hil.fiu.injector import FaultInjector
from hil.fiu.plan import FaultPlan, load_fault_plan, parse_fault_plan
from hil.params import RigParameters
from hil.runtime.controller_node import ControllerConfig, ControllerNode
from hil.runtime.health import HealthState
from hil.runtime.together import run_together
from hil.wire.codec import FrameCodec
from hil.wire.loopback import LoopbackBus
from plant_emulator.model import Plant
from plant_emulator.node import EmulatorConfig, EmulatorNode
from plant_emulator.sensors import SensorConfig, SensorModel
from plant_emulator.truth import TruthWriter, read_truth

_channels = itertools.count()
_DESIGNS: dict[bool, Any] = {}
FEEDBACK = {"FbForce", "FbPosition", "FbRudder", "FbPressure", "FbSpoolStatus", "HeartbeatAct"}
DURATION_S = 0.5
CODEC = FrameCodec()


def _law(realtime: bool) -> Any:
    params = RigParameters.paper()
    if realtime not in _DESIGNS:
        # Both modes apply commands at the rig's command latency (hil.params.DEFAULT_COMMAND_LATENCY_S).
        _DESIGNS[realtime] = design_law("paper", params, 1e-3, settings_for_law("paper")).design
    return make_law("paper", _DESIGNS[realtime])


@dataclass
class Nodes:
    controller: ControllerNode
    emulator: EmulatorNode
    truth_path: Path


def make_nodes(controller_bus: Any, emulator_bus: Any, truth_path: Path, *, lockstep: bool) -> Nodes:
    params = RigParameters.paper()
    emulator = EmulatorNode(
        emulator_bus,
        Plant(params),
        SensorModel(params, SensorConfig.ideal(), 1),
        EmulatorConfig(lockstep=lockstep, idle_exit_s=2.0, spin_s=0.0, duration_s=None if lockstep else DURATION_S),
        truth=TruthWriter(truth_path),
        log=lambda s: None,
    )
    controller = ControllerNode(
        controller_bus,
        _law(realtime=not lockstep),
        params,
        lambda t: 0.05 if t >= 0.01 else 0.0,
        ControllerConfig(lockstep=lockstep, duration_s=DURATION_S, spin_s=0.0),
        log=lambda s: None,
    )
    return Nodes(controller, emulator, truth_path)


def truth(path: Path) -> dict[str, np.ndarray]:
    return read_truth(path)


def read_events(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def injected(events: Sequence[dict[str, Any]], action: str, messages: set[str] | None = None) -> int:
    return sum(1 for e in events if e["action"] == action and (messages is None or e["message"] in messages))


def flood_frames(events: Sequence[dict[str, Any]], side: str) -> int:
    return sum(e["detail"]["frames"] for e in events if e["action"] == "flood" and side in e["detail"]["sides"])


def wrong_data_id(events: Sequence[dict[str, Any]]) -> int:
    """Masquerades whose CRC was computed over another message's data ID (a bad CRC at the receiver)."""
    return sum(
        1 for e in events if e["action"] == "masquerade" and e["detail"]["data_id"] != CODEC.spec(e["message"]).data_id
    )


@pytest.fixture
def catalogue() -> FaultPlan:
    return load_fault_plan("catalogue")


def assert_counted(events: Sequence[dict[str, Any]], nodes: Nodes) -> None:
    """What the gateway did against what each node counted, cause by cause."""
    ctrl, emu = nodes.controller.summary.frames, nodes.emulator.summary.frames
    # every corrupted feedback frame reaches the controller and is rejected for its cause
    corrupt = injected(events, "bit_flip", FEEDBACK) + injected(events, "id_swap", FEEDBACK) + wrong_data_id(events)
    assert ctrl["bad_crc"] == corrupt > 0
    assert ctrl["bad_length"] == injected(events, "dlc", FEEDBACK) > 0
    assert ctrl["unknown_id"] == flood_frames(events, "controller") > 0
    assert emu["unknown_id"] == flood_frames(events, "emulator") > 0
    # the copies of commands are repeated counters at the emulator
    assert emu["repeated"] >= injected(events, "duplicate", {"CmdCurrent"}) > 0
    assert ctrl["repeated"] >= injected(events, "replay", FEEDBACK) > 0


REALTIME_PLAN = """
seed = 3
[[fault]]
kind = "duplicate"
message = "CmdCurrent"
start_s = 0.1
end_s = 0.2
[[fault]]
kind = "dlc"
message = "FbPressure"
length = 3
start_s = 0.1
end_s = 0.2
[[fault]]
kind = "bit_flip"
message = "FbPressure"
probability = 0.5
start_s = 0.2
end_s = 0.3
[[fault]]
kind = "id_swap"
message = "FbPressure"
to_message = "FbRudder"
start_s = 0.3
end_s = 0.4
[[fault]]
kind = "flood"
id = 0
rate_hz = 3000
start_s = 0.1
end_s = 0.3
"""


def test_realtime_in_one_process_both_nodes_count_the_faults_and_the_loop_survives(tmp_path: Path) -> None:
    """Faults in 100 ms windows on what the health monitor tolerates (pressure, copies, a flood): a
    loaded host may skip ticks (the benchmark's business), the frame counts hold whatever the timing."""
    plan = parse_fault_plan(REALTIME_PLAN, source="realtime-plan")
    events_path = tmp_path / "fiu-events.jsonl"
    fiu = InProcessFiu(
        FaultInjector(plan.faults, seed=plan.seed),
        channel=f"fiu-rt-{next(_channels)}",
        period_s=1e-3,
        log=FaultEventLog(events_path),
    )
    try:
        nodes = make_nodes(fiu.controller_bus, fiu.emulator_bus, tmp_path / "truth.csv", lockstep=False)
        run_together(nodes.controller, nodes.emulator, spin_s=0.0, gateway=fiu.gateway)
    finally:
        fiu.shutdown()
    s = nodes.controller.summary
    assert s.stop_reason == "duration 0.5 s reached", s.format()
    events = read_events(events_path)
    assert {e["kind"] for e in events} == {f.kind for f in plan.faults}, "every fault of the plan acted"
    assert all(e["tick"] == round(e["time_s"] * 1e3) for e in events), "events carry the gateway's tick"
    ctrl, emu = s.frames, nodes.emulator.summary.frames
    assert ctrl["bad_crc"] == injected(events, "bit_flip")
    # FbPressure (7 bytes) under FbRudder's identifier (6 bytes) is refused for its length
    assert ctrl["bad_length"] == injected(events, "dlc") + injected(events, "id_swap")
    assert ctrl["unknown_id"] == flood_frames(events, "controller")
    assert emu["unknown_id"] == flood_frames(events, "emulator")
    assert emu["repeated"] == injected(events, "duplicate")
    assert not any(e.new is HealthState.FAILED for e in s.health_events), s.format()
    # the realtime design (one period of transport delay) is within 10 % of the 0.05 rad step at 0.5 s
    assert abs(truth(nodes.truth_path)["theta"][-1] - 0.05) < 0.1 * 0.05, "the rudder still follows the step"


def run_lockstep(tmp_path: Path, plan: FaultPlan, name: str) -> tuple[Nodes, list[dict[str, Any]], Any]:
    """Controller, emulator and the gateway (lockstep clock) on two in-process channels, in threads."""
    channel = f"fiu-ls-{next(_channels)}"
    ctrl_bus, gw_ctrl = LoopbackBus(f"{channel}-c"), LoopbackBus(f"{channel}-c")
    emu_bus, gw_emu = LoopbackBus(f"{channel}-e"), LoopbackBus(f"{channel}-e")
    events_path = tmp_path / f"{name}-events.jsonl"
    gateway = BusGateway(
        FaultInjector(plan.faults, seed=plan.seed),
        gw_ctrl,
        gw_emu,
        clock="lockstep",
        period_s=1e-3,
        log=FaultEventLog(events_path),
    )
    nodes = make_nodes(ctrl_bus, emu_bus, tmp_path / f"{name}-truth.csv", lockstep=True)
    summaries: list[Any] = []
    fiu_thread = threading.Thread(target=lambda: summaries.append(gateway.run()), daemon=True)
    emu_thread = threading.Thread(target=nodes.emulator.run, daemon=True)
    fiu_thread.start()
    emu_thread.start()
    try:
        nodes.controller.run()
    finally:
        nodes.emulator.stop()
        emu_thread.join(10)
        gateway.stop()
        fiu_thread.join(10)
        assert gateway.log is not None
        gateway.log.close()
        for bus in (ctrl_bus, gw_ctrl, emu_bus, gw_emu):
            bus.shutdown()
    return nodes, read_events(events_path), summaries[0]


def test_lockstep_faults_are_deterministic_and_every_one_is_counted(tmp_path: Path, catalogue: FaultPlan) -> None:
    a, events_a, summary_a = run_lockstep(tmp_path, catalogue, "a")
    b, events_b, _ = run_lockstep(tmp_path, catalogue, "b")
    s = a.controller.summary
    assert s.ticks == 500 and s.stop_reason == "duration 0.5 s reached", s.format()
    assert events_a == events_b, "same faults, same seed: the same events at the same ticks"
    ta, tb = truth(a.truth_path), truth(b.truth_path)
    for key in ("theta", "F1", "F2", "F3", "i1", "i2", "i3"):
        np.testing.assert_array_equal(ta[key], tb[key], err_msg=f"lockstep with faults not deterministic in {key}")
    assert a.controller.summary.frames == b.controller.summary.frames
    assert a.emulator.summary.frames == b.emulator.summary.frames

    # each fault acted in its window, at the tick the file says (lockstep: time = tick x period)
    for number, fault in enumerate(catalogue.faults, start=1):
        ticks = [e["tick"] for e in events_a if e["fault"] == number]
        assert ticks, f"fault[{number}] ({fault.kind}) never acted"
        end = 1e9 if fault.end_s is None else fault.end_s
        # after the window: held frames, the restart, the delay's queue, a flood's frame due in the last period
        late = {"reorder": 50, "silence": 200, "delay": 50, "flood": 1}.get(fault.kind, 0)
        assert all(fault.start_s - 1e-9 <= e * 1e-3 < end + late * 1e-3 for e in ticks), (fault, ticks)
    assert_counted(events_a, a)
    assert [len(e["detail"]["positions"]) for e in events_a if e["action"] == "bit_flip"] == [2, 2]
    # the loop survived: no channel failed, the emulator never went to fail-safe after its start
    assert not any(e.new is HealthState.FAILED for e in s.health_events), s.format()
    assert a.emulator.summary.failsafe_entries == 0
    assert abs(ta["theta"][-1] - 0.05) < 0.05 * 0.05
    assert summary_a.held_at_end == 0 and summary_a.tx_errors == 0


def test_lockstep_restart_fails_the_channels_and_the_nodes_keep_running(tmp_path: Path) -> None:
    """The actuators silent for 20 ms, then back with their counters at 0: the controller fails every
    channel 3 ticks in (its documented timeout), the first frame of each message after the restart is a
    wrong sequence, and both nodes run on to the end of the run, the actuators damping."""
    nodes, events, _ = run_lockstep(tmp_path, load_fault_plan("restart"), "restart")
    s = nodes.controller.summary
    failed = [e for e in s.health_events if e.new is HealthState.FAILED]
    assert {e.channel for e in failed} == {1, 2, 3}
    assert all(100 < e.tick <= 103 for e in failed), [e.format() for e in failed]
    restarts = [e for e in events if e["action"] == "restart"]
    assert {e["message"] for e in restarts} >= {"FbForce", "FbPosition"}
    assert all(e["detail"]["counter"] == 0 for e in restarts)
    assert s.frames["wrong_sequence"] >= 2
    # both nodes ran to the end: the controller with every channel failed, the actuators damping as commanded
    assert s.ticks == 500 and s.stop_reason == "duration 0.5 s reached", s.format()
    assert [m.name for m in nodes.emulator.plant.modes] == ["DAMPING"] * 3


@pytest.fixture(autouse=True)
def _no_leftover_channels() -> Iterator[None]:
    yield
    leftovers = [name for name in LoopbackBus._channels if name.startswith("fiu-")]
    assert not leftovers, f"channels left open: {leftovers}"


def test_losses_timed_to_the_timeout_window_never_trip_it(tmp_path: Path) -> None:
    """One FbForce frame in every 3 periods lost for 0.2 s: the controller's timeout wants 3 ticks in a row
    without valid feedback, so it never fires; each gap is one 'skipped' frame (E2E accepts a jump of 2)."""
    nodes, events, _ = run_lockstep(tmp_path, load_fault_plan("monitor_window"), "window")
    s = nodes.controller.summary
    drops = [e["tick"] for e in events if e["action"] == "drop"]
    assert drops == list(range(100, 300, 3))
    assert s.frames["skipped"] == len(drops) and s.frames["wrong_sequence"] == 0
    assert not any(e.new is HealthState.FAILED for e in s.health_events), s.format()
    assert s.ticks == 500
