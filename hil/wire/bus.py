"""Open a python-can bus the way python-can's own tools do, with one-line errors.

Configuration comes, in increasing priority, from python-can's config files
(``~/can.conf``, ``/etc/can.conf``, ``~/.can``, ``~/.canrc``, or ``--can-config FILE``,
section ``--can-context NAME``), its ``CAN_INTERFACE`` / ``CAN_CHANNEL`` /
``CAN_BITRATE`` / ``CAN_CONFIG`` environment variables, and the command line
(``-i/--interface``, ``-c/--channel``, ``-b/--bitrate``, ``--fd``, ``--data_bitrate``,
``--bus-kwargs``: the arguments of :func:`can.cli.add_bus_arguments`).
"""

from __future__ import annotations

import argparse
import errno
import os
from typing import Any

import can
import can.cli

NETWORK_INTERFACES = frozenset({"udp_multicast"})
"""python-can interfaces that send traffic off this machine: refused unless allowed explicitly."""


class BusUnavailableError(OSError):
    """The CAN bus could not be opened; the message says what was tried and how to fix it."""


def add_bus_arguments(parser: argparse.ArgumentParser, *, prefix: str | None = None) -> None:
    """Add python-can's bus options plus ``--can-config`` / ``--can-context`` to ``parser``."""
    can.cli.add_bus_arguments(parser, prefix=prefix, group_title="CAN bus (python-can conventions)")
    dash = f"--{prefix}-" if prefix else "--"
    fd_dest = f"{prefix}_fd" if prefix else "fd"
    for action in parser._actions:  # python-can's text says nothing of what a rig node does with it
        if action.dest == fd_dest:
            action.help = (
                "open the bus for CAN FD; a node (hil controller, plant-emulator, hil run) then sends the "
                "DBC's CAN FD frame layout (docs/protocol.md)"
            )
    for option, metavar, help_text in (
        ("can-config", "FILE", "python-can configuration file (default: python-can's search path)"),
        ("can-context", "NAME", "section of the python-can configuration file to use"),
    ):
        dest = option.replace("-", "_")
        parser.add_argument(
            f"{dash}{option}",
            dest=f"{prefix}_{dest}" if prefix else dest,
            metavar=metavar,
            default=None,
            help=help_text,
        )


def bus_config_from_args(args: argparse.Namespace, *, prefix: str | None = None) -> dict[str, Any]:
    """The explicit (command-line) part of the bus configuration in ``args``."""
    config: dict[str, Any] = {}
    for key in ("interface", "channel", "bitrate", "fd", "data_bitrate", "timing", "can_filters"):
        value = getattr(args, f"{prefix}_{key}" if prefix else key, None)
        if value is not None:
            config[key] = value
    extra = getattr(args, f"{prefix}_bus_kwargs" if prefix else "bus_kwargs", None)
    if extra:
        config.update(extra)
    return config


def open_bus(
    args: argparse.Namespace | None = None,
    *,
    prefix: str | None = None,
    default_interface: str | None = None,
    default_channel: str | None = None,
    **overrides: Any,
) -> can.BusABC:
    """Open the bus described by ``args`` (and python-can's configuration).

    Parameters
    ----------
    args : argparse.Namespace, optional
        Parsed options from :func:`add_bus_arguments`.
    default_interface, default_channel : str, optional
        Used only when neither the command line nor python-can's configuration names one.
    **overrides
        Passed to :class:`can.Bus` last (e.g. ``receive_own_messages=False``).

    Raises
    ------
    BusUnavailableError
        With one line naming the interface and channel tried and the fix.
    """
    explicit = bus_config_from_args(args, prefix=prefix) if args is not None else {}
    explicit.update({k: v for k, v in overrides.items() if v is not None})
    config_file = getattr(args, f"{prefix}_can_config" if prefix else "can_config", None) if args else None
    context = getattr(args, f"{prefix}_can_context" if prefix else "can_context", None) if args else None
    if config_file is not None and not os.path.isfile(config_file):
        raise BusUnavailableError(f"python-can configuration file {config_file!r} does not exist")
    try:
        config = dict(can.util.load_config(path=config_file, config=explicit, context=context))
    except can.CanInterfaceNotImplementedError as exc:
        if explicit.get("interface") is not None or os.environ.get("CAN_INTERFACE"):
            raise BusUnavailableError(
                f"python-can interface {explicit.get('interface') or os.environ.get('CAN_INTERFACE')!r} "
                f"is not available: {exc} (known interfaces: {', '.join(sorted(can.VALID_INTERFACES))})"
            ) from None
        if default_interface is None:
            raise BusUnavailableError(
                "no CAN interface given: pass -i/--interface (e.g. '-i socketcan -c vcan0' or '-i virtual'), "
                "set CAN_INTERFACE, or name one in a python-can config file"
            ) from None
        fallback = {"interface": default_interface, **explicit}
        if default_channel is not None:
            fallback.setdefault("channel", default_channel)
        config = dict(can.util.load_config(path=config_file, config=fallback, context=context))
    if config.get("channel") is None and default_channel is not None:
        config["channel"] = default_channel
    interface = str(config.get("interface"))
    channel = config.get("channel")
    if interface in NETWORK_INTERFACES and os.environ.get("HIL_ALLOW_NETWORK_BUS") != "1":
        raise BusUnavailableError(
            f"interface {interface!r} sends CAN traffic onto the network; this rig refuses it unless "
            "HIL_ALLOW_NETWORK_BUS=1 is set (use 'virtual' for one process or vcan0 for several)"
        )
    try:
        return can.Bus(ignore_config=True, **config)
    except can.CanInterfaceNotImplementedError as exc:
        raise BusUnavailableError(
            f"python-can interface {interface!r} is not available: {exc} "
            f"(known interfaces: {', '.join(sorted(can.VALID_INTERFACES))})"
        ) from None
    except OSError as exc:
        raise BusUnavailableError(_os_error_hint(interface, channel, exc)) from None
    except (can.CanError, ValueError, TypeError) as exc:
        raise BusUnavailableError(f"cannot open {interface} channel {channel!r}: {exc}") from None


def _os_error_hint(interface: str, channel: object, exc: OSError) -> str:
    where = f"{interface} channel {channel!r}"
    name = str(channel)
    if exc.errno == errno.EAFNOSUPPORT:
        return (
            f"cannot open {where}: this kernel has no SocketCAN (AF_CAN not supported). "
            "Run the command inside the vcan VM: 'hil vcan run -- <command>', "
            "or use the in-process bus: '-i virtual'"
        )
    if exc.errno == errno.ENODEV:
        if name.startswith("vcan"):
            fix = f"sudo modprobe vcan && sudo ip link add dev {name} type vcan && sudo ip link set up {name}"
        else:
            fix = f"check 'ip -details link show {name}' and the adapter's driver"
        return f"cannot open {where}: no such device. Create it with: {fix}"
    if exc.errno == errno.ENETDOWN:
        fix = f"sudo ip link set up {name}"
        if not name.startswith("vcan"):
            fix = f"sudo ip link set {name} up type can bitrate 1000000"
        return f"cannot open {where}: the interface is down. Bring it up with: {fix}"
    return f"cannot open {where}: {exc.strerror or exc}"
