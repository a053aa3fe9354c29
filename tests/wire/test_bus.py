"""The bus factory: python-can conventions, configuration sources, one-line errors."""

from __future__ import annotations

import argparse
from pathlib import Path

import can
import pytest

from hil.wire.bus import BusUnavailableError, add_bus_arguments, open_bus


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    return parser.parse_args(list(argv))


def test_cli_arguments_open_a_virtual_bus() -> None:
    args = parse("-i", "virtual", "-c", "hil-test-bus", "-b", "1000000")
    with open_bus(args) as a, open_bus(args) as b:
        a.send(can.Message(arbitration_id=0x100, data=b"\x01", is_extended_id=False))
        msg = b.recv(timeout=1.0)
    assert msg is not None and msg.arbitration_id == 0x100


def test_environment_variables_are_honoured(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    with open_bus(parse()) as bus:
        assert bus.channel_info.endswith("from-env")


def test_config_file_and_context(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    cfg = tmp_path / "can.ini"
    cfg.write_text(
        "[default]\ninterface = virtual\nchannel = from-file\n[bench]\ninterface = virtual\nchannel = bench-bus\n"
    )
    with open_bus(parse("--can-config", str(cfg))) as bus:
        assert bus.channel_info.endswith("from-file")
    with open_bus(parse("--can-config", str(cfg), "--can-context", "bench")) as bus:
        assert bus.channel_info.endswith("bench-bus")
    with pytest.raises(BusUnavailableError, match="does not exist"):
        open_bus(parse("--can-config", str(tmp_path / "nope.ini")))


def test_missing_device_is_one_clear_line() -> None:
    with pytest.raises(BusUnavailableError) as info:
        open_bus(parse("-i", "socketcan", "-c", "vcan_missing9"))
    text = str(info.value)
    assert "\n" not in text
    # Either this kernel has no SocketCAN (points at the VM) or the device is missing (ip link fix).
    assert "hil vcan run" in text or "ip link add dev vcan_missing9 type vcan" in text


def test_unknown_interface_and_network_interfaces_are_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(BusUnavailableError, match="interface 'nosuch' is not available"):
        open_bus(interface="nosuch")  # the CLI's own choices already refuse it at parse time
    with pytest.raises(SystemExit):
        parse("-i", "nosuch")
    monkeypatch.delenv("HIL_ALLOW_NETWORK_BUS", raising=False)
    with pytest.raises(BusUnavailableError, match="onto the network"):
        open_bus(parse("-i", "udp_multicast", "-c", "239.74.163.2"))


def test_no_interface_anywhere(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.canrc
    with pytest.raises(BusUnavailableError, match="no CAN interface given"):
        open_bus(parse())
    with open_bus(parse(), default_interface="virtual", default_channel="fallback") as bus:
        assert bus.channel_info.endswith("fallback")
