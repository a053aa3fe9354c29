"""An emulator overrun replays the skipped periods with the commands of their time; on time, each
command acts from the plant substep after its arrival.

Real actuator electronics never stall; an emulator on a loaded host does. Seen in the VM tier:
the emulator went 340 ms without a tick while holding the first command of a step (0.22 A), the
plant integrated that whole gap on it and the rudder flew to 0.45 rad, far outside every
sensor's range. Replayed, each missed period gets the command that had arrived by its deadline.

The bus here is a scripted python-can bus: frames carry the receive times the test gives them,
so the schedule is exact however loaded the machine is.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from hil.params import RigParameters
from hil.rig.clock import TickTiming
from hil.wire.codec import FrameCodec
from plant_emulator import node as emulator_node
from plant_emulator.model import Plant
from plant_emulator.node import EmulatorConfig, EmulatorNode
from plant_emulator.sensors import SensorConfig, SensorModel
from plant_emulator.truth import TruthWriter, read_truth

PERIOD = 1e-3
T0 = 1000.0  # tick 0's deadline, perf_counter clock [s]


class ScriptedClock:
    """The node's ``time`` module here: ``perf_counter`` reads ``now`` (the tick's deadline, set by the test)
    and ``time`` is a fixed offset from it. The node maps bus receive times onto its deadlines with
    ``time() - perf_counter()``; on real clocks that moves by whatever passes between the two reads
    (tens of microseconds on a loaded host, enough to move a command to another substep)."""

    wall_minus_perf = 1.7e9

    def __init__(self) -> None:
        self.now = T0

    def perf_counter(self) -> float:
        return self.now

    def time(self) -> float:
        return self.now + self.wall_minus_perf


CLOCK = ScriptedClock()


@pytest.fixture(autouse=True)
def _scripted_time(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(emulator_node, "time", CLOCK)


class ScriptedBus(can.BusABC):
    """Receives the frames queued by the test, with the receive times it gave them; drops what is sent."""

    def __init__(self) -> None:
        super().__init__(channel="scripted")
        self.queue: deque[can.Message] = deque()

    def receive(self, msg: can.Message, perf_time_s: float) -> None:
        """Queue ``msg`` as received at ``perf_time_s`` (perf_counter clock; stamped in wall-clock time)."""
        msg.timestamp = CLOCK.wall_minus_perf + perf_time_s
        self.queue.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self.queue.popleft() if self.queue else None), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass


_BUSES: list[ScriptedBus] = []


@pytest.fixture(autouse=True)
def _shut_the_buses() -> Iterator[None]:
    yield
    while _BUSES:
        _BUSES.pop().shutdown()


def rows(path: Path) -> list[dict[str, float]]:
    """The truth's rows so far (the node still runs: its journal), one dict a row."""
    table = read_truth(path)
    return [dict(zip(table, values, strict=True)) for values in zip(*(v.tolist() for v in table.values()), strict=True)]


def frozen_clock() -> float:
    """A replay clock that never advances: the replay is never out of time, however loaded the host."""
    return 0.0


def make_node(
    tmp_path: Path, name: str, replay_clock: Callable[[], float] = frozen_clock, **config: Any
) -> tuple[EmulatorNode, ScriptedBus, Path]:
    bus = ScriptedBus()
    _BUSES.append(bus)
    params = RigParameters.paper()
    path = tmp_path / f"{name}.csv"
    node = EmulatorNode(
        bus,
        Plant(params),
        SensorModel(params, SensorConfig.ideal(), 0),
        EmulatorConfig(control_period_s=PERIOD, **config),
        truth=TruthWriter(path),
        log=lambda _: None,
        replay_clock=replay_clock,
    )
    node.start_realtime()
    return node, bus, path


def command(codec: FrameCodec, current_A: float) -> can.Message:
    return codec.encode_message("CmdCurrent", {f"ValveCurrent{n}": current_A for n in (1, 2, 3)})


def run_tick(node: EmulatorNode, tt: TickTiming) -> bool:
    """``node``'s realtime tick ``tt``, run at its deadline on the scripted clock."""
    CLOCK.now = tt.deadline_s
    return node.realtime_tick(tt)


def tick(node: EmulatorNode, k: int, skipped: int = 0) -> None:
    assert run_tick(node, TickTiming(k, T0 + k * PERIOD, 0.0, skipped))


