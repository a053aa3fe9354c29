"""The fault pipeline: every frame through every fault, in file order, and what leaves when.

:class:`FaultInjector` is the part of the gateway that decides; it neither reads nor writes a bus.
The gateway (:mod:`hil.fiu.gateway`) hands it each frame with the clock's tick and time
(:meth:`FaultInjector.receive`) and, on every step of its clock, takes the frames due
(:meth:`FaultInjector.advance`). Each fault's RNG is its own stream of the plan's seed
(``numpy.random.default_rng([seed, index])``), so adding a fault does not change the draws of
the others. Every action is recorded as an :class:`InjectedEvent` with its tick and time.
"""

from __future__ import annotations

import heapq
import itertools
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hil.fiu.faults import Action, BusFault, Frame, Log, Routed, Side, Wire

RELEASE_TOLERANCE_S = 1e-9
"""A frame due within this of the clock's time leaves now (tick x period and a delay sum in floating point)."""


@dataclass(frozen=True)
class InjectedEvent:
    """One thing a fault did to the traffic.

    Attributes
    ----------
    tick : int
        The gateway clock's tick (lockstep: the period being run; realtime: time // period).
    time_s : float
        The gateway clock's time [s].
    fault : int
        1-based index of the fault in its file (``fault[N]``).
    kind : str
        The fault's kind (``drop``, ``bit_flip``...).
    action : str
        What it did (``drop``, ``delay``, ``restart``, ``flood``...).
    frame_id : int or None
        Identifier of the frame acted on.
    message : str or None
        Its DBC name, when it has one.
    detail : dict
        Action-specific values (JSON-serialisable).
    """

    tick: int
    time_s: float
    fault: int
    kind: str
    action: str
    frame_id: int | None
    message: str | None
    detail: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "tick": self.tick,
            "time_s": self.time_s,
            "fault": self.fault,
            "kind": self.kind,
            "action": self.action,
            "id": None if self.frame_id is None else f"0x{self.frame_id:X}",
            "message": self.message,
            "detail": self.detail,
        }

    def text(self) -> str:
        """One line for a text log (Rerun ``TextLog``)."""
        what = self.message or ("" if self.frame_id is None else f"0x{self.frame_id:X}")
        detail = json.dumps(self.detail, separators=(",", ":")) if self.detail else ""
        return f"fiu fault[{self.fault}] {self.kind}: {self.action} {what} {detail}".rstrip()


