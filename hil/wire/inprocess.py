"""What the wire does to values, applied in process.

An offline simulation that uses :class:`WireImage` as its measurement and command
filters sees exactly the numbers a node decodes from the bus: each value quantised to
its signal's resolution and clipped to its DBC range. Together with the schedule (which
``hil.sim`` applies) this is all the wire adds in lockstep mode, which the vcan0 tier
checks by comparing a two-process lockstep run with ``hil sim``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.wire.codec import FrameCodec, SignalSpec

FloatArray = NDArray[np.float64]


def _signals(codec: FrameCodec, message: str, prefix: str) -> tuple[SignalSpec, ...]:
    return tuple(codec.spec(message).signal(f"{prefix}{n}") for n in (1, 2, 3))


class WireImage:
    """Quantisation and clipping of the rig's signals, from the DBC."""

    def __init__(self, codec: FrameCodec | None = None) -> None:
        codec = codec or FrameCodec()
        self._force = _signals(codec, "FbForce", "Force")
        self._position = _signals(codec, "FbPosition", "Position")
        self._pressure = _signals(codec, "FbPressure", "LoadPressure")
        self._spool = _signals(codec, "FbSpoolStatus", "SpoolPosition")
        self._current = _signals(codec, "CmdCurrent", "ValveCurrent")
        self._angle = codec.spec("FbRudder").signal("RudderAngle")
        self._rate = codec.spec("FbRudder").signal("RudderRate")

    @staticmethod
    def _q(signals: tuple[SignalSpec, ...], values: FloatArray) -> FloatArray:
        return np.array([s.quantize(float(v)) for s, v in zip(signals, values, strict=True)])

    def measurement(self, m: Any, tick: int = 0) -> Any:
        """A copy of measurement ``m`` as the controller decodes it."""
        return dataclasses.replace(
            m,
            force_N=self._q(self._force, m.force_N),
            position_m=self._q(self._position, m.position_m),
            pressure_Pa=self._q(self._pressure, m.pressure_Pa),
            spool_m=self._q(self._spool, m.spool_m),
            rudder_angle_rad=self._angle.quantize(float(m.rudder_angle_rad)),
            rudder_rate_rad_s=self._rate.quantize(float(m.rudder_rate_rad_s)),
        )

    def command(self, current_A: FloatArray, tick: int = 0) -> FloatArray:
        """The currents as the actuators decode them."""
        return self._q(self._current, current_A)