def test_skipped_periods_get_the_commands_received_before_their_deadlines(tmp_path: Path) -> None:
    node, bus, path = make_node(tmp_path, "replay", failsafe_ticks=3)
    codec = FrameCodec()
    bus.receive(command(codec, 0.01), T0 - 0.5 * PERIOD)
    tick(node, 0)
    # The emulator stalls until tick 6. One command arrives in each of the periods before ticks 2,
    # 3 and 4 (two before tick 3: the later one counts), then none: the controller stalled too.
    bus.receive(command(codec, 0.02), T0 + 1.53 * PERIOD)
    bus.receive(command(codec, 0.025), T0 + 2.23 * PERIOD)
    bus.receive(command(codec, 0.03), T0 + 2.73 * PERIOD)
    bus.receive(command(codec, 0.04), T0 + 3.87 * PERIOD)
    tick(node, 6, skipped=5)
    truth = rows(path)  # written row by row, unbuffered, as each period closes
    assert [int(r["tick"]) for r in truth] == list(range(6)), "every period closed has its truth row"
    # Period 0 had no new command: tick 0's held; periods 1-3 each end on the latest received in them.
    assert [r["i1"] for r in truth] == pytest.approx([0.01, 0.02, 0.03, 0.04, 0.04, 0.04], abs=1e-5)
    assert [int(r["cmd_age"]) for r in truth] == [0, 1, 0, 0, 0, 1]
    assert [int(r["fail_safe1"]) for r in truth] == [0] * 6
    assert node.summary.replayed_ticks == 5 and node.summary.held_ticks == 0
    tick(node, 7)
    tick(node, 8)
    assert int(rows(path)[-1]["fail_safe1"]) == 1, "3 periods after the last command: fail-safe, on time"


def test_a_frame_due_later_waits_for_its_period(tmp_path: Path) -> None:
    """The replay reads one frame past its period's deadline: that frame is kept, not lost."""
    node, bus, path = make_node(tmp_path, "later", failsafe_ticks=100)
    codec = FrameCodec()
    bus.receive(command(codec, 0.01), T0 - 0.5 * PERIOD)
    tick(node, 0)
    bus.receive(command(codec, 0.05), T0 + 2.53 * PERIOD)  # after tick 2's deadline: it is tick 3's
    tick(node, 3, skipped=2)
    assert [r["i1"] for r in rows(path)] == pytest.approx([0.01, 0.01, 0.05], abs=1e-5)
    node.finish()
    assert node.summary.frames["ok"] == 2


def test_the_replayed_plant_matches_an_emulator_that_was_on_time(tmp_path: Path) -> None:
    """The same commands once with every tick on time and once with ticks 1-4 skipped: same states."""
    codec_a, codec_b = FrameCodec(), FrameCodec()
    on_time, bus_a, path_a = make_node(tmp_path, "on-time")
    stalled, bus_b, path_b = make_node(tmp_path, "stalled")
    currents = [0.05, -0.02, 0.03, 0.0, 0.01, 0.02]
    for k, current in enumerate(currents):
        # off the substep boundaries: the bus and perf clocks are mapped to about a microsecond
        bus_a.receive(command(codec_a, current), T0 + (k - 0.47) * PERIOD)
        bus_b.receive(command(codec_b, current), T0 + (k - 0.47) * PERIOD)
        tick(on_time, k)
        if k == 0:
            tick(stalled, 0)
    tick(stalled, 5, skipped=4)
    a, b = rows(path_a), rows(path_b)
    assert len(a) == len(b) == 5
    for key in ("theta", "x1", "F1", "F2", "i1", "i2", "cmd_age"):
        np.testing.assert_allclose([r[key] for r in b], [r[key] for r in a], rtol=0, atol=1e-12, err_msg=key)


def test_beyond_the_replay_limit_the_rest_passes_with_the_held_command(tmp_path: Path) -> None:
    node, bus, path = make_node(tmp_path, "held", max_replay_ticks=2, failsafe_ticks=100)
    codec = FrameCodec()
    bus.receive(command(codec, 0.01), T0 - 0.5 * PERIOD)
    tick(node, 0)
    tick(node, 60, skipped=59)  # 59 ms: far more time than 2 periods take to replay
    assert [int(r["tick"]) for r in rows(path)] == [0, 1, 2], "2 periods replayed, 57 held: the first has its row"
    assert node.summary.replayed_ticks == 2 and node.summary.held_ticks == 57


