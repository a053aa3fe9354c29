"""Every bus log format round-trips through the node's logger and python-can's reader."""

from __future__ import annotations

import importlib.util
import math
import time
from pathlib import Path

import can
import numpy as np
import pytest

from hil.wire.buslog import LOG_FORMATS, BusLogger, LogFormatError, iter_log, log_format

T0 = time.time() - 0.01
"""Receive stamps of the test's frames: just before they are logged, as a node's are."""


def _frames(fd: bool) -> list[tuple[can.Message, bool]]:
    """Frames of every shape the rig sends, each with its direction (True: received)."""
    out = []
    for i in range(40):
        data = bytes((i * 7 + k) & 0xFF for k in range(i % 9))
        msg = can.Message(timestamp=T0 + i * 0.000987, arbitration_id=0x100 + (i % 12), data=data, channel="vcan0")
        out.append((msg, i % 3 != 1))  # the first frame is received: no stamp precedes the log's start
    ext = can.Message(timestamp=T0 + 0.05, arbitration_id=0x1ABCDE, is_extended_id=True, data=b"\x01\x02")
    out.append((ext, True))
    if fd:
        fd_msg = can.Message(
            timestamp=T0 + 0.06, arbitration_id=0x110, data=bytes(range(8)), is_fd=True, bitrate_switch=True
        )
        out.append((fd_msg, False))
    return out


def _write(path: Path, frames: list[tuple[can.Message, bool]]) -> None:
    logger = BusLogger(path, flush_period_s=0.01)
    for msg, is_rx in frames:
        if is_rx:
            logger.rx(msg)
        else:
            logger.tx(msg)
    stats = logger.close()
    assert stats.written == len(frames) and stats.dropped == 0 and stats.error is None


@pytest.mark.parametrize("suffix", [s for s, f in LOG_FORMATS.items() if f.needs is None])
def test_each_format_round_trips_frames_timestamps_and_directions(tmp_path: Path, suffix: str) -> None:
    fmt = LOG_FORMATS[suffix]
    frames = _frames(fd=fmt.fd)
    path = tmp_path / f"bus{suffix}"
    before = time.time()
    _write(path, frames)
    after = time.time()
    back = list(iter_log(path))
    assert len(back) == len(frames)
    # ASC keeps the start time to the millisecond in its header and every frame to the microsecond after it;
    # a microsecond each way, and float64's quarter microsecond at today's epoch seconds.
    stamp_tolerance = 2.5e-6
    base_tolerance = 1e-3 if suffix == ".asc" else stamp_tolerance
    first_rx = next(i for i, (_, rx) in enumerate(frames) if rx)
    offset = back[first_rx].timestamp - frames[first_rx][0].timestamp
    assert abs(offset) <= base_tolerance
    for (sent, is_rx), got in zip(frames, back, strict=True):
        assert got.arbitration_id == sent.arbitration_id
        assert got.is_extended_id == sent.is_extended_id
        assert bytes(got.data) == bytes(sent.data)
        assert got.is_fd == sent.is_fd
        if fmt.direction:
            assert got.is_rx == is_rx
        else:
            assert got.is_rx  # python-can's CSV has no direction column: everything reads back as received
        if is_rx:  # a received frame keeps its own stamp
            assert got.timestamp - offset == pytest.approx(sent.timestamp, abs=stamp_tolerance)
        else:  # a sent frame is stamped when the node sent it
            assert before - base_tolerance <= got.timestamp <= after + base_tolerance


def test_the_logger_drops_and_counts_what_a_full_queue_cannot_take(tmp_path: Path) -> None:
    logger = BusLogger(tmp_path / "bus.log", capacity=10, flush_period_s=3600.0)
    msg = can.Message(timestamp=T0, arbitration_id=0x100, data=b"\x00")
    for _ in range(25):
        logger.rx(msg)
    stats = logger.close()
    assert (stats.written, stats.dropped) == (10, 15)
    assert len(list(iter_log(tmp_path / "bus.log"))) == 10
    assert "15 dropped" in stats.format()


def test_an_unknown_suffix_is_refused_before_anything_is_written(tmp_path: Path) -> None:
    with pytest.raises(LogFormatError, match=r"unknown bus log format '\.pcap'; known: \.log, \.asc"):
        BusLogger(tmp_path / "bus.pcap")
    assert not (tmp_path / "bus.pcap").exists()


def test_mf4_is_written_when_asammdf_is_installed_and_refused_clearly_when_not(tmp_path: Path) -> None:
    path = tmp_path / "bus.mf4"
    if importlib.util.find_spec("asammdf") is None:
        with pytest.raises(LogFormatError, match="need asammdf"):
            log_format(path)
        return
    frames = _frames(fd=False)
    _write(path, frames)
    back = list(iter_log(path))
    assert [bytes(m.data) for m in back] == [bytes(m.data) for m, _ in frames]
    assert [m.is_rx for m in back] == [rx for _, rx in frames]


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf", ".trc"])
def test_the_in_process_buses_channel_name_is_logged_as_the_default_channel(tmp_path: Path, suffix: str) -> None:
    # The formats number channels by the name's last digits: hil-run-<pid> would be channel <pid> (BLF: 16 bits).
    logger = BusLogger(tmp_path / f"bus{suffix}")
    logger.rx(can.Message(timestamp=time.time(), arbitration_id=0x100, data=b"\x01", channel="hil-run-4194303"))
    stats = logger.close()
    assert stats.error is None and stats.written == 1
    (back,) = iter_log(tmp_path / f"bus{suffix}")
    assert back.channel in ("can0", 0, 1)  # the formats' first channel


def test_an_asc_log_starting_in_the_first_tenth_of_a_second_reads_back_its_absolute_times(tmp_path: Path) -> None:
    # python-can writes the header's milliseconds unpadded (".51" for 51 ms) and reads ".51" as 510 ms.
    start = math.floor(time.time()) - 5 + 0.051
    logger = BusLogger(tmp_path / "bus.asc")
    for i in range(3):
        logger.rx(can.Message(timestamp=start + 0.01 * i, arbitration_id=0x110, data=bytes([i])))
    logger.close()
    assert ".51 " in (tmp_path / "bus.asc").read_text()  # python-can's header, as it writes it
    back = [m.timestamp for m in iter_log(tmp_path / "bus.asc")]
    np.testing.assert_allclose(back, [start, start + 0.01, start + 0.02], rtol=0, atol=1e-3)
