"""Bus load computed from the DBC: frame lengths, the 50% rule, the CLI and the protocol document."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hil.cli import main
from hil.wire import protocol_doc
from hil.wire.busload import classic_frame_bits, fd_frame_bits, frames_per_tick, load_table, stuffed, total_load

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(("n_bytes", "bits"), [(0, 55), (4, 95), (8, 135)])
def test_classic_frame_bits_match_linux_length_h(n_bytes: int, bits: int) -> None:
    # stuff(19 + 8n + 16) + 9 + 3 with stuff(b) = b + (b - 1) // 4 (worst-case stuffing, docs/protocol.md)
    assert classic_frame_bits(n_bytes) == stuffed(19 + 8 * n_bytes + 16) + 12 == bits


def test_extended_and_fd_frames() -> None:
    assert classic_frame_bits(8, extended=True) == 160
    nominal, data = fd_frame_bits(8)
    assert nominal + data > classic_frame_bits(8) - 20  # FD frame of 8 bytes is not shorter in bits
    with pytest.raises(ValueError):
        classic_frame_bits(9)


def test_worst_case_load_of_the_1khz_schedule_is_at_most_half_the_bus() -> None:
    rows = load_table(bitrate=1_000_000, control_period_s=1e-3)
    assert {r.name for r in rows} >= {"CmdCurrent", "FbForce", "FbPosition", "FbRudder", "FbPressure"}
    assert total_load(rows) <= 0.50
    # Every-tick messages are really every tick.
    assert {r.name: r.frames_per_s for r in rows}["CmdCurrent"] == pytest.approx(1000)


def test_lockstep_frames_add_load_but_are_not_in_the_real_schedule() -> None:
    assert total_load(load_table(lockstep=True)) > total_load(load_table())


def test_hil_dbc_load_cli_checks_and_prints_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["dbc", "load", "--check"]) == 0
    assert "FbForce" in capsys.readouterr().out
    assert main(["dbc", "load", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["total_load"] == pytest.approx(total_load(load_table()))
    assert main(["dbc", "load", "--check", "-b", "500000"]) == 1, "at 500 kbit/s the schedule does not fit"
    assert main(["dbc", "load", "--fd", "--data-bitrate", "2000000"]) == 0
    capsys.readouterr()
    # The CAN FD layout fits 500 kbit/s arbitration (2 Mbit/s data) where the classic one does not.
    assert main(["dbc", "load", "--check", "--fd", "-b", "500000"]) == 0
    capsys.readouterr()
    assert main(["dbc", "load", "--json", "--fd"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["total_load"] == pytest.approx(report["layouts"]["fd"]["total_load"])
    assert report["total_load"] == pytest.approx(total_load(load_table(fd=True)))


def test_the_fd_layout_takes_fewer_frames_and_less_of_the_bus() -> None:
    classic, fd = load_table(), load_table(fd=True, data_bitrate=2_000_000)
    assert frames_per_tick(fd, 1e-3) == pytest.approx(frames_per_tick(classic, 1e-3) - 1)  # 2 frames -> 1
    assert total_load(fd) < total_load(classic)
    rows = {r.name: r for r in fd}
    assert "FbForce" not in rows and rows["FbForcePositionFd"].is_fd and not rows["FbRudder"].is_fd
    nominal, data = fd_frame_bits(16)
    assert rows["FbForcePositionFd"].time_per_frame_s == pytest.approx(nominal / 1e6 + data / 2e6)
    # Classic frames of the FD layout stay at the arbitration rate: slower data phase, same load.
    assert rows["FbRudder"].load == {r.name: r for r in classic}["FbRudder"].load


def test_hil_dbc_load_shows_both_layouts_side_by_side(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["dbc", "load"]) == 0
    lines = capsys.readouterr().out.splitlines()
    head = lines[1].split()
    assert head[:4] == ["message", "id", "sender", "period"]
    assert "classic" in head and "FD" in head
    by_first = {line.split()[0]: line.split() for line in lines[2:] if line.split()}
    assert by_first["CmdCurrent"][-3:] == ["-", "-", "-"]  # not sent in the FD layout
    assert by_first["FbForcePositionFd"][4:7] == ["-", "-", "-"]  # not sent in the classic layout
    classic, fd = load_table(), load_table(fd=True)
    totals = next(line for line in lines if line.startswith("total load")).split()
    assert float(totals[-2]) == pytest.approx(100 * total_load(classic), abs=1e-3)
    assert float(totals[-1]) == pytest.approx(100 * total_load(fd), abs=1e-3)
    per_tick = next(line for line in lines if line.startswith("frames per tick")).split()
    assert float(per_tick[-2]) == pytest.approx(frames_per_tick(classic, 1e-3), abs=0.01)
    assert float(per_tick[-1]) == pytest.approx(frames_per_tick(fd, 1e-3), abs=0.01)


def test_protocol_document_is_current() -> None:
    committed = (ROOT / "docs" / "protocol.md").read_text()
    assert committed == protocol_doc.render(), "docs/protocol.md is stale: run `hil dbc doc -o docs/protocol.md`"


def test_cantools_dump_reads_the_dbc() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "cantools", "dump", str(ROOT / "dbc" / "rudder_hil.dbc")],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "CmdCurrent" in out and "FbForce" in out and "0x100" in out
