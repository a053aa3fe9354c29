"""An in-process CAN bus for nodes that share one process: python-can's bus, without the copies.

python-can's ``virtual`` interface deep-copies every frame for every receiver
(``copy.deepcopy`` of a :class:`can.Message`: measured at about 38 us a frame under the
profiler, most of the emulator's in-process tick). The rig's nodes never modify a frame
after sending it or after receiving it, so :class:`LoopbackBus` hands the same
:class:`can.Message` to every other bus on its channel: the sender's ``send`` stamps it
(``timestamp``, the receive time on a real bus, and ``channel``) and appends it to each
peer's queue. :func:`hil.wire.raw_socketcan.frame_io` reads that queue directly.

It is a :class:`can.BusABC` like any other (blocking ``recv`` with a timeout, filters,
``shutdown``), so everything that takes a python-can bus takes it. It never leaves the
process. For tests of the generic python-can path keep using ``interface="virtual"``.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any, ClassVar

import can


class LoopbackBus(can.BusABC):
    """One node's end of an in-process channel (see the module docstring).

    Parameters
    ----------
    channel : str
        Buses made with the same channel (in this process) receive each other's frames.
    receive_own_messages : bool
        Also queue the frames this bus sends.
    """

    _channels: ClassVar[dict[str, list[LoopbackBus]]] = {}
    _lock: ClassVar[threading.Lock] = threading.Lock()

    def __init__(self, channel: str = "hil", *, receive_own_messages: bool = False, **kwargs: Any) -> None:
        super().__init__(channel=channel, **kwargs)
        self.channel = channel
        self.channel_info = f"in-process loopback channel {channel!r}"
        self.receive_own_messages = receive_own_messages
        self.queue: deque[can.Message] = deque()
        """Frames received and not read yet (appended by the senders, popped by :meth:`recv` or a FrameIO)."""
        self._arrived = threading.Event()
        self._waiting = False  # a blocking recv is (about to be) waiting: only then is the event set
        with self._lock:
            self._peers = self._channels.setdefault(channel, [])
            self._peers.append(self)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Queue ``msg`` (itself, not a copy) for every other bus on the channel, stamped now."""
        msg.timestamp = time.time()
        msg.channel = self.channel
        for peer in self._peers:
            if peer is not self or self.receive_own_messages:
                peer.queue.append(msg)
                if peer._waiting:  # Event.set takes a lock: not for a node that polls
                    peer._arrived.set()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        queue, arrived = self.queue, self._arrived
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            if queue:
                return queue.popleft(), False
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0:
                return None, False
            # Waiting is announced, then the event cleared, then the queue checked again: a sender that
            # appended before it saw the announcement is found by that check, one after it sets the event.
            self._waiting = True
            arrived.clear()
            if queue:
                self._waiting = False
                continue
            woken = arrived.wait(remaining)
            self._waiting = False
            if not woken:
                return None, False

    def shutdown(self) -> None:
        with self._lock:
            if self in self._peers:
                self._peers.remove(self)
            if not self._peers:
                self._channels.pop(self.channel, None)
        super().shutdown()


class LoopbackIO:
    """The loops' frame I/O on a :class:`LoopbackBus` without filters: its queue, read directly."""

    def __init__(self, bus: LoopbackBus) -> None:
        self.send: Callable[[can.Message], None] = bus.send  # the bus's own: no call level in between
        self.queue = self._queue = bus.queue
        """The bus's receive queue, for a reader that pops it itself (:meth:`hil.rig.frames.RxPath.collect`)."""

    def poll(self) -> can.Message | None:
        queue = self._queue
        return queue.popleft() if queue else None
