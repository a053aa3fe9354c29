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
from hil.wire.codec import FrameCodec, MessageEncoder, RxStatus
from hil.wire.kernels import RX_STATUSES, SKIPPED, FrameKernel, KernelReceiver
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
"""Raw channel-mode values: the DBC's value table of ``ModeCmd<n>`` / ``ChannelMode<n>``, entry by entry
(``MODE_<NAME>`` is the entry ``<Name>``; ``tests/wire/test_value_tables.py`` holds them to the DBC)."""

NODE_INIT, NODE_RUN, NODE_DEGRADED, NODE_FAULT, NODE_STOPPING = 0, 1, 2, 3, 4


FEEDBACK_ORDER: dict[str, tuple[str, ...]] = {
    "FbForce": FORCE_SIGNALS + FAILSAFE_SIGNALS,
    "FbPosition": POSITION_SIGNALS,
    "FbRudder": ("RudderAngle", "RudderRate"),
    "FbPressure": PRESSURE_SIGNALS,
    "FbSpoolStatus": SPOOL_SIGNALS + MODE_SIGNALS + CMD_TIMEOUT_SIGNALS + SUPPLY_LOW_SIGNALS,
}
"""The order of each feedback frame's values as the emulator packs them and the controller reads them."""

COMMAND_ORDER: dict[str, tuple[str, ...]] = {"CmdCurrent": CURRENT_SIGNALS, "CmdMode": MODE_CMD_SIGNALS}
"""The order of each command frame's values, likewise."""

RxFrame = tuple[str, FloatArray, tuple[str, ...]]
"""An accepted frame: message name, its SI values (in :data:`FEEDBACK_ORDER` / :data:`COMMAND_ORDER`, else the
DBC's order; a buffer the next frame of the same identifier overwrites) and the signal of each value."""


class RxPath:
    """A node's receive path: every frame classified (E2E, length, identifier) by the compiled kernels
    (:class:`~hil.wire.kernels.KernelReceiver`, held bit for bit to :meth:`FrameCodec.decode` by the wire's
    tests) and counted in the codec's :attr:`~hil.wire.codec.FrameCodec.counts`, the node's one set of counts.

    The codec's own receive counters are not used: a node reads every frame through this path.
    """

    __slots__ = ("_counts", "_frames", "_receive", "receiver")

    def __init__(self, codec: FrameCodec) -> None:
        self.receiver = KernelReceiver(codec, orders={**FEEDBACK_ORDER, **COMMAND_ORDER})
        self._receive = self.receiver.receive_message
        self._counts = codec.counts
        if tuple(self._counts) != RX_STATUSES:
            raise ValueError("the codec's counts are not in the kernels' status order")
        self._frames: dict[int, RxFrame] = {
            frame_id: (kernel.spec.name, self.receiver.values[frame_id], kernel.names)
            for frame_id, kernel in self.receiver.by_id.items()
        }

    def take(self, msg: can.Message) -> RxFrame | None:
        """Classify and count ``msg``; its name and values when accepted (ok or skipped), else None. Never raises."""
        code = self._receive(msg)
        self._counts[RX_STATUSES[code]] += 1
        if code > SKIPPED:  # RX_STATUSES: OK, SKIPPED, then the rejections
            return None
        return self._frames[msg.arbitration_id]

    def reset_receiver(self) -> None:
        """Forget every alive counter: the next frame of each message is 'initial' (E2E)."""
        self.receiver.reset_receiver()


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

    def accept(self, frame: RxFrame, timestamp_s: float) -> bool:
        """Store an accepted frame's values (from :meth:`RxPath.take`; ``timestamp_s``: its receive time).

        Returns False for frames that carry no feedback.
        """
        name, values, names = frame
        if name == "FbForce":  # values in FEEDBACK_ORDER: forces, then fail-safe flags
            self.force_N[:] = values[:N_CHANNELS]
            np.greater_equal(values[N_CHANNELS:], 0.5, out=self.fail_safe)
            self.force_time_s = timestamp_s
        elif name == "FbPosition":
            self.position_m[:] = values
            self.position_time_s = timestamp_s
        elif name == "FbRudder":
            self.rudder_angle_rad, self.rudder_rate_rad_s = values.tolist()
            self.rudder_time_s = timestamp_s
        elif name == "FbPressure":
            self.pressure_Pa[:] = values
            self.pressure_time_s = timestamp_s
        elif name == "FbSpoolStatus":  # spools, modes, command timeouts, supply low
            n = N_CHANNELS
            self.spool_m[:] = values[:n]
            self.mode[:] = values[n : 2 * n]
            np.greater_equal(values[2 * n : 3 * n], 0.5, out=self.command_timeout)
            np.greater_equal(values[3 * n :], 0.5, out=self.supply_low)
        elif name == "HeartbeatAct":
            self.actuator_heartbeat = dict(zip(names, values.tolist(), strict=True))
        elif name == "SimAck":
            self.sim_ack_values = dict(zip(names, values.tolist(), strict=True))
            self.sim_ack_tick = int(self.sim_ack_values["SimAckTick"])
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

    def accept(self, frame: RxFrame, timestamp_s: float) -> bool:
        """Store an accepted command frame (from :meth:`RxPath.take`). False for other frames."""
        name, values, names = frame
        if name == "CmdCurrent":  # values in COMMAND_ORDER
            self.current_A[:] = values
            self.current_fresh = True
        elif name == "CmdMode":
            self.mode[:] = values
        elif name == "SimStep":
            self.sim_values = dict(zip(names, values.tolist(), strict=True))
            self.sim_step_tick = int(self.sim_values["SimStepTick"])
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
        self._kernels: dict[str, FrameKernel] = {}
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

    def kernel(self, name: str) -> FrameKernel:
        """The compiled transmit path of ``name`` (values in :data:`FEEDBACK_ORDER` / :data:`COMMAND_ORDER`,
        else the DBC's order; clipped to the signals' ranges). It keeps the message's alive counter: a message
        sent through it must never be sent through :meth:`message` too."""
        kernel = self._kernels.get(name)
        if kernel is None:
            order = FEEDBACK_ORDER.get(name) or COMMAND_ORDER.get(name)
            kernel = self._kernels[name] = FrameKernel(self.codec, name, order=order)
        return kernel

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


