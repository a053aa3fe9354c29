"""Rig frames <-> numpy arrays: what each node puts on the bus and takes from it.

The DBC defines the layouts; this module only knows which signal of which message
holds which channel's quantity (``Force1`` is channel 1's force, ...), and the
schedule (from the DBC) of who sends what on which tick.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import can
import numpy as np
from numpy.typing import NDArray

from hil.params import N_CHANNELS
from hil.wire.codec import FrameCodec, MessageEncoder, RxResult
from hil.wire.schedule import Schedule, ScheduledMessage

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

CHANNELS = tuple(range(1, N_CHANNELS + 1))
CURRENT_SIGNALS = tuple(f"ValveCurrent{n}" for n in CHANNELS)
MODE_CMD_SIGNALS = tuple(f"ModeCmd{n}" for n in CHANNELS)
FORCE_SIGNALS = tuple(f"Force{n}" for n in CHANNELS)
FAILSAFE_SIGNALS = tuple(f"FailSafe{n}" for n in CHANNELS)
POSITION_SIGNALS = tuple(f"Position{n}" for n in CHANNELS)
PRESSURE_SIGNALS = tuple(f"LoadPressure{n}" for n in CHANNELS)
SPOOL_SIGNALS = tuple(f"SpoolPosition{n}" for n in CHANNELS)
MODE_SIGNALS = tuple(f"ChannelMode{n}" for n in CHANNELS)
CMD_TIMEOUT_SIGNALS = tuple(f"CmdTimeout{n}" for n in CHANNELS)
SUPPLY_LOW_SIGNALS = tuple(f"SupplyLow{n}" for n in CHANNELS)

MODE_ACTIVE, MODE_DAMPING, MODE_OFF = 0, 1, 2
"""Raw channel-mode values of the DBC's value table."""

NODE_INIT, NODE_RUN, NODE_DEGRADED, NODE_FAULT, NODE_STOPPING = 0, 1, 2, 3, 4


def _nan3() -> FloatArray:
    return np.full(N_CHANNELS, np.nan)


@dataclass
class Feedback:
    """What the controller received during one tick (SI; NaN = not received this tick)."""

    force_N: FloatArray = field(default_factory=_nan3)
    position_m: FloatArray = field(default_factory=_nan3)
    pressure_Pa: FloatArray = field(default_factory=_nan3)
    spool_m: FloatArray = field(default_factory=_nan3)
    rudder_angle_rad: float = math.nan
    rudder_rate_rad_s: float = math.nan
    force_time_s: float = math.nan
    """Receive time of this tick's FbForce frame [s] (bus clock; NaN: none)."""
    position_time_s: float = math.nan
    """Receive time of this tick's FbPosition frame [s]."""
    rudder_time_s: float = math.nan
    """Receive time of this tick's FbRudder frame [s]."""
    pressure_time_s: float = math.nan
    """Receive time of this tick's FbPressure frame [s]."""
    fail_safe: BoolArray = field(default_factory=lambda: np.zeros(N_CHANNELS, dtype=bool))
    mode: NDArray[np.int64] = field(default_factory=lambda: np.zeros(N_CHANNELS, dtype=np.int64))
    supply_low: BoolArray = field(default_factory=lambda: np.zeros(N_CHANNELS, dtype=bool))
    command_timeout: BoolArray = field(default_factory=lambda: np.zeros(N_CHANNELS, dtype=bool))
    actuator_heartbeat: dict[str, float] | None = None
    sim_ack_tick: int | None = None
    sim_ack_values: dict[str, float] | None = None

    def clear(self) -> None:
        """Start a new tick: samples become 'not received'; status bits are kept."""
        self.force_N.fill(np.nan)
        self.position_m.fill(np.nan)
        self.pressure_Pa.fill(np.nan)
        self.spool_m.fill(np.nan)
        self.rudder_angle_rad = math.nan
        self.rudder_rate_rad_s = math.nan
        self.force_time_s = self.position_time_s = self.rudder_time_s = self.pressure_time_s = math.nan
        self.actuator_heartbeat = None
        self.sim_ack_tick = None
        self.sim_ack_values = None

    def accept(self, result: RxResult) -> bool:
        """Store an accepted frame's values. Returns False for frames that carry no feedback."""
        values = result.values
        if values is None or not result.status.accepted:
            return False
        name = result.name
        if name == "FbForce":
            for i in range(N_CHANNELS):
                self.force_N[i] = values[FORCE_SIGNALS[i]]
                self.fail_safe[i] = values[FAILSAFE_SIGNALS[i]] >= 0.5
            self.force_time_s = result.timestamp_s
        elif name == "FbPosition":
            for i in range(N_CHANNELS):
                self.position_m[i] = values[POSITION_SIGNALS[i]]
            self.position_time_s = result.timestamp_s
        elif name == "FbRudder":
            self.rudder_angle_rad = values["RudderAngle"]
            self.rudder_rate_rad_s = values["RudderRate"]
            self.rudder_time_s = result.timestamp_s
        elif name == "FbPressure":
            for i in range(N_CHANNELS):
                self.pressure_Pa[i] = values[PRESSURE_SIGNALS[i]]
            self.pressure_time_s = result.timestamp_s
        elif name == "FbSpoolStatus":
            for i in range(N_CHANNELS):
                self.spool_m[i] = values[SPOOL_SIGNALS[i]]
                self.mode[i] = int(values[MODE_SIGNALS[i]])
                self.supply_low[i] = values[SUPPLY_LOW_SIGNALS[i]] >= 0.5
                self.command_timeout[i] = values[CMD_TIMEOUT_SIGNALS[i]] >= 0.5
        elif name == "HeartbeatAct":
            self.actuator_heartbeat = values
        elif name == "SimAck":
            self.sim_ack_tick = int(values["SimAckTick"])
            self.sim_ack_values = values
        else:
            return False
        return True


