"""Controller and emulator co-scheduled in one thread on the in-process bus.

Two realtime loops in two Python threads fight for the GIL (a spinning thread holds it
for a whole switch interval); on the in-process ``virtual`` bus both nodes therefore tick
from one fixed-rate clock: first the emulator (the last period closed with the commands
received in it, sensors sampled and sent), then at once the controller (feedback in, law,
command out). That order is the controller's phase: it ticks right after the feedback is sent,
so its command of tick k reaches the emulator a few hundred microseconds after t_k, and the
emulator applies it from the plant substep after that receive time (in period k, when it
closes the period at tick k+1): the command latency, measured per command, not one period.
Over SocketCAN the two nodes are separate processes and keep their own clocks; the controller
phases its deadlines ``feedback_phase_s`` after the actuators' feedback
(:class:`~hil.runtime.controller_node.ControllerConfig`).

Both nodes' tick bodies are the ones they run on their own clocks (:mod:`hil.rig.node`);
only the clock is shared. A ``gateway`` (the fault insertion unit's :class:`hil.fiu.gateway.TickGateway`,
the nodes then on two channels) is pumped with the tick after each node's tick: the frames keep
the latencies above.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from hil.rig.node import RealtimeClock, warm_up_kernels
from hil.runtime.controller_node import ControllerNode

if TYPE_CHECKING:  # the runtime does not import the plant: the caller passes the emulator in
    from plant_emulator.node import EmulatorNode


def run_together(
    controller: ControllerNode,
    emulator: EmulatorNode,
    *,
    spin_s: float = 200e-6,
    gateway: Callable[[int], None] | None = None,
) -> None:
    """Run both nodes' realtime ticks from one clock until the controller's run ends.

    On one clock a stall is the host's and both nodes share it: the controller skipped those ticks
    holding its command, so the emulator holds it too (no replay of the skipped periods, which would
    find no commands in them and go to fail-safe as actuators behind a stalled controller must).
    """
    clock = RealtimeClock(controller.config.control_period_s, spin_s=spin_s)
    warm_up_kernels()  # both nodes' kernels, before the clock starts: the first tick never compiles
    emulator.start_realtime(replay_overruns=False)
    controller.start_realtime()
    clock.begin()
    wait_next = clock.wait_next
    try:
        while not controller.stop_requested:
            tt = wait_next()
            if controller.reached_duration(tt.tick):
                controller.realtime_tick(tt)  # records the stop reason
                emulator.close_at(tt)  # the last period's commands act on the plant and it has its truth row
                break
            if not emulator.realtime_tick(tt):
                controller.summary.stop_reason = emulator.summary.stop_reason
                break
            if gateway is not None:
                gateway(tt.tick)  # feedback of tick k to the controller's tick k
            if not controller.realtime_tick(tt):
                break
            if gateway is not None:
                gateway(tt.tick)  # commands of tick k to the emulator's tick k+1
    finally:
        controller.end_ticks(clock)
        controller.finish()
        emulator.finish()
        emulator.summary.timing.overruns = clock.overruns
        # The run's skipped periods, as the controller counts them (none past the run's end).
        emulator.summary.timing.skipped_ticks = controller.summary.timing.skipped_ticks
