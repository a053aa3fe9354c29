"""Rig frames <-> numpy arrays: what each node puts on the bus and takes from it.

The DBC defines the layouts; this module only knows which signal of which message
holds which channel's quantity (``Force1`` is channel 1's force, ...), and the
schedule (from the DBC) of who sends what on which tick.
"""

from __future__ import annotations

import math
import struct
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np
from numpy.typing import NDArray

from hil import jit
from hil.arrays import BoolArray, FloatArray
from hil.params import N_CHANNELS
from hil.wire.codec import FrameCodec, MessageEncoder, RxStatus
from hil.wire.kernels import (
    BAD_LENGTH,
    ID_TYPE_MISMATCH,
    MAX_LENGTH,
    NOT_DATA,
    PACK_OK,
    RX_STATUSES,
    S_RX_COUNTER,
    S_RX_LOST,
    SKIPPED,
    STATE_SIZE,
    UNKNOWN_ID,
    FrameKernel,
    KernelReceiver,
    pack_frame,
    unpack_frame,
)
from hil.wire.schedule import Schedule, ScheduledMessage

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
    "FbForcePositionFd": FORCE_SIGNALS + FAILSAFE_SIGNALS + POSITION_SIGNALS,
}
"""The order of each feedback frame's values as the emulator packs them and the controller reads them
(``FbForcePositionFd``, the CAN FD layout's: ``FbForce``'s values, then ``FbPosition``'s)."""

COMMAND_ORDER: dict[str, tuple[str, ...]] = {
    "CmdCurrent": CURRENT_SIGNALS,
    "CmdMode": MODE_CMD_SIGNALS,
    "CmdCurrentFd": CURRENT_SIGNALS,
}
"""The order of each command frame's values, likewise."""

CURRENT_COMMAND = {False: "CmdCurrent", True: "CmdCurrentFd"}
"""The valve-current command message of each frame layout (False: classic, True: CAN FD)."""
CURRENT_COMMANDS = frozenset(CURRENT_COMMAND.values())
"""Every message that carries the valve-current commands (a node accepts either layout's)."""

RxFrame = tuple[str, FloatArray, tuple[str, ...]]
"""An accepted frame: message name, its SI values (in :data:`FEEDBACK_ORDER` / :data:`COMMAND_ORDER`, else the
DBC's order; a buffer the next frame of the same identifier overwrites) and the signal of each value."""


FB_ANGLE, FB_RATE, FB_FORCE_TIME, FB_POSITION_TIME, FB_RUDDER_TIME, FB_PRESSURE_TIME = range(6)
"""Entries of :attr:`Feedback.scalars`."""
N_FB_SCALARS = 6


_RxEntry = tuple[NDArray[np.int64], FloatArray, NDArray[np.int64], FloatArray, bool, RxFrame]
"""One identifier's receive data in :class:`RxPath`: layouts, state, value buffer, extended, its frame."""

# Where a feedback frame's values go in a Feedback, for the compiled receive (receive_frames).
TO_NOWHERE, TO_SAMPLE, TO_STATUS, TO_SCALAR = -1, 0, 1, 2
"""A value's destination: none, ``Feedback.samples`` (flat index), ``Feedback.status`` (flat index, value >= 0.5),
``Feedback.scalars``."""
_SAMPLE_ROWS = {"Force": 0, "Position": 1, "LoadPressure": 2, "SpoolPosition": 3}
_STATUS_ROWS = {"FailSafe": 0, "SupplyLow": 1, "CmdTimeout": 2}
FEEDBACK_TIMES: dict[str, tuple[int, ...]] = {
    "FbForce": (FB_FORCE_TIME,),
    "FbPosition": (FB_POSITION_TIME,),
    "FbRudder": (FB_RUDDER_TIME,),
    "FbPressure": (FB_PRESSURE_TIME,),
    "FbForcePositionFd": (FB_FORCE_TIME, FB_POSITION_TIME),
}
"""The feedback frames received by the compiled path, and the receive-time entries of ``Feedback.scalars`` each
sets; the others (heartbeats, SimAck) go through :meth:`Feedback.accept`, and so does FbSpoolStatus, whose
spools and flags :func:`receive_frames` also stores (the health monitor reads them in the same compiled call;
its channel modes only Python reads)."""
ROUTED_AND_ACCEPTED = frozenset({"FbSpoolStatus"})
"""Feedback frames :func:`receive_frames` stores in part (routes) and lists for :meth:`Feedback.accept` too."""


def _route(signal: str) -> tuple[int, int]:
    """``(TO_*, index)`` of a feedback signal's value in a :class:`Feedback`."""
    if signal == "RudderAngle":
        return TO_SCALAR, FB_ANGLE
    if signal == "RudderRate":
        return TO_SCALAR, FB_RATE
    stem, channel = signal.rstrip("0123456789"), signal[len(signal.rstrip("0123456789")) :]
    if stem in _SAMPLE_ROWS:
        return TO_SAMPLE, _SAMPLE_ROWS[stem] * N_CHANNELS + int(channel) - 1
    if stem in _STATUS_ROWS:
        return TO_STATUS, _STATUS_ROWS[stem] * N_CHANNELS + int(channel) - 1
    return TO_NOWHERE, 0


