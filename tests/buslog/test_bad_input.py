"""A truncated, corrupted or unknown-format log: one clear error (file, line or byte offset, reason),
after every frame read before it; ``hil replay`` replays those and exits 1."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from hil.replay import read_log
from hil.wire.buslog import BusLogger, LogFormatError, LogReadError, iter_log


def _log(path: Path, n: int = 30) -> list[can.Message]:
    t0 = time.time()
    frames = [can.Message(timestamp=t0 + i * 1e-3, arbitration_id=0x110 + i % 2, data=bytes([i] * 8)) for i in range(n)]
    logger = BusLogger(path)
    for msg in frames:
        logger.rx(msg)
    logger.close()
    return frames


def _read_until_error(path: Path) -> tuple[list[can.Message], LogReadError]:
    frames: list[can.Message] = []
    with pytest.raises(LogReadError) as info:
        for msg in iter_log(path):
            frames.append(msg)
    return frames, info.value


def test_a_candump_log_cut_mid_line_reads_to_the_cut_and_names_the_line(tmp_path: Path) -> None:
    path = tmp_path / "bus.log"
    _log(path)
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:12]) + lines[12][:20])  # a node killed while writing line 13
    frames, error = _read_until_error(path)
    assert len(frames) == 12 and error.frames_read == 12
    assert error.position == "line 13" and error.path == path
    assert str(error).startswith(f"{path}: line 13: not a candump")


def test_binary_garbage_in_a_text_log_names_its_line(tmp_path: Path) -> None:
    path = tmp_path / "bus.asc"
    _log(path)
    text = path.read_bytes().split(b"\n")
    text[10] = b"\xff\xfe garbage"
    path.write_bytes(b"\n".join(text))
    frames, error = _read_until_error(path)
    assert error.position == "line 11" and "not text" in error.reason
    assert len(frames) == error.frames_read > 0


def test_a_truncated_blf_names_the_byte_offset_of_the_cut_record(tmp_path: Path) -> None:
    path = tmp_path / "bus.blf"
    _log(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 40])
    _, error = _read_until_error(path)
    assert error.position.startswith("byte offset ") and "truncated" in error.reason


def test_a_file_that_is_not_a_blf_is_refused_at_byte_0(tmp_path: Path) -> None:
    path = tmp_path / "bus.blf"
    path.write_bytes(b"(1.0) can0 100#00\n" * 20)
    frames, error = _read_until_error(path)
    assert frames == [] and error.position == "byte offset 0"


def test_an_unknown_format_is_one_typed_error_before_any_reading(tmp_path: Path) -> None:
    path = tmp_path / "bus.pcapng"
    path.write_bytes(b"\x0a\x0d\x0d\x0a")
    with pytest.raises(LogFormatError, match=r"bus\.pcapng: unknown bus log format '\.pcapng'"):
        read_log(path)


def test_hil_replay_replays_what_it_read_then_says_where_the_log_broke(tmp_path: Path) -> None:
    path = tmp_path / "bus.log"
    _log(path, n=50)
    lines = path.read_text().splitlines(keepends=True)
    lines[30] = "(17970.5) can0 110#ZZ\n"
    path.write_text("".join(lines))
    result = subprocess.run(
        [sys.executable, "-m", "hil", "replay", str(path), "--run-dir", str(tmp_path / "out"), "--rerun", "save"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 1, result.stdout + result.stderr
    assert "30 frames over" in result.stdout  # the frames before the bad line were replayed
    errors = [line for line in result.stderr.splitlines() if line.strip()]
    assert errors == [f"hil replay: {path}: line 31: " + errors[0].split(": line 31: ", 1)[1]]
    assert "(30 frames read before it)" in errors[0]
    assert (tmp_path / "out" / "replay.rrd").stat().st_size > 0


def test_hil_replay_of_an_unknown_format_exits_2_with_one_line(tmp_path: Path) -> None:
    path = tmp_path / "bus.xyz"
    path.write_text("nothing")
    result = subprocess.run(
        [sys.executable, "-m", "hil", "replay", str(path)], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        f"hil replay: {path}: unknown bus log format '.xyz'; known: .log, .asc, .blf, .trc, .csv, .mf4"
    ]


def test_a_node_given_a_log_name_of_unknown_format_refuses_to_start_in_one_line(tmp_path: Path) -> None:
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "plant_emulator",
            "-i",
            "virtual",
            "--rerun",
            "none",
            "--run-dir",
            str(tmp_path),
            "--log",
            str(tmp_path / "bus.pcap"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        f"plant-emulator: --log: {tmp_path / 'bus.pcap'}: unknown bus log format '.pcap'; known: "
        ".log, .asc, .blf, .trc, .csv, .mf4"
    ]