def drain(
    poll: Callable[[], can.Message | None], rx: RxPath, accept: Callable[[RxFrame, float], bool], budget: int
) -> int:
    """Classify, count and ``accept`` the frames waiting (``poll()``, e.g. a :class:`FrameIO`'s: None when
    none waits), at most ``budget`` of them; ``accept(frame, receive_time_s)`` gets the accepted ones.

    Returns how many were read: ``budget`` means it ran out (a flooded bus): a babbling node
    must not stall the loop; the frames left over wait for the next tick.
    """
    take = rx.take
    for read in range(budget):
        msg = poll()
        if msg is None:
            return read
        frame = take(msg)
        if frame is not None:
            accept(frame, msg.timestamp)
    return budget


def kernel_message(kernel: FrameKernel, values: FloatArray) -> can.Message:
    """The frame of ``values`` (SI, in the kernel's order) packed by ``kernel``, in a python-can Message."""
    spec = kernel.spec
    return can.Message(arbitration_id=spec.frame_id, is_extended_id=spec.is_extended_id, data=kernel.frame(values))


def current_values(current_A: FloatArray) -> dict[str, float]:
    items = current_A.tolist() if isinstance(current_A, np.ndarray) else current_A  # one numpy call
    return {CURRENT_SIGNALS[i]: float(items[i]) for i in range(N_CHANNELS)}


def mode_values(modes: NDArray[np.int64] | list[int]) -> dict[str, float]:
    items = modes.tolist() if isinstance(modes, np.ndarray) else modes
    return {MODE_CMD_SIGNALS[i]: float(items[i]) for i in range(N_CHANNELS)}


def heartbeat_values(prefix: str, state: int, fault_code: int, codec: FrameCodec) -> dict[str, float]:
    """Heartbeat signals of node ``prefix`` (``"Ctrl"`` or ``"Act"``); counters wrap mod 1024."""

    c = codec.counts
    return {
        f"{prefix}NodeState": float(state),
        f"{prefix}FaultCode": float(fault_code & 0xFF),
        f"{prefix}RejectedCrc": float(c[RxStatus.BAD_CRC] % 1024),
        f"{prefix}RejectedSequence": float((c[RxStatus.REPEATED] + c[RxStatus.WRONG_SEQUENCE]) % 1024),
        f"{prefix}RejectedLength": float(c[RxStatus.BAD_LENGTH] % 1024),
        f"{prefix}RejectedUnknownId": float((c[RxStatus.UNKNOWN_ID] + c[RxStatus.ID_TYPE_MISMATCH]) % 1024),
    }