@dataclass
class Commands:
    """What the actuator electronics hold as the latest valid commands."""

    current_A: FloatArray = field(default_factory=lambda: np.zeros(N_CHANNELS))
    mode: NDArray[np.int64] = field(default_factory=lambda: np.full(N_CHANNELS, MODE_ACTIVE, dtype=np.int64))
    current_fresh: bool = False
    """A valid current command arrived since the last :meth:`take_fresh`."""
    sim_step_tick: int | None = None
    sim_values: dict[str, float] | None = None

    def accept(self, result: RxResult) -> bool:
        values = result.values
        if values is None or not result.status.accepted:
            return False
        if result.name == "CmdCurrent":
            for i in range(N_CHANNELS):
                self.current_A[i] = values[CURRENT_SIGNALS[i]]
            self.current_fresh = True
        elif result.name == "CmdMode":
            for i in range(N_CHANNELS):
                self.mode[i] = int(values[MODE_CMD_SIGNALS[i]])
        elif result.name == "SimStep":
            self.sim_step_tick = int(values["SimStepTick"])
            self.sim_values = values
        else:
            return False
        return True

    def take_fresh(self) -> bool:
        fresh, self.current_fresh = self.current_fresh, False
        return fresh


class NodeTx:
    """Builds one node's cyclic frames from the DBC schedule.

    Parameters
    ----------
    codec : FrameCodec
        The node's codec (its alive counters).
    sender : str
        DBC node name, ``"CTRL"`` or ``"ACT"``.
    control_period_s : float
        Loop period [s].
    """

    MAX_DUE_TABLE = 10_000
    """Longest schedule cycle (ticks) whose due lists are precomputed."""

    def __init__(self, codec: FrameCodec, sender: str, control_period_s: float) -> None:
        self.codec = codec
        self.schedule = Schedule(codec, control_period_s)
        self.entries = self.schedule.for_sender(sender)
        self._encoders: dict[tuple[str, bool, tuple[str, ...] | None], MessageEncoder] = {}
        self._due_entries: tuple[ScheduledMessage, ...] | None = None
        self._due_table: tuple[tuple[str, ...], ...] = ()

    def _build_due_table(self) -> None:
        entries = self._due_entries = self.entries
        cycle = math.lcm(*(e.period_ticks for e in entries))
        self._due_table = (
            tuple(tuple(e.name for e in entries if e.due(k)) for k in range(cycle))
            if cycle <= self.MAX_DUE_TABLE
            else ()
        )

    def due(self, tick: int) -> list[str]:
        """Names of the messages due on ``tick``, in schedule order."""
        if self._due_entries is not self.entries:
            self._build_due_table()  # first call, or entries replaced
        table = self._due_table
        if table:  # the schedule repeats every len(table) ticks
            return list(table[tick % len(table)])
        return [e.name for e in self.entries if e.due(tick)]

    def encoder(self, name: str, *, clip: bool = True, order: Sequence[str] | None = None) -> MessageEncoder:
        """The compiled encoder of ``name`` on this node's codec (made once, then cached).

        See :meth:`hil.wire.codec.FrameCodec.encoder`; values in the DBC's signal order
        unless ``order`` names them.
        """
        key = (name, clip, None if order is None else tuple(order))
        encoder = self._encoders.get(key)
        if encoder is None:
            encoder = self._encoders[key] = self.codec.encoder(name, clip=clip, order=order)
        return encoder

    def message(self, name: str, values: Mapping[str, float], *, clip: bool = True) -> can.Message:
        """Frame ``name`` from SI ``values`` by signal name (:meth:`FrameCodec.encode_message`'s bytes)."""
        encoder = self.encoder(name, clip=clip)
        if len(values) == len(encoder.names):
            try:
                ordered = [values[n] for n in encoder.names]
            except KeyError:
                pass
            else:
                return encoder.message(ordered)
        # a value missing or one too many: the codec raises its error naming the signals
        return self.codec.encode_message(name, values, clip=clip)