# One message's receive data as two flat arrays (one array a compiled call receives costs a type check).
M_N, M_TIME_A, M_TIME_B, M_ACCEPT, M_ROUTE = STATE_SIZE, STATE_SIZE + 1, STATE_SIZE + 2, STATE_SIZE + 3, STATE_SIZE + 4
"""``msg_ints``: the kernel state (``S_*``), the number of values, two receive-time entries (-1: none), whether an
accepted frame goes to :meth:`Feedback.accept` in Python (1: not a frame the compiled receive stores), then a
``(TO_*, index)`` pair per value. The message's layouts and values are rows of the receive path's
``rx_int_layouts``, ``rx_float_layouts`` and ``rx_values`` (from the row's :data:`R_SIGNAL0`)."""

# The receive table (RxPath.rx_ints): a header, a row per identifier, then each message's msg_ints.
T_N_MESSAGES = 0
T_ROWS = 1
R_FRAME_ID, R_EXTENDED, R_INTS, R_SIGNAL0 = range(4)
"""Columns of a table row: the identifier, extended (0/1), where the message's ``msg_ints`` start in the table and
the row of its first signal in the layout and value arrays (one row a signal, the messages one after another)."""
R_WIDTH = 4

# The frames of a tick, one record each (RxPath.records, filled by RxPath.collect): a python-can Message's fields.
RECORD_SIZE = 96
"""Bytes a record: identifier, payload length (int64), extended, error, remote (one byte each, then 5 spare),
receive time [s] (float64), then the payload (up to :data:`~hil.wire.kernels.MAX_LENGTH` bytes)."""
REC_FRAME_ID, REC_LENGTH, REC_FLAGS, REC_TIMESTAMP = 0, 1, 2, 3
"""Entries of a record as int64 / float64 words."""
REC_DATA = 32
"""Byte offset of the payload in a record."""
RECORD = struct.Struct(f"<qq???5xd{MAX_LENGTH}s")
"""A record's packing: ``RECORD.pack_into(records, r * RECORD_SIZE, frame_id, length, extended, error, remote,
timestamp_s, data)`` (a longer payload is cut to MAX_LENGTH bytes; its length says it is too long)."""

_TIMESTAMP = struct.Struct("<d")

# rx_out (RxPath.rx_out): what one receive_frames call leaves for Python.
O_ACCEPT = len(RX_STATUSES)
"""``rx_out[:O_ACCEPT]``: frames classified by status code since the counts were last taken; from ``O_ACCEPT``,
``(message row, record)`` pairs of the accepted frames Python hands to :meth:`Feedback.accept`."""


