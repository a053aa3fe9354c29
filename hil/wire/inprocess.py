"""What the wire does to values, applied in process.

An offline simulation that uses :class:`WireImage` as its measurement and command
filters sees exactly the numbers a node decodes from the bus: each value quantised to
its signal's resolution and clipped to its DBC range, in the frame layout the nodes use
(classic, or the CAN FD layout of ``--fd``, whose ``FbForcePositionFd`` carries the piston
positions at a finer resolution than ``FbPosition``). Together with the schedule (which
``hil.sim`` applies) this is all the wire adds in lockstep mode, which the vcan0 tier
checks by comparing a two-process lockstep run with ``hil sim``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from hil.arrays import FloatArray
from hil.wire.codec import FrameCodec, SignalSpec
from hil.wire.schedule import layout_carrier


def _signals(codec: FrameCodec, fd: bool, prefix: str) -> tuple[SignalSpec, ...]:
    names = tuple(f"{prefix}{n}" for n in (1, 2, 3))
    return tuple(codec.spec(layout_carrier(codec, name, fd=fd)).signal(name) for name in names)


class WireImage:
    """Quantisation and clipping of the rig's signals, from the DBC, in one frame layout.

    Parameters
    ----------
    codec : FrameCodec, optional
        Source of the signal specs (default: the rig's DBC).
    fd : bool
        The CAN FD layout's signals (the nodes' ``--fd``) instead of the classic ones: each value is
        quantised as the message that carries it in that layout (:func:`hil.wire.schedule.layout_carrier`).
    """

    def __init__(self, codec: FrameCodec | None = None, *, fd: bool = False) -> None:
        codec = codec or FrameCodec()
        self.fd = fd
        self._force = _signals(codec, fd, "Force")
        self._position = _signals(codec, fd, "Position")
        self._pressure = _signals(codec, fd, "LoadPressure")
        self._spool = _signals(codec, fd, "SpoolPosition")
        self._current = _signals(codec, fd, "ValveCurrent")
        self._angle = codec.spec(layout_carrier(codec, "RudderAngle", fd=fd)).signal("RudderAngle")
        self._rate = codec.spec(layout_carrier(codec, "RudderRate", fd=fd)).signal("RudderRate")

    @property
    def position_resolution_m(self) -> float:
        """Resolution of the piston positions in this layout [m]."""
        return self._position[0].resolution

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