def test_a_replay_takes_at_most_half_the_stall(tmp_path: Path) -> None:
    """A host too slow to replay a period in half a period replays part and holds the rest: each
    overrun is then at most half the one before, so the node gets back on time."""
    reads = iter(range(1_000))
    # Each read of the replay clock is one period later: replaying a period costs a whole period.
    node, _, path = make_node(tmp_path, "slow", replay_clock=lambda: next(reads) * PERIOD, replay_time_fraction=0.5)
    tick(node, 0)
    tick(node, 6, skipped=5)
    s = node.summary
    # Half of the 5-period stall is 2.5 periods of replay: 2 periods fit, 3 pass on the held command.
    assert (s.replayed_ticks, s.held_ticks) == (2, 3)
    assert len(rows(path)) == 1 + s.replayed_ticks, "the replayed periods' rows and the first held one's"


def test_a_replay_stops_at_the_run_length(tmp_path: Path) -> None:
    node, _, path = make_node(tmp_path, "duration", duration_s=3 * PERIOD, failsafe_ticks=100)
    tick(node, 0)
    assert not run_tick(node, TickTiming(6, T0 + 6 * PERIOD, 0.0, 5)), "the run is over after tick 2"
    assert [int(r["tick"]) for r in rows(path)] == [0, 1, 2]
    assert node.summary.replayed_ticks == 2 and node.summary.held_ticks == 0


def test_periods_held_past_the_run_length_are_not_played(tmp_path: Path) -> None:
    """Without replay the skipped periods pass on the held command, but none beyond the run's end."""
    node, _, path = make_node(tmp_path, "held-end", duration_s=3 * PERIOD, failsafe_ticks=100, max_replay_ticks=0)
    tick(node, 0)
    plant_time_s = node.plant.time_s
    assert not run_tick(node, TickTiming(6, T0 + 6 * PERIOD, 0.0, 5)), "the run is over after tick 2"
    assert node.summary.held_ticks == 2 and node.summary.ticks == 3
    assert node.plant.time_s - plant_time_s == pytest.approx(3 * PERIOD, abs=1e-12), "to the end, not past it"
    assert [int(r["tick"]) for r in rows(path)] == [0], "tick 0's period closes with its row, the held ones none"


def test_a_command_acts_from_the_substep_after_its_arrival(tmp_path: Path) -> None:
    """On time: the plant equals one stepped by hand with each command from the substep after its receive
    time (plain steps give the same bits), and the measured latency is that substep's time after the sample."""
    t0 = T0 + 100.0
    node, bus, _ = make_node(tmp_path, "arrival", failsafe_ticks=100)
    codec = FrameCodec()
    bus.receive(command(codec, 0.01), t0 - 0.5 * PERIOD)
    assert run_tick(node, TickTiming(0, t0, 0.0, 0))
    bus.receive(command(codec, 0.03), t0 + 0.23 * PERIOD)  # substep 2.3: applied from substep 3
    bus.receive(command(codec, -0.02), t0 + 0.55 * PERIOD)  # substep 5.5: from substep 6
    assert run_tick(node, TickTiming(1, t0 + PERIOD, 0.0, 0))
    bus.receive(command(codec, 0.015), t0 + 1.95 * PERIOD)  # substep 9.5: from the next period's start
    assert run_tick(node, TickTiming(2, t0 + 2 * PERIOD, 0.0, 0))
    assert run_tick(node, TickTiming(3, t0 + 3 * PERIOD, 0.0, 0))
    # The commands as the wire carries them (17-bit currents, 1e-5 A steps).
    by_hand = Plant(RigParameters.paper())
    h = by_hand.substep_s
    for current, substeps in ((0.01, 3), (0.03, 3), (-0.02, 4), (-0.02, 10), (0.015, 10)):
        by_hand.step(np.full(3, round(current / 1e-5) * 1e-5), substeps * h)
    np.testing.assert_array_equal(node.plant.state_vector(), by_hand.state_vector())
    latency = node.summary.command_latency
    assert latency.count == 3
    assert latency.percentile_s(0) == pytest.approx(3 * h, abs=2e-6)
    assert latency.max_s == pytest.approx(10 * h, abs=2e-6), "a command at the period's end acts a period late"
