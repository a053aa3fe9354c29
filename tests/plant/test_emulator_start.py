"""The emulator's start: in fail-safe damping before the clock starts, and no mode change computed in a tick.

Each combination of channel modes the plant has not seen costs it a matrix exponential. Computed in
tick 0 (where the supervision first set damping) it took 21 ms on a loaded 2-core host: the first
command then missed its period and the realtime rig started the paper step tens of periods late.
"""

from __future__ import annotations

from pathlib import Path

from hil.wire.codec import FrameCodec
from plant_emulator.model import ChannelMode, _discretise_cached
from tests.plant.test_overrun_replay import (
    PERIOD,
    T0,
    _scripted_time,
    _shut_the_buses,
    command,
    make_node,
    rows,
    tick,
)

# The module's autouse fixtures: the node on the scripted clock, the scripted buses shut after each test.
__all__ = ["_scripted_time", "_shut_the_buses"]


def test_the_plant_is_damped_before_tick_0_and_no_tick_computes_a_mode_change(tmp_path: Path) -> None:
    _discretise_cached.cache_clear()  # every mode combination unseen, whatever ran before in this process
    node, bus, path = make_node(tmp_path, "start")
    assert node.plant.modes == (ChannelMode.DAMPING,) * 3, "in fail-safe damping before the clock starts"
    computed = _discretise_cached.cache_info().misses
    codec = FrameCodec()
    bus.receive(command(codec, 0.01), T0 + 0.3 * PERIOD)  # tick 0's command, arriving in period 0
    for k in range(3):
        tick(node, k)
    assert node.plant.modes == (ChannelMode.ACTIVE,) * 3, "valid commands: fail-safe left, channels active"
    assert [int(r["fail_safe1"]) for r in rows(path)] == [1, 0], "period 0 damped, period 1 active"
    assert _discretise_cached.cache_info().misses == computed, "a mode change was computed inside a tick"