@jit.kernel
def _store_feedback(
    msg_ints: Any,
    int_layout: Any,
    float_layout: Any,
    values: Any,
    data: Any,
    timestamp_s: float,
    samples: Any,
    status: Any,
    scalars: Any,
) -> int:
    """:func:`~hil.wire.kernels.unpack_frame` of one frame, and for an accepted one its routed values stored in
    the Feedback's arrays as :meth:`Feedback.accept` stores them; returns the status code."""
    code: int = unpack_frame(int_layout, float_layout, msg_ints[:STATE_SIZE], data, values)
    if code < 0 or code > SKIPPED:
        return code
    for i in range(msg_ints[M_N]):
        to, index = msg_ints[M_ROUTE + 2 * i], msg_ints[M_ROUTE + 2 * i + 1]
        if to == TO_SAMPLE:
            samples[index // N_CHANNELS, index % N_CHANNELS] = values[i]
        elif to == TO_STATUS:
            status[index // N_CHANNELS, index % N_CHANNELS] = values[i] >= 0.5
        elif to == TO_SCALAR:
            scalars[index] = values[i]
    if msg_ints[M_TIME_A] >= 0:
        scalars[msg_ints[M_TIME_A]] = timestamp_s
    if msg_ints[M_TIME_B] >= 0:
        scalars[msg_ints[M_TIME_B]] = timestamp_s
    return code


@jit.kernel
def receive_frames(
    records: Any,
    n_frames: int,
    rx_ints: Any,
    rx_int_layouts: Any,
    rx_float_layouts: Any,
    rx_values: Any,
    rx_out: Any,
    samples: Any,
    status: Any,
    scalars: Any,
) -> tuple[int, int]:
    """Classify the first ``n_frames`` records as :meth:`RxPath._classify` does (not data, unknown identifier,
    standard/extended mismatch, then :func:`~hil.wire.kernels.unpack_frame`), count them by status code in
    ``rx_out[:O_ACCEPT]`` (this call's counts: zeroed first), and store each accepted feedback frame in the
    :class:`Feedback` arrays as :meth:`Feedback.accept` stores it.

    The accepted frames of the other messages (spool status, heartbeats, ``SimAck``, commands) are listed in
    ``rx_out`` from ``O_ACCEPT`` as ``(message row, record)`` pairs, in order, for :meth:`Feedback.accept`.
    Returns (frames accepted (ok or skipped), pairs listed).
    """
    words = records.view(np.int64)
    times = records.view(np.float64)
    n_messages = rx_ints[T_N_MESSAGES]
    rx_out[:O_ACCEPT] = 0
    listed = 0
    accepted = 0
    for r in range(n_frames):
        word = r * (RECORD_SIZE // 8)
        byte = r * RECORD_SIZE
        frame_id = words[word + REC_FRAME_ID]
        length = words[word + REC_LENGTH]
        flags = byte + 8 * REC_FLAGS
        row = -1
        for m in range(n_messages):
            if rx_ints[T_ROWS + R_WIDTH * m + R_FRAME_ID] == frame_id:
                row = m
                break
        if records[flags + 1] != 0 or records[flags + 2] != 0:  # error or remote frame
            code = NOT_DATA
        elif row < 0:
            code = UNKNOWN_ID
        elif rx_ints[T_ROWS + R_WIDTH * row + R_EXTENDED] != records[flags]:
            code = ID_TYPE_MISMATCH
        else:
            start = rx_ints[T_ROWS + R_WIDTH * row + R_INTS]
            first = rx_ints[T_ROWS + R_WIDTH * row + R_SIGNAL0]
            n = rx_ints[start + M_N]
            msg_ints = rx_ints[start : start + M_ROUTE + 2 * n]
            if length > MAX_LENGTH:  # cut in the record: longer than any message, as unpack_frame would say
                msg_ints[S_RX_COUNTER] = -1
                msg_ints[S_RX_LOST] = 0
                code = BAD_LENGTH
            else:
                code = _store_feedback(
                    msg_ints,
                    rx_int_layouts[first : first + n],
                    rx_float_layouts[first : first + n],
                    rx_values[first : first + n],
                    records[byte + REC_DATA : byte + REC_DATA + length],
                    times[word + REC_TIMESTAMP],
                    samples,
                    status,
                    scalars,
                )
            if code <= SKIPPED:
                accepted += 1
                if msg_ints[M_ACCEPT] != 0:
                    rx_out[O_ACCEPT + 2 * listed] = row
                    rx_out[O_ACCEPT + 2 * listed + 1] = r
                    listed += 1
        rx_out[code] += 1
    return accepted, listed


RxTables = tuple[NDArray[np.int64], NDArray[np.int64], FloatArray, FloatArray]
"""``(rx_ints, rx_int_layouts, rx_float_layouts, rx_values)`` of a receive path (:func:`_receive_table`)."""


def _receive_table(
    receiver: KernelReceiver,
    routed: Mapping[int, tuple[tuple[int, ...], list[tuple[int, int]]] | None],
    also_accepted: frozenset[str] = frozenset(),
) -> tuple[RxTables, dict[int, int]]:
    """Every message of ``receiver`` in one receive table (see :data:`T_ROWS`, :data:`M_ROUTE`) and the layout
    and value arrays, one row a signal; each :class:`FrameKernel`'s layouts and state and the receiver's value
    buffer then views of them (so every path sees the same counters and values). ``routed``: per identifier,
    the receive times and routes of a feedback frame the compiled receive stores, or None (its accepted frames
    go to :meth:`Feedback.accept`, as do those of the messages named in ``also_accepted``).
    Returns the tables and the row of each identifier."""
    kernels = list(receiver.by_id.items())
    sizes = [M_ROUTE + 2 * len(kernel.names) for _, kernel in kernels]
    n_signals = sum(len(kernel.names) for _, kernel in kernels)
    rx_ints = np.zeros(T_ROWS + R_WIDTH * len(kernels) + sum(sizes), dtype=np.int64)
    int_layouts = np.zeros((n_signals, 7), dtype=np.int64)
    float_layouts = np.zeros((n_signals, 6))
    values = np.full(n_signals, np.nan)
    rx_ints[T_N_MESSAGES] = len(kernels)
    start, first = T_ROWS + R_WIDTH * len(kernels), 0
    rows: dict[int, int] = {}
    for row, ((frame_id, kernel), size) in enumerate(zip(kernels, sizes, strict=True)):
        n = len(kernel.names)
        rx_ints[T_ROWS + R_WIDTH * row : T_ROWS + R_WIDTH * (row + 1)] = (
            frame_id,
            int(kernel.spec.is_extended_id),
            start,
            first,
        )
        msg_ints = rx_ints[start : start + size]
        msg_ints[:STATE_SIZE] = kernel.state
        msg_ints[M_N] = n
        route = routed.get(frame_id)
        times, routes = route if route is not None else ((), [(TO_NOWHERE, 0)] * n)
        msg_ints[M_TIME_A] = times[0] if times else -1
        msg_ints[M_TIME_B] = times[1] if len(times) > 1 else -1
        msg_ints[M_ACCEPT] = route is None or kernel.spec.name in also_accepted
        msg_ints[M_ROUTE : M_ROUTE + 2 * n] = np.array(routes, dtype=np.int64).reshape(-1)
        signals = slice(first, first + n)
        int_layouts[signals] = kernel.int_layout
        float_layouts[signals] = kernel.float_layout
        values[signals] = receiver.values[frame_id]
        kernel.state = msg_ints[:STATE_SIZE]
        kernel.int_layout = int_layouts[signals]
        kernel.float_layout = float_layouts[signals]
        receiver.values[frame_id] = values[signals]
        rows[frame_id] = row
        start, first = start + size, first + n
    return (rx_ints, int_layouts, float_layouts, values), rows


class RxPath:
    """A node's receive path: every frame classified (E2E, length, identifier) by the compiled kernels
    (:func:`~hil.wire.kernels.unpack_frame` per message, with the identifier checks of
    :class:`~hil.wire.kernels.KernelReceiver`, held bit for bit to :meth:`FrameCodec.decode` by the wire's
    tests) and counted in the codec's :attr:`~hil.wire.codec.FrameCodec.counts`, the node's one set of counts.

    The codec's own receive counters are not used: a node reads every frame through this path. Nor are the
    receiver's ``counts``: this path counts in the codec's only.
    """

    __slots__ = (
        "_by_id",
        "_counts",
        "_frame_rows",
        "_frames",
        "_pending",
        "_record_view",
        "_watched",
        "collected",
        "receiver",
        "records",
        "rx_ints",
        "rx_out",
        "rx_tables",
    )

    def __init__(self, codec: FrameCodec, capacity: int = 64) -> None:
        self.receiver = KernelReceiver(codec, orders={**FEEDBACK_ORDER, **COMMAND_ORDER})
        self._counts = codec.counts
        if tuple(self._counts) != RX_STATUSES:
            raise ValueError("the codec's counts are not in the kernels' status order")
        # A subclass that watches each frame (take, _classify or drain overridden) gets them all through its
        # own path: drain_feedback then is its drain.
        kind = type(self)
        self._watched = (
            kind.take is not RxPath.take or kind._classify is not RxPath._classify or kind.drain is not RxPath.drain
        )
        # Every message in one receive table (receive_frames); the feedback frames it stores have routes.
        routed: dict[int, tuple[tuple[int, ...], list[tuple[int, int]]] | None] = {}
        for frame_id, kernel in self.receiver.by_id.items():
            name = kernel.spec.name
            times = FEEDBACK_TIMES.get(name, () if name in ROUTED_AND_ACCEPTED else None)
            routed[frame_id] = None if times is None else (times, [_route(signal) for signal in kernel.names])
        self.rx_tables, rows = _receive_table(self.receiver, routed, ROUTED_AND_ACCEPTED)
        """``(rx_ints, rx_int_layouts, rx_float_layouts, rx_values)``: every message's counters, routes, layouts
        and values (:data:`T_ROWS`), for :func:`receive_frames`."""
        self.rx_ints = self.rx_tables[0]
        self._frames: dict[int, RxFrame] = {
            frame_id: (kernel.spec.name, self.receiver.values[frame_id], kernel.names)
            for frame_id, kernel in self.receiver.by_id.items()
        }
        self._frame_rows: list[RxFrame] = [self._frames[frame_id] for frame_id in rows]  # by table row
        # Per identifier, what one frame's classification needs, in one lookup (a tick reads a few frames,
        # and each attribute or call level between the frame and the kernel costs about 0.1-0.3 us).
        self._by_id: dict[int, _RxEntry] = {
            frame_id: (
                kernel.int_layout,
                kernel.float_layout,
                kernel.state,
                self.receiver.values[frame_id],
                kernel.spec.is_extended_id,
                self._frames[frame_id],
            )
            for frame_id, kernel in self.receiver.by_id.items()
        }
        self._pending = [0] * len(RX_STATUSES)  # drain's counts, added to the codec's once per call
        self.records = np.zeros(0, dtype=np.uint8)
        """The frames of a tick, one :data:`RECORD_SIZE`-byte record each (:meth:`collect`)."""
        self._record_view = self.records.data
        self.rx_out = np.zeros(0, dtype=np.int64)
        """What :func:`receive_frames` leaves for Python (:data:`O_ACCEPT`)."""
        self.collected = 0
        """Frames the last :meth:`collect` read."""
        self.reserve(capacity)

    def reserve(self, capacity: int) -> None:
        """Room for ``capacity`` frames a call in :attr:`records` and :attr:`rx_out` (new buffers if larger)."""
        if capacity * RECORD_SIZE <= len(self.records):
            return
        self.records = np.zeros(capacity * RECORD_SIZE, dtype=np.uint8)
        self._record_view = self.records.data
        self.rx_out = np.zeros(O_ACCEPT + 2 * capacity, dtype=np.int64)

    def collect(
        self, poll: Callable[[], can.Message | None], budget: int, queue: deque[can.Message] | None = None
    ) -> int:
        """Read the frames waiting (``poll()``, None when none waits; or, given, straight from ``queue``, an
        in-process bus's: :class:`~hil.wire.loopback.LoopbackIO`), at most ``budget``, into :attr:`records`
        (one :data:`RECORD` each, nothing classified yet); returns how many (also in :attr:`collected`, set
        when ``poll`` raises too)."""
        if budget * RECORD_SIZE > len(self.records):
            self.reserve(budget)
        pack, view = RECORD.pack_into, self._record_view
        n = 0
        try:
            while n < budget:
                if queue is not None:
                    if not queue:
                        break
                    msg = queue.popleft()
                else:
                    polled = poll()
                    if polled is None:
                        break
                    msg = polled
                try:
                    pack(
                        view,
                        n * RECORD_SIZE,
                        msg.arbitration_id,
                        len(msg.data),
                        msg.is_extended_id,
                        msg.is_error_frame,
                        msg.is_remote_frame,
                        msg.timestamp,
                        msg.data,
                    )
                except (struct.error, TypeError):  # a payload that is not bytes (a memoryview, a list), no stamp
                    self._pack_odd(n, msg)
                n += 1
        finally:
            self.collected = n
        return n

    def _pack_odd(self, n: int, msg: can.Message) -> None:
        """Record ``n`` of a Message whose fields are not the types python-can's buses give (converted)."""
        data = bytes(msg.data or b"")
        stamp = msg.timestamp
        RECORD.pack_into(
            self._record_view,
            n * RECORD_SIZE,
            int(msg.arbitration_id),
            len(data),
            bool(msg.is_extended_id),
            bool(msg.is_error_frame),
            bool(msg.is_remote_frame),
            math.nan if stamp is None else float(stamp),
            data,
        )

    def accept_listed(self, listed: int, accept: Callable[[RxFrame, float], bool]) -> None:
        """Hand the frames :func:`receive_frames` listed (``listed`` of them) to ``accept``, in order."""
        pairs = self.rx_out[O_ACCEPT : O_ACCEPT + 2 * listed].tolist()
        frames, view, unpack = self._frame_rows, self._record_view, _TIMESTAMP.unpack_from
        for k in range(0, 2 * listed, 2):
            (timestamp_s,) = unpack(view, pairs[k + 1] * RECORD_SIZE + 8 * REC_TIMESTAMP)
            accept(frames[pairs[k]], timestamp_s)

    def take_counts(self) -> None:
        """Add the counts of the last :func:`receive_frames` call (in :attr:`rx_out`) to the codec's."""
        counts = self._counts
        for code, n in enumerate(self.rx_out[:O_ACCEPT].tolist()):
            if n:
                counts[RX_STATUSES[code]] += n

    def _classify(self, msg: can.Message) -> tuple[int, RxFrame | None]:
        """Status code of ``msg`` (``RX_STATUSES[code]``) and, when accepted, its frame; nothing counted."""
        entry = self._by_id.get(msg.arbitration_id)
        if msg.is_error_frame or msg.is_remote_frame:
            return NOT_DATA, None
        if entry is None:
            return UNKNOWN_ID, None
        if entry[4] != bool(msg.is_extended_id):
            return ID_TYPE_MISMATCH, None
        code: int = unpack_frame(entry[0], entry[1], entry[2], msg.data, entry[3])
        return code, (entry[5] if code <= SKIPPED else None)  # RX_STATUSES: OK, SKIPPED, then the rejections

    def take(self, msg: can.Message) -> RxFrame | None:
        """Classify and count ``msg``; its name and values when accepted (ok or skipped), else None. Never raises."""
        code, frame = self._classify(msg)
        self._counts[RX_STATUSES[code]] += 1
        return frame

    def _flush_counts(self) -> None:
        """Add a drain's pending counts (by status code) to the codec's counts, once at its end."""
        counts, pending = self._counts, self._pending
        for code, n in enumerate(pending):
            if n:
                counts[RX_STATUSES[code]] += n
                pending[code] = 0

    def drain(
        self, poll: Callable[[], can.Message | None], accept: Callable[[RxFrame, float], bool], budget: int
    ) -> int:
        """:func:`drain` (the frames waiting, at most ``budget``), counted once at the end."""
        by_id, pending = self._by_id, self._pending
        read = 0
        try:
            while read < budget:
                msg = poll()
                if msg is None:
                    break
                read += 1
                entry = by_id.get(msg.arbitration_id)
                if entry is None or entry[4] != msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
                    code, frame = self._classify(msg)  # the rejections, in the receiver's order
                    pending[code] += 1
                    if frame is not None:
                        accept(frame, msg.timestamp)
                    continue
                code = unpack_frame(entry[0], entry[1], entry[2], msg.data, entry[3])
                pending[code] += 1
                if code <= SKIPPED:
                    accept(entry[5], msg.timestamp)
        finally:
            self._flush_counts()
        return read

    def drain_feedback(self, poll: Callable[[], can.Message | None], fb: Feedback, budget: int) -> int:
        """:meth:`drain` into ``fb`` (``accept`` is ``fb.accept``): the frames waiting are collected
        (:meth:`collect`), then classified, counted and the feedback frames stored by one compiled call
        (:func:`receive_frames`); the other accepted frames go to ``fb.accept``. A subclass that overrides
        ``take``, ``_classify`` or ``drain`` (to watch every frame) gets its ``drain``."""
        if self._watched:
            return self.drain(poll, fb.accept, budget)
        try:
            self.collect(poll, budget)
        finally:  # what was read is counted, even when poll raised
            read = self.collected
            _, listed = receive_frames(
                self.records, read, *self.rx_tables, self.rx_out, fb.samples, fb.status, fb.scalars
            )
            self.take_counts()
            if listed:
                self.accept_listed(listed, fb.accept)
        return read

    def drain_each(
        self, poll: Callable[[], can.Message | None], accept: Callable[[RxFrame, float], bool], budget: int
    ) -> int:
        """:meth:`drain` frame by frame through :meth:`take`: for a subclass that watches each frame (its
        ``take`` or ``_classify`` overridden), which the counted-once fast path of :meth:`drain` bypasses."""
        return drain_frame_by_frame(self.take, poll, accept, budget)

    def reset_receiver(self) -> None:
        """Forget every alive counter: the next frame of each message is 'initial' (E2E)."""
        self.receiver.reset_receiver()


def drain_frame_by_frame(
    take: Callable[[can.Message], RxFrame | None],
    poll: Callable[[], can.Message | None],
    accept: Callable[[RxFrame, float], bool],
    budget: int,
) -> int:
    """:func:`drain` with ``take`` classifying and counting each frame; returns the frames read."""
    for read in range(budget):
        msg = poll()
        if msg is None:
            return read
        frame = take(msg)
        if frame is not None:
            accept(frame, msg.timestamp)
    return budget


class ReferenceRxPath:
    """:class:`RxPath` through the readable codec (:meth:`FrameCodec.decode_message`), not the kernels.

    The specification the compiled receive path is held to, with the same interface (``take``,
    ``reset_receiver``) and the same counts (the codec counts each frame itself), so a benchmark can
    count the cost of a tick on the readable path (``tools/callgrind_tick.py``). Values of accepted
    frames come in :data:`FEEDBACK_ORDER` / :data:`COMMAND_ORDER` (else the DBC's), in one buffer per
    message that the next frame of that message overwrites, as :class:`RxPath`'s.
    """

    __slots__ = ("_codec", "_frames")

    def __init__(self, codec: FrameCodec) -> None:
        self._codec = codec
        orders = {**FEEDBACK_ORDER, **COMMAND_ORDER}
        self._frames: dict[str, RxFrame] = {}
        for name, spec in codec.specs.items():
            names = tuple(sig.name for sig in spec.in_order(orders.get(name)))
            self._frames[name] = (name, np.full(len(names), np.nan), names)

    def take(self, msg: can.Message) -> RxFrame | None:
        """Classify and count ``msg``; its name and values when accepted (ok or skipped), else None. Never raises."""
        result = self._codec.decode_message(msg)
        if not result.status.accepted or result.name is None or result.values is None:
            return None
        frame = self._frames[result.name]
        decoded = result.values
        frame[1][:] = [decoded[n] for n in frame[2]]
        return frame

    def drain(
        self, poll: Callable[[], can.Message | None], accept: Callable[[RxFrame, float], bool], budget: int
    ) -> int:
        """:func:`drain` over :meth:`take`, frame by frame."""
        return drain_frame_by_frame(self.take, poll, accept, budget)

    def drain_feedback(self, poll: Callable[[], can.Message | None], fb: Feedback, budget: int) -> int:
        """:meth:`drain` into ``fb`` (the interface of :meth:`RxPath.drain_feedback`)."""
        return drain_frame_by_frame(self.take, poll, fb.accept, budget)

    def reset_receiver(self) -> None:
        """Forget every alive counter: the next frame of each message is 'initial' (E2E)."""
        self._codec.reset_receiver()


class EncoderKernel:
    """The transmit side of a :class:`~hil.wire.kernels.FrameKernel` (``spec``, ``names``, ``frame``) over the
    readable :class:`~hil.wire.codec.MessageEncoder`, values clipped: the specification of the compiled
    transmit path, for benchmarks that count a tick on the readable path. It continues the codec's alive
    counter of the message, not a kernel's."""

    __slots__ = ("_frame", "names", "spec")

    def __init__(self, codec: FrameCodec, name: str, order: Sequence[str] | None = None) -> None:
        encoder = codec.encoder(name, clip=True, order=order)
        self.spec = encoder.spec
        self.names = encoder.names
        self._frame = encoder.frame

    def frame(self, values: FloatArray) -> bytearray:
        """The E2E-protected payload of ``values`` (SI, in :attr:`names` order)."""
        return self._frame(values.tolist())


def _nan3() -> FloatArray:
    return np.full(N_CHANNELS, np.nan)


def rows_block(*rows: NDArray[Any]) -> NDArray[Any]:
    """``rows`` (each (3,), one dtype) as one C-contiguous (n, 3) array: a view when they already are
    consecutive rows of one buffer, else a copy of them."""
    first = rows[0]
    itemsize = first.itemsize
    address = first.__array_interface__["data"][0]
    if all(
        r.shape == (N_CHANNELS,)
        and r.dtype == first.dtype
        and r.strides == (itemsize,)
        and r.__array_interface__["data"][0] == address + k * N_CHANNELS * itemsize
        and (k == 0 or (r.base is not None and r.base is first.base))
        for k, r in enumerate(rows)
    ):
        block: NDArray[Any] = np.lib.stride_tricks.as_strided(
            first, shape=(len(rows), N_CHANNELS), strides=(N_CHANNELS * itemsize, itemsize)
        )
        return block
    return np.array(rows, dtype=first.dtype)


class _Scalar:
    """A float attribute of :class:`Feedback` kept in its ``scalars`` array at ``index`` (the compiled
    receive writes the array; Python reads and writes the named attribute)."""

    def __init__(self, index: int, doc: str) -> None:
        self.index = index
        self.__doc__ = doc

    def __get__(self, feedback: Feedback, owner: type | None = None) -> float:
        return float(feedback.scalars[self.index])

    def __set__(self, feedback: Feedback, value: float) -> None:
        feedback.scalars[self.index] = value


@dataclass
class Feedback:
    """What the controller received during one tick (SI; NaN = not received this tick)."""

    force_N: FloatArray = field(default_factory=_nan3)
    position_m: FloatArray = field(default_factory=_nan3)
    pressure_Pa: FloatArray = field(default_factory=_nan3)
    spool_m: FloatArray = field(default_factory=_nan3)
    fail_safe: BoolArray = field(default_factory=lambda: np.zeros(N_CHANNELS, dtype=bool))
    mode: NDArray[np.int64] = field(default_factory=lambda: np.zeros(N_CHANNELS, dtype=np.int64))
    supply_low: BoolArray = field(default_factory=lambda: np.zeros(N_CHANNELS, dtype=bool))
    command_timeout: BoolArray = field(default_factory=lambda: np.zeros(N_CHANNELS, dtype=bool))
    actuator_heartbeat: dict[str, float] | None = None
    sim_ack_tick: int | None = None
    sim_ack_values: dict[str, float] | None = None
    _parts: dict[int, tuple[FloatArray, ...]] = field(default_factory=dict, repr=False, compare=False)
    """Per value buffer (by ``id``; each entry's views keep their buffer alive, so an id is never reused
    while cached): its per-channel parts as views. A receive path reuses one buffer per message, and
    slicing it again for every frame cost about 0.5 us a slice."""
    samples: FloatArray = field(init=False, repr=False, compare=False)
    """``[force_N; position_m; pressure_Pa; spool_m]`` as one (4, 3) block: the four arrays are its rows, so
    a compiled consumer (the health monitor) takes one array. Arrays given that are not rows of one block
    (say, four separate arrays) are copied into a new one, and the attributes then name its rows."""
    status: BoolArray = field(init=False, repr=False, compare=False)
    """``[fail_safe; supply_low; command_timeout]`` as one (3, 3) bool block, likewise."""
    scalars: FloatArray = field(init=False, repr=False, compare=False)
    """The tick's scalars, one array (``FB_*`` entries): rudder angle [rad] and rate [rad/s], the receive times of
    its FbForce, FbPosition, FbRudder and FbPressure frames [s] (bus clock); NaN: not received. The properties
    below name them."""

    def __post_init__(self) -> None:
        self.samples = rows_block(self.force_N, self.position_m, self.pressure_Pa, self.spool_m)
        self.force_N, self.position_m, self.pressure_Pa, self.spool_m = self.samples
        self.status = rows_block(self.fail_safe, self.supply_low, self.command_timeout)
        self.fail_safe, self.supply_low, self.command_timeout = self.status
        self.scalars = np.full(N_FB_SCALARS, np.nan)

    rudder_angle_rad = _Scalar(FB_ANGLE, "Rudder angle [rad] (NaN: not received this tick).")
    rudder_rate_rad_s = _Scalar(FB_RATE, "Rudder rate [rad/s] (NaN: not received this tick).")
    force_time_s = _Scalar(FB_FORCE_TIME, "Receive time of this tick's FbForce frame [s] (bus clock; NaN: none).")
    position_time_s = _Scalar(FB_POSITION_TIME, "Receive time of this tick's FbPosition frame [s].")
    rudder_time_s = _Scalar(FB_RUDDER_TIME, "Receive time of this tick's FbRudder frame [s].")
    pressure_time_s = _Scalar(FB_PRESSURE_TIME, "Receive time of this tick's FbPressure frame [s].")

    def _split(self, values: FloatArray) -> tuple[FloatArray, ...]:
        if len(self._parts) >= 64:  # buffers of many receive paths (tests): start again
            self._parts.clear()
        parts = tuple(values[i : i + N_CHANNELS] for i in range(0, len(values), N_CHANNELS))
        self._parts[id(values)] = parts
        return parts

    def clear(self) -> None:
        """Start a new tick: samples become 'not received'; status bits are kept."""
        self.samples.fill(np.nan)
        self.scalars.fill(np.nan)
        self.actuator_heartbeat = None
        self.sim_ack_tick = None
        self.sim_ack_values = None

    def accept(self, frame: RxFrame, timestamp_s: float) -> bool:
        """Store an accepted frame's values (from :meth:`RxPath.take`; ``timestamp_s``: its receive time).

        Returns False for frames that carry no feedback.
        """
        name, values, names = frame
        if name == "FbForce":  # values in FEEDBACK_ORDER: forces, then fail-safe flags
            parts = self._parts.get(id(values)) or self._split(values)
            self.force_N[:] = parts[0]
            np.greater_equal(parts[1], 0.5, out=self.fail_safe)
            self.force_time_s = timestamp_s
        elif name == "FbPosition":
            self.position_m[:] = values
            self.position_time_s = timestamp_s
        elif name == "FbForcePositionFd":  # the CAN FD layout: forces, fail-safe flags, positions of one sample
            parts = self._parts.get(id(values)) or self._split(values)
            self.force_N[:] = parts[0]
            np.greater_equal(parts[1], 0.5, out=self.fail_safe)
            self.position_m[:] = parts[2]
            self.force_time_s = self.position_time_s = timestamp_s
        elif name == "FbRudder":
            self.rudder_angle_rad, self.rudder_rate_rad_s = values.tolist()
            self.rudder_time_s = timestamp_s
        elif name == "FbPressure":
            self.pressure_Pa[:] = values
            self.pressure_time_s = timestamp_s
        elif name == "FbSpoolStatus":  # spools, modes, command timeouts, supply low
            parts = self._parts.get(id(values)) or self._split(values)
            self.spool_m[:] = parts[0]
            self.mode[:] = parts[1]
            np.greater_equal(parts[2], 0.5, out=self.command_timeout)
            np.greater_equal(parts[3], 0.5, out=self.supply_low)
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
        if name in CURRENT_COMMANDS:  # values in COMMAND_ORDER (either layout's frame)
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
    fd : bool
        The CAN FD frame layout instead of the classic one (see :meth:`use_layout`).
    """

    MAX_DUE_TABLE = 10_000
    """Longest schedule cycle (ticks) whose due lists are precomputed."""

    def __init__(self, codec: FrameCodec, sender: str, control_period_s: float, *, fd: bool = False) -> None:
        self.codec = codec
        self.sender = sender
        self.fd = fd
        """The CAN FD frame layout (:func:`hil.wire.schedule.layout_messages`) is the one sent."""
        self.schedule = Schedule(codec, control_period_s, fd=fd)
        self.entries = self.schedule.for_sender(sender)
        self._encoders: dict[tuple[str, bool, tuple[str, ...] | None], MessageEncoder] = {}
        self._kernels: dict[str, FrameKernel] = {}
        self._due_entries: tuple[ScheduledMessage, ...] | None = None
        self._due_table: tuple[tuple[str, ...], ...] = ()

    def use_layout(self, *, fd: bool) -> None:
        """Send the CAN FD frame layout (``fd``) or the classic one from now on: the schedule's messages
        change (the due table is rebuilt); the kernels made so far stay (one alive counter per message)."""
        self.fd = fd
        self.schedule = Schedule(self.codec, self.schedule.control_period_s, fd=fd)
        self.entries = self.schedule.for_sender(self.sender)

    @property
    def current_command(self) -> str:
        """The valve-current command message of this layout (``CmdCurrent``, or ``CmdCurrentFd``)."""
        return CURRENT_COMMAND[self.fd]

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

    def due_flags(self, names: Sequence[str]) -> tuple[tuple[bool, ...], ...]:
        """Per tick of the schedule's cycle (tick ``k`` at ``k % len``): whether each of ``names`` is due, so a
        tick looks its sends up in one index; empty when the cycle is too long to tabulate
        (:meth:`due_flags_of` then)."""
        self.due(0)  # (re)builds the due table
        return tuple(tuple(name in due for name in names) for due in self._due_table)

    def due_flags_of(self, tick: int, names: Sequence[str]) -> tuple[bool, ...]:
        """Whether each of ``names`` is due on ``tick``."""
        due = self.due(tick)
        return tuple(name in due for name in names)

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
    poll: Callable[[], can.Message | None],
    rx: RxPath | ReferenceRxPath,
    accept: Callable[[RxFrame, float], bool],
    budget: int,
) -> int:
    """Classify, count and ``accept`` the frames waiting (``poll()``, e.g. a :class:`FrameIO`'s: None when
    none waits), at most ``budget`` of them; ``accept(frame, receive_time_s)`` gets the accepted ones.

    Returns how many were read: ``budget`` means it ran out (a flooded bus): a babbling node
    must not stall the loop; the frames left over wait for the next tick.
    """
    return rx.drain(poll, accept, budget)


_Message = can.Message
_new_message = can.Message.__new__  # a Message with no slot set: data_frame sets every one


def data_frame(frame_id: int, is_extended_id: bool, is_fd: bool, data: bytearray) -> can.Message:
    """The Message of a transmitted data frame: every slot as ``can.Message(arbitration_id=frame_id,
    is_extended_id=..., data=data)`` sets it, with ``is_fd`` and ``bitrate_switch`` for a CAN FD frame
    (the DBC's frame format). ``data`` is owned by the Message from here on.

    Slot by slot, as :mod:`hil.wire.raw_socketcan` fills received frames: without ``__init__``'s keyword
    binding and checks, 0.5 against 1.4 us a frame (measured in the emulator's tick, 2-3 frames a tick).
    """
    msg = _new_message(_Message)
    msg.timestamp = 0.0
    msg.arbitration_id = frame_id
    msg.is_extended_id = is_extended_id
    msg.is_remote_frame = msg.is_error_frame = msg.error_state_indicator = False
    msg.channel = None
    msg.is_fd = msg.bitrate_switch = is_fd
    msg.is_rx = True
    msg.data = data
    msg.dlc = len(data)
    return msg


def kernel_message(kernel: FrameKernel | EncoderKernel, values: FloatArray) -> can.Message:
    """The frame of ``values`` (SI, in the kernel's order) packed by ``kernel``, in a python-can Message."""
    spec = kernel.spec
    if type(kernel) is FrameKernel:  # the kernel straight away: FrameKernel.frame's two call levels cost ~0.2 us
        data = bytearray(spec.length)
        if pack_frame(kernel.int_layout, kernel.float_layout, kernel.state, values, data) != PACK_OK:
            kernel.pack(values, data)  # raises the codec's error for the refused value
    else:
        data = kernel.frame(values)
    return data_frame(spec.frame_id, spec.is_extended_id, spec.is_fd, data)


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


@jit.register_warm_up(__name__)
def _warm_up() -> None:
    """Compile the batch receive (on a fresh receive path's tables: nothing of a node's is touched)."""
    rx = RxPath(FrameCodec(), capacity=1)
    fb = Feedback()
    receive_frames(rx.records, 0, *rx.rx_tables, rx.rx_out, fb.samples, fb.status, fb.scalars)
