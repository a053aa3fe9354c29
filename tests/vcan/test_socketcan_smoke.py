"""Smoke test of the vcan tier: two OS processes talk over a real SocketCAN vcan0.

Run on a host without SocketCAN with::

    .venv/bin/python -m hil.vcan run -- .venv/bin/python -m pytest -p no:cacheprovider -m vcan tests/vcan
"""

from __future__ import annotations

import json
import os
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest

PEER = Path(__file__).with_name("socketcan_peer.py")
FRAME_COUNT = 300
# ARPHRD_CAN from <linux/if_arp.h>: the link type of every SocketCAN interface.
ARPHRD_CAN = 280
#: Upper bound for one peer process [s]; Python in the software-emulated VM is slow.
PEER_TIMEOUT_S = 240.0


def _start_peer(mode: str, channel: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, str(PEER), mode, channel, str(FRAME_COUNT)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _read_ready(peer: subprocess.Popen[str]) -> dict[str, object]:
    assert peer.stdout is not None
    line = peer.stdout.readline()
    if not line.startswith("{"):
        _, err = peer.communicate(timeout=PEER_TIMEOUT_S)
        pytest.fail(f"peer {peer.args!r} did not start (exit {peer.returncode}): {err.strip()}")
    ready: dict[str, object] = json.loads(line)
    return ready


def _last_json_line(text: str) -> dict[str, object]:
    lines = [line for line in text.splitlines() if line.startswith("{")]
    assert lines, f"peer printed no JSON summary; output was:\n{text}"
    summary: dict[str, object] = json.loads(lines[-1])
    return summary


@pytest.mark.vcan
def test_interface_is_a_real_socketcan_link(vcan_channel: str) -> None:
    link_type = int(Path(f"/sys/class/net/{vcan_channel}/type").read_text())
    assert link_type == ARPHRD_CAN
    with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as raw:
        raw.bind((vcan_channel,))
        assert socket.if_nametoindex(vcan_channel) > 0


@pytest.mark.vcan
def test_two_processes_exchange_frames_in_order(vcan_channel: str, capsys: pytest.CaptureFixture[str]) -> None:
    # Start both peers at once (each takes seconds to import python-can in the VM);
    # release the sender only once the echo's socket is bound, so no frame can be missed.
    echo = _start_peer("echo", vcan_channel)
    sender = _start_peer("send", vcan_channel)
    try:
        echo_ready = _read_ready(echo)
        _read_ready(sender)
        sender_out, sender_err = sender.communicate(input="go\n", timeout=PEER_TIMEOUT_S)
        echo_out, echo_err = echo.communicate(timeout=PEER_TIMEOUT_S)
    finally:
        for peer in (echo, sender):
            if peer.poll() is None:
                peer.kill()
                peer.wait()
    assert sender.returncode == 0, sender_err
    assert echo.returncode == 0, echo_err
    assert echo_ready["pid"] == echo.pid
    sent = _last_json_line(sender_out)
    echoed = _last_json_line(echo_out)

    expected = list(range(FRAME_COUNT))
    assert echoed["received"] == expected, "echo peer lost or reordered request frames"
    assert sent["echoed"] == expected, "sender lost or reordered echo frames"
    sender_pid, echo_pid = int(str(sent["pid"])), int(str(echoed["pid"]))
    assert echoed["sender_pids"] == [sender_pid]
    assert len({sender_pid, echo_pid, os.getpid()}) == 3, "peers must be separate OS processes"

    round_trips_ms = sorted(1e3 * float(rtt) for rtt in sent["round_trips_s"])  # type: ignore[attr-defined]
    p99_ms = round_trips_ms[int(0.99 * (len(round_trips_ms) - 1))]
    with capsys.disabled():
        print(
            f"\nvcan smoke: kernel {os.uname().release} (HIL_VCAN_KERNEL={os.environ.get('HIL_VCAN_KERNEL', '-')}),"
            f" interface socketcan:{vcan_channel}, sender pid {sender_pid}, echo pid {echo_pid},"
            f" {FRAME_COUNT} frames each way, round trip p50 {statistics.median(round_trips_ms):.2f} ms"
            f" p99 {p99_ms:.2f} ms"
        )
    # The measurement also feeds `hil results` (docs/results.md): the runner shares runs/ read-write.
    rwdir = os.environ.get("HIL_VCAN_RWDIR")
    if rwdir:
        Path(rwdir, "vcan-bench.json").write_text(
            json.dumps(
                {
                    "kernel": os.uname().release,
                    "interface": f"socketcan:{vcan_channel}",
                    "frames": FRAME_COUNT,
                    "round_trip_us": {
                        "p50": 1e3 * statistics.median(round_trips_ms),
                        "p99": 1e3 * p99_ms,
                        "max": 1e3 * round_trips_ms[-1],
                    },
                    "where": "software-emulated VM (hil vcan)" if os.environ.get("HIL_VCAN_GUEST") == "1" else "native",
                },
                indent=2,
            )
            + "\n"
        )


@pytest.mark.vcan
def test_the_raw_frame_path_equals_python_cans_on_vcan(vcan_channel: str) -> None:
    """The loops' raw socket I/O against python-can on the same vcan0: frames it sends arrive as
    python-can's would, and a frame both read carries the same fields and the same kernel timestamp."""
    import can

    from hil.wire.raw_socketcan import RawSocketcanIO, frame_io

    buses = [can.Bus(interface="socketcan", channel=vcan_channel) for _ in range(3)]
    try:
        raw_tx, plain_rx, raw_rx = buses
        tx, rx = frame_io(raw_tx), frame_io(raw_rx)
        assert isinstance(tx, RawSocketcanIO) and isinstance(rx, RawSocketcanIO)
        sent = [
            can.Message(arbitration_id=0x110 + k, data=bytes([k] * (k % 9)), is_extended_id=False) for k in range(40)
        ] + [can.Message(arbitration_id=0x1ABCDE, data=b"xy", is_extended_id=True)]
        for msg in sent:
            tx.send(msg)
        for msg in sent:
            theirs = plain_rx.recv(5.0)
            ours, give_up = rx.poll(), time.monotonic() + 5.0
            while ours is None and time.monotonic() < give_up:  # delivered to one socket, not yet the other
                ours = rx.poll()
            assert theirs is not None and ours is not None
            assert theirs.equals(msg, timestamp_delta=None, check_channel=False, check_direction=False)
            assert ours.equals(theirs, timestamp_delta=0.0), (ours, theirs)
            assert ours.is_rx == theirs.is_rx
        assert rx.poll() is None
    finally:
        for bus in buses:
            bus.shutdown()


@pytest.mark.vcan
def test_rwdir_is_writable(vcan_channel: str) -> None:
    rwdir = os.environ.get("HIL_VCAN_RWDIR")
    if not rwdir:
        pytest.skip("HIL_VCAN_RWDIR not set: not started by `hil vcan run`")
    probe = Path(rwdir) / f".vcan-rwdir-probe-{os.getpid()}"
    probe.write_text(vcan_channel)
    try:
        assert probe.read_text() == vcan_channel
    finally:
        probe.unlink()
