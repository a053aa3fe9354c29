"""The vcan tier's VM creates the FIU's second bus, vcan1, beside vcan0 (tests/vcan/test_fiu_vcan.py runs on both)."""

from __future__ import annotations

from pathlib import Path

from hil.vcan.runner import GUEST_EXTRA_CHANNELS, render_guest_script


def test_the_guest_script_creates_vcan1_beside_vcan0(tmp_path: Path) -> None:
    script = render_guest_script(["true"], exchange=tmp_path, cwd=tmp_path)
    setup = next(line for line in script.splitlines() if "modprobe vcan" in line)
    assert "vcan1" in GUEST_EXTRA_CHANNELS
    for name in ("vcan0", "vcan1"):
        assert f"ip link add dev {name} type vcan && ip link set up {name}" in setup
    assert "could not create vcan0 and vcan1" in script


def test_an_extra_channel_equal_to_the_main_one_is_created_once(tmp_path: Path) -> None:
    script = render_guest_script(["true"], exchange=tmp_path, cwd=tmp_path, channel="vcan1")
    assert script.count("ip link add dev vcan1 type vcan") == 1
