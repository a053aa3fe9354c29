"""The cyclic transmit schedule, read from the DBC's cycle-time attributes.

``GenMsgCycleTime`` gives each message's period and ``GenMsgStartDelayTime`` its phase,
both in milliseconds; at a control period ``T`` a message with period ``P`` and phase
``D`` is due on every tick ``k`` with ``k % round(P/T) == round(D/T) % round(P/T)``.
Lockstep-only messages (``GenMsgSendType`` = ``LockstepOnly``) are not in the schedule.

Two frame layouts share the DBC (:func:`layout_messages`): the classic one (default) and the CAN FD one
(the nodes' ``--fd``). A CAN FD message (``VFrameFormat`` ``StandardCAN_FD``) is sent only in the FD
layout, and there it replaces every classic message whose application signals it carries (all of them):
``CmdCurrentFd`` replaces ``CmdCurrent``, ``FbForcePositionFd`` replaces ``FbForce`` and ``FbPosition``.
Every other message is in both layouts, as a classic frame. A replacing message may carry a signal at
another scaling than the classic one (``FbForcePositionFd``'s positions: 0.1 um, ``FbPosition``'s: 1 um):
:func:`layout_carrier` names the message whose scaling a layout's nodes decode.
"""

from __future__ import annotations

from dataclasses import dataclass

from hil.wire.codec import FrameCodec, MessageSpec

LOCKSTEP_ONLY = "LockstepOnly"

FEEDBACK_MESSAGES: dict[str, str] = {
    "force": "FbForce",
    "position": "FbPosition",
    "rudder": "FbRudder",
    "pressure": "FbPressure",
    "spool": "FbSpoolStatus",
}
"""Measurement group -> the DBC message that carries it (classic layout)."""

FD_FEEDBACK_MESSAGES: dict[str, str] = {
    **FEEDBACK_MESSAGES,
    "force": "FbForcePositionFd",
    "position": "FbForcePositionFd",
}
"""Measurement group -> the DBC message that carries it in the CAN FD layout."""


def fd_replaced(codec: FrameCodec) -> dict[str, str]:
    """Classic message -> the CAN FD message that carries all its application signals (so replaces it)."""
    fd_signals = {spec.name: {sig.name for sig in spec.signals} for spec in codec.specs.values() if spec.is_fd}
    replaced: dict[str, str] = {}
    for spec in codec.specs.values():
        names = {sig.name for sig in spec.signals}
        if spec.is_fd or not names:
            continue
        for fd_name, carried in fd_signals.items():
            if names <= carried:
                replaced[spec.name] = fd_name
                break
    return replaced


def layout_messages(codec: FrameCodec, *, fd: bool = False) -> tuple[str, ...]:
    """The messages of one frame layout, in the DBC's order: classic (default) or CAN FD (see the module text)."""
    if not fd:
        return tuple(spec.name for spec in codec.specs.values() if not spec.is_fd)
    replaced = fd_replaced(codec)
    return tuple(name for name in codec.specs if name not in replaced)


def layout_carrier(codec: FrameCodec, signal: str, *, fd: bool = False) -> str:
    """The message of one frame layout (:func:`layout_messages`) that carries ``signal``.

    Raises
    ------
    KeyError
        If no message of the layout, or more than one, carries ``signal``.
    """
    carriers = [
        name for name in layout_messages(codec, fd=fd) if any(sig.name == signal for sig in codec.spec(name).signals)
    ]
    if len(carriers) != 1:
        layout = "CAN FD" if fd else "classic"
        raise KeyError(f"signal {signal!r} is carried by {len(carriers)} messages of the {layout} layout: {carriers}")
    return carriers[0]


@dataclass(frozen=True, slots=True)
class ScheduledMessage:
    """One cyclic message at a given control period."""

    name: str
    sender: str
    period_ticks: int
    phase_ticks: int

    def due(self, tick: int) -> bool:
        return tick % self.period_ticks == self.phase_ticks


def _ticks(seconds: float, control_period_s: float) -> int:
    return max(1, round(seconds / control_period_s))


def scheduled(spec: MessageSpec, control_period_s: float) -> ScheduledMessage | None:
    """The schedule entry of ``spec``, or None for event / lockstep-only messages."""
    if spec.cycle_time_s is None or spec.send_type == LOCKSTEP_ONLY:
        return None
    period = _ticks(spec.cycle_time_s, control_period_s)
    phase = round(spec.start_delay_s / control_period_s) % period
    return ScheduledMessage(spec.name, spec.senders[0] if spec.senders else "", period, phase)


class Schedule:
    """Which messages a node sends on which tick.

    Parameters
    ----------
    codec : FrameCodec
        Source of the message specs (and so of the DBC).
    control_period_s : float
        The loop period [s].
    fd : bool
        The CAN FD frame layout instead of the classic one (:func:`layout_messages`).
    """

    def __init__(self, codec: FrameCodec, control_period_s: float, *, fd: bool = False) -> None:
        if not control_period_s > 0:
            raise ValueError(f"control period must be > 0 s, got {control_period_s}")
        self.control_period_s = control_period_s
        self.fd = fd
        entries = (scheduled(codec.spec(name), control_period_s) for name in layout_messages(codec, fd=fd))
        self.entries: tuple[ScheduledMessage, ...] = tuple(e for e in entries if e is not None)

    def for_sender(self, sender: str) -> tuple[ScheduledMessage, ...]:
        return tuple(e for e in self.entries if e.sender == sender)

    def entry(self, name: str) -> ScheduledMessage:
        for e in self.entries:
            if e.name == name:
                return e
        raise KeyError(f"{name} is not a cyclic message of the DBC")


def _groups(fd: bool) -> dict[str, str]:
    return FD_FEEDBACK_MESSAGES if fd else FEEDBACK_MESSAGES


def feedback_period_ticks(
    control_period_s: float = 1e-3, codec: FrameCodec | None = None, *, fd: bool = False
) -> dict[str, int]:
    """Period, in control ticks, of each feedback group ("force", "position", "rudder", ...) in one layout."""
    schedule = Schedule(codec or FrameCodec(), control_period_s, fd=fd)
    return {group: schedule.entry(name).period_ticks for group, name in _groups(fd).items()}


def feedback_phase_ticks(
    control_period_s: float = 1e-3, codec: FrameCodec | None = None, *, fd: bool = False
) -> dict[str, int]:
    """Phase, in control ticks, of each feedback group (due when ``tick % period == phase``) in one layout."""
    schedule = Schedule(codec or FrameCodec(), control_period_s, fd=fd)
    return {group: schedule.entry(name).phase_ticks for group, name in _groups(fd).items()}