def drain(poll: Callable[[], can.Message | None], codec: FrameCodec, accept: Callable[[RxResult], bool],
          budget: int) -> int:
    """Decode and ``accept`` the frames waiting (``poll()``, e.g. a :class:`FrameIO`'s: None when none
    waits), at most ``budget`` of them.

    Returns how many were read: ``budget`` means it ran out (a flooded bus): a babbling node
    must not stall the loop; the frames left over wait for the next tick.
    """
    decode = codec.decode_message
    for read in range(budget):
        msg = poll()
        if msg is None:
            return read
        accept(decode(msg))
    return budget


def current_values(current_A: FloatArray) -> dict[str, float]:
    items = current_A.tolist() if isinstance(current_A, np.ndarray) else current_A  # one numpy call
    return {CURRENT_SIGNALS[i]: float(items[i]) for i in range(N_CHANNELS)}


def mode_values(modes: NDArray[np.int64] | list[int]) -> dict[str, float]:
    items = modes.tolist() if isinstance(modes, np.ndarray) else modes
    return {MODE_CMD_SIGNALS[i]: float(items[i]) for i in range(N_CHANNELS)}


def heartbeat_values(prefix: str, state: int, fault_code: int, codec: FrameCodec) -> dict[str, float]:
    """Heartbeat signals of node ``prefix`` (``"Ctrl"`` or ``"Act"``); counters wrap mod 1024."""
    from hil.wire.codec import RxStatus

    c = codec.counts
    return {
        f"{prefix}NodeState": float(state),
        f"{prefix}FaultCode": float(fault_code & 0xFF),
        f"{prefix}RejectedCrc": float(c[RxStatus.BAD_CRC] % 1024),
        f"{prefix}RejectedSequence": float((c[RxStatus.REPEATED] + c[RxStatus.WRONG_SEQUENCE]) % 1024),
        f"{prefix}RejectedLength": float(c[RxStatus.BAD_LENGTH] % 1024),
        f"{prefix}RejectedUnknownId": float((c[RxStatus.UNKNOWN_ID] + c[RxStatus.ID_TYPE_MISMATCH]) % 1024),
    }