class FaultInjector:
    """Applies a list of bus faults to the frames crossing the gateway.

    Parameters
    ----------
    faults : sequence of BusFault
        In the order they apply (a frame leaves fault 1 into fault 2...).
    seed : int
        Seed of the faults' random draws.
    wire : Wire, optional
        The DBC's messages (default: the rig's).
    """

    def __init__(self, faults: Sequence[BusFault], *, seed: int = 0, wire: Wire | None = None) -> None:
        self.wire = wire or Wire()
        self.faults = tuple(faults)
        self.seed = seed
        self._tick, self._time_s = 0, 0.0
        self._events: list[InjectedEvent] = []
        self.counts: dict[str, int] = {}
        """Actions done, by action name."""
        self.acted = [0] * len(self.faults)
        """Actions done, by fault (in plan order)."""
        self.received = dict.fromkeys(Side, 0)
        """Frames that came in from each side."""
        self.released = dict.fromkeys(Side, 0)
        """Frames that left towards each side (forwarded, duplicated, injected)."""
        self.actions: tuple[Action, ...] = tuple(
            fault.action(self.wire, np.random.default_rng([seed, index]), self._logger(index + 1, fault))
            for index, fault in enumerate(self.faults)
        )
        self._timed = tuple(i for i, a in enumerate(self.actions) if a.has_timer)
        self._stages_by_id: dict[int, tuple[int, ...]] = {}
        self._pending: list[tuple[float, int, Side, Frame]] = []
        self._order = itertools.count()

    def _logger(self, number: int, fault: BusFault) -> Log:
        by_id = self.wire.by_id

        def log(action: str, frame: Frame | None, detail: Any) -> None:
            self.counts[action] = self.counts.get(action, 0) + 1
            self.acted[number - 1] += 1
            frame_id = None if frame is None else frame.arbitration_id
            spec = None if frame_id is None else by_id.get(frame_id)
            self._events.append(
                InjectedEvent(
                    self._tick,
                    self._time_s,
                    number,
                    fault.kind,
                    action,
                    frame_id,
                    None if spec is None else spec.name,
                    dict(detail),
                )
            )

        return log

    def _stages(self, frame_id: int) -> tuple[int, ...]:
        """The actions (by index) that see frames of ``frame_id``: their targets', or every frame."""
        stages = self._stages_by_id.get(frame_id)
        if stages is None:
            stages = self._stages_by_id[frame_id] = tuple(
                i for i, a in enumerate(self.actions) if a.every_frame or frame_id in a.spec.targets
            )
        return stages

    def _through(self, items: list[Routed], first_stage: int, t_s: float) -> None:
        """Pass ``items`` through the actions from ``first_stage`` on, then queue what is left.

        An action sees only the frames it targets (every frame, for a starving flood), and none while
        it is idle: a frame no active fault targets costs a dictionary lookup.
        """
        for item in items:
            self._pipe(item, first_stage, t_s)

    def _pipe(self, item: Routed, first_stage: int, t_s: float) -> None:
        actions = self.actions
        for stage in self._stages(item.frame.arbitration_id):
            if stage < first_stage:
                continue
            action = actions[stage]
            if action.idle(t_s):
                continue
            out = action.on_frame(item, t_s)
            if len(out) == 1 and out[0] is item:
                continue  # passed unchanged
            for routed in out:  # changed, held, dropped or multiplied: each goes on from the next stage
                self._pipe(routed, stage + 1, t_s)
            return
        heapq.heappush(self._pending, (item.release_s, next(self._order), item.to, item.frame))

    def receive(self, source: Side, frame: Frame, tick: int, t_s: float) -> None:
        """A frame came in from ``source`` at the clock's ``tick`` / ``t_s``: it goes to the other side."""
        self._tick, self._time_s = tick, t_s
        self.received[source] += 1
        self._through([Routed(source.other, frame, t_s)], 0, t_s)

    def advance(self, tick: int, t_s: float) -> list[tuple[Side, Frame]]:
        """The clock is at ``tick`` / ``t_s``: the frames due now (in order), with the side each goes to."""
        self._tick, self._time_s = tick, t_s
        for stage in self._timed:
            made = self.actions[stage].on_time(t_s)
            if made:
                self._through(made, stage + 1, t_s)
        due: list[tuple[Side, Frame]] = []
        pending = self._pending
        while pending and pending[0][0] <= t_s + RELEASE_TOLERANCE_S:
            _, _, side, frame = heapq.heappop(pending)
            self.released[side] += 1
            due.append((side, frame))
        return due

    def next_due_s(self) -> float | None:
        """The earliest time something is due (a held frame, the next flood frame) [s]; None: nothing."""
        times = [t for t in (self.actions[i].next_due_s() for i in self._timed) if t is not None]
        if self._pending:
            times.append(self._pending[0][0])
        return min(times) if times else None

    @property
    def pending(self) -> int:
        """Frames held (delayed) and not released yet."""
        return len(self._pending)

    def idle_faults(self) -> list[str]:
        """The faults that have not acted on a single frame yet, as ``"#N kind on NAMES"`` (plan order).

        At the end of a run, a fault whose window passed with no frame of its targets on the bus (a
        classic message named on a bus running the CAN FD layout, a window after the run's end)."""
        by_id = self.wire.by_id
        idle = []
        for number, (fault, acted) in enumerate(zip(self.faults, self.acted, strict=True), start=1):
            if not acted:
                names = sorted(by_id[i].name if i in by_id else f"0x{i:X}" for i in fault.targets)
                idle.append(f"#{number} {fault.kind} on {', '.join(names) or 'every frame'}")
        return idle

    def take_events(self) -> list[InjectedEvent]:
        """The events recorded since the last call."""
        events, self._events = self._events, []
        return events
