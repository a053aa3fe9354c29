"""The loop's frame I/O: python-can's bus, or on SocketCAN its raw socket directly.

python-can's ``SocketcanBus.send`` turns a :class:`can.Message` into a ``struct can_frame``
(CAN FD flags, padding), logs twice at debug level and selects for writability; its
``recv`` selects, reads with ``recvmsg``, checks filters in Python and builds the Message.
On a host that is microseconds per frame, but in the vcan tier's software-emulated VM it was
most of the emulator's tick (``build_can_frame`` alone about 1.3 ms per frame, see
docs/vcan-runner.md). The rig's frames are classic CAN: :class:`RawSocketcanIO` packs and
reads them on the bus's own socket, without blocking (``MSG_DONTWAIT``). A full transmit
queue raises :class:`can.CanOperationError`, as python-can's zero-timeout send does; an
empty receive queue returns None. Everything else (other interfaces, FD, remote or error
frames, a bus with filters) goes through python-can unchanged: :func:`frame_io` picks.

The frames on the wire are byte for byte those python-can would send
(:func:`pack_classic_frame` equals its ``build_can_frame``, tested), and received
Messages carry the same fields and kernel timestamp. They are filled slot by slot
(in :meth:`RawSocketcanIO.poll`) instead of through ``can.Message.__init__``, whose argument
handling was most of a read: 3.3 against 0.9 us on the host, and the guest runs it some
40x slower, for each of the five feedback frames of a controller's tick.
"""

from __future__ import annotations

import socket
import struct
import time
from typing import Protocol

import can

CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_MTU = 16
CANFD_MTU = 72
_SO_TIMESTAMPNS = 35  # <asm-generic/socket.h>; python-can asks for it on every SocketcanBus
_FRAME = struct.Struct("=IBBxB8s")  # struct can_frame: can_id, len, __pad, __res0, len8_dlc, data[8]
_TIMESPEC = struct.Struct("@ll")
_ANCILLARY_SIZE = socket.CMSG_SPACE(_TIMESPEC.size) if hasattr(socket, "CMSG_SPACE") else 32


_Message = can.Message
_new_message = can.Message.__new__  # a Message with no slot set: poll sets every one, as __init__ would


class FrameIO(Protocol):
    """What the loops need of a bus in their tick: send one frame, take one waiting frame."""

    def send(self, msg: can.Message) -> None: ...

    def poll(self) -> can.Message | None:
        """The next received frame, or None at once if none is waiting."""
        ...


class BusIO:
    """:class:`FrameIO` through python-can's bus (any interface)."""

    def __init__(self, bus: can.BusABC) -> None:
        self._send, self._recv = bus.send, bus.recv

    def send(self, msg: can.Message) -> None:
        self._send(msg)

    def poll(self) -> can.Message | None:
        return self._recv(0.0)


def pack_classic_frame(msg: can.Message) -> bytes:
    """The ``struct can_frame`` of a classic data frame, as python-can's ``build_can_frame`` packs it."""
    can_id = (msg.arbitration_id | CAN_EFF_FLAG) if msg.is_extended_id else msg.arbitration_id
    data = bytes(msg.data)
    return _FRAME.pack(can_id, len(data), 0, msg.dlc, data)


class RawSocketcanIO:
    """:class:`FrameIO` on the raw socket of a python-can ``SocketcanBus`` (see the module docstring)."""

    def __init__(self, bus: can.BusABC) -> None:
        self._bus = bus
        self._sock: socket.socket = bus.socket  # type: ignore[attr-defined]
        self._channel = bus.channel if getattr(bus, "channel", "") else None  # type: ignore[attr-defined]

    def send(self, msg: can.Message) -> None:
        if msg.is_fd or msg.is_remote_frame or msg.is_error_frame:
            self._bus.send(msg)
            return
        try:
            self._sock.send(pack_classic_frame(msg), socket.MSG_DONTWAIT)
        except OSError as exc:
            raise can.CanOperationError(f"Failed to transmit: {exc.strerror}", exc.errno) from exc

    def poll(self) -> can.Message | None:
        try:
            frame, ancillary, flags, _ = self._sock.recvmsg(CANFD_MTU, _ANCILLARY_SIZE, socket.MSG_DONTWAIT)
        except BlockingIOError:
            return None
        except OSError as exc:
            raise can.CanOperationError(f"Error receiving: {exc.strerror}", exc.errno) from exc
        can_id, length, _, len8_dlc = _FRAME.unpack_from(frame.ljust(CAN_MTU, b"\0"))[:4]
        fd = len(frame) == CANFD_MTU
        timestamp = None
        for level, kind, data in ancillary:
            if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS:
                seconds, nanoseconds = _TIMESPEC.unpack_from(data)
                timestamp = seconds + nanoseconds * 1e-9
        if timestamp is None:  # no kernel stamp (not asked for on this socket): the receive time
            timestamp = time.time()
        extended = bool(can_id & CAN_EFF_FLAG)
        msg = _new_message(_Message)
        msg.timestamp = timestamp
        msg.channel = self._channel
        msg.arbitration_id = can_id & (0x1FFFFFFF if extended else 0x7FF)
        msg.is_extended_id = extended
        msg.is_remote_frame = bool(can_id & CAN_RTR_FLAG)
        msg.is_error_frame = bool(can_id & CAN_ERR_FLAG)
        msg.is_fd = fd
        msg.is_rx = not flags & socket.MSG_DONTROUTE
        msg.bitrate_switch = bool(fd and frame[5] & 0x01)
        msg.error_state_indicator = bool(fd and frame[5] & 0x02)
        msg.dlc = len8_dlc if not fd and length == 8 and 8 < len8_dlc <= 15 else length
        msg.data = bytearray(frame[8 : 8 + length])  # what Message.__init__ makes of bytes
        return msg


def frame_io(bus: can.BusABC) -> FrameIO:
    """:class:`RawSocketcanIO` for a python-can SocketCAN bus without filters, the queue of a
    :class:`~hil.wire.loopback.LoopbackBus` without filters, else :class:`BusIO`."""
    from hil.wire.loopback import LoopbackBus, LoopbackIO

    if isinstance(bus, LoopbackBus) and not bus.filters:
        return LoopbackIO(bus)
    if (
        type(bus).__name__ == "SocketcanBus"
        and isinstance(getattr(bus, "socket", None), socket.socket)
        and not bus.filters
    ):
        return RawSocketcanIO(bus)
    return BusIO(bus)
