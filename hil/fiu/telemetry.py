"""The gateway's own telemetry: what it forwarded and did, as cumulative counts on the rig's timelines.

One row per tick of the gateway's clock into a :class:`~hil.telemetry.buffer.TickBuffer` of
:func:`fiu_schema`; a :class:`~hil.telemetry.publisher.TelemetryPublisher` sends it, with the
events (``/events/fiu``), to Rerun. This module does not import Rerun.
"""

from __future__ import annotations

import numpy as np

from hil.fiu.faults import Side
from hil.fiu.injector import FaultInjector
from hil.telemetry.buffer import TickBuffer
from hil.telemetry.schema import Series, TelemetrySchema

SOURCE = "fiu"


def fiu_schema() -> TelemetrySchema:
    """Frames released towards each side, fault actions and frames held, all cumulative counts."""
    return TelemetrySchema(
        SOURCE,
        [
            Series("to_controller", "/bus/fiu/released", "", "to controller", "frames"),
            Series("to_emulator", "/bus/fiu/released", "", "to emulator", "frames"),
            Series("actions", "/bus/fiu/actions", "", "fault actions", "frames"),
            Series("held", "/bus/fiu/held", "", "held (delayed, reordered)", "frames"),
        ],
    )


class FiuTelemetry:
    """Pushes the injector's counts once per tick of the gateway's clock (a repeated tick is not pushed)."""

    def __init__(self, buffer: TickBuffer) -> None:
        self.buffer = buffer
        self._row = np.zeros(buffer.schema.n_fields)
        self._last_tick: int | None = None

    def __call__(self, tick: int, t_s: float, injector: FaultInjector) -> None:
        if tick == self._last_tick:
            return
        self._last_tick = tick
        row = self._row
        row[0] = injector.released[Side.CONTROLLER]
        row[1] = injector.released[Side.EMULATOR]
        row[2] = sum(injector.counts.values())
        row[3] = injector.pending
        self.buffer.push(tick, t_s, row)
