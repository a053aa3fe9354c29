"""``hil monitor`` over python-can's in-process ``virtual`` bus: counts, recording and candump log."""

from __future__ import annotations

import io
import math
import os
import signal
import subprocess
import sys
import threading
import uuid
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.cli.monitor import BusMonitor, bus_schema, frame_time_s, monitor_bus, open_candump_log, signal_series_name
from hil.telemetry import FRAME_CAUSES, TelemetryPublisher, TickBuffer, load_recording, parse_rerun_spec
from hil.wire.busload import classic_frame_bits
from hil.wire.codec import FrameCodec, RxStatus

REPO = Path(__file__).resolve().parents[2]


def valid_values(codec: FrameCodec, name: str, k: int) -> dict[str, float]:
    """Distinct in-range values for every signal of message ``name`` at step ``k``."""
    out: dict[str, float] = {}
    for j, sig in enumerate(codec.spec(name).signals):
        span = sig.maximum - sig.minimum
        frac = ((k * 7 + j * 3) % 11) / 11.0  # varies with k and the signal, stays inside the range
        out[sig.name] = sig.minimum + 0.05 * span + 0.9 * span * frac
    return out


def build_traffic(n_steps: int) -> tuple[list[can.Message], dict[str, int], dict[int, tuple[str, dict[str, float]]]]:
    """Valid frames of three messages plus every kind of garbage, in sending order.

    Returns the frames, the expected count of each cause and, for each accepted frame, its
    index in the stream, message name and the quantized values a receiver must decode.
    """
    tx = FrameCodec()  # counters of the valid stream stay contiguous
    junk = FrameCodec()  # garbage is built from its own counters
    frames: list[can.Message] = []
    expected = dict.fromkeys(FRAME_CAUSES, 0)
    accepted: dict[int, tuple[str, dict[str, float]]] = {}

    def add(msg: can.Message, cause: str) -> None:
        expected[cause] += 1
        frames.append(msg)

    for k in range(n_steps):
        for name in ("CmdCurrent", "FbForce", "FbPosition"):
            values = valid_values(tx, name, k)
            msg = tx.encode_message(name, values)
            accepted[len(frames)] = (name, tx.quantize(name, values))
            add(msg, "ok")
        if k % 5 == 1:
            bad = junk.encode_message("FbForce", valid_values(junk, "FbForce", k))
            data = bytearray(bad.data)
            data[3] ^= 0x10  # a signal bit flipped on the wire: the CRC no longer matches
            add(can.Message(arbitration_id=bad.arbitration_id, data=bytes(data), is_extended_id=False), "bad_crc")
        if k % 7 == 2:
            add(can.Message(arbitration_id=0x555, data=bytes(8), is_extended_id=False), "unknown_id")
        if k % 9 == 3:
            add(can.Message(arbitration_id=0x110, data=bytes(3), is_extended_id=False), "bad_length")
        if k % 11 == 4:
            add(can.Message(arbitration_id=0x110, data=bytes(8), is_extended_id=True), "id_type_mismatch")
        if k % 13 == 5:
            add(can.Message(arbitration_id=0x110, is_remote_frame=True, dlc=8, is_extended_id=False), "not_data")
    # The last valid CmdCurrent sent once more: same counter, stale.
    last_cmd = max(i for i, (name, _) in accepted.items() if name == "CmdCurrent")
    add(frames[last_cmd], "repeated")
    return frames, expected, accepted


@pytest.fixture()
def virtual_channel() -> str:
    return f"test-monitor-{uuid.uuid4().hex[:8]}"


def test_monitor_counts_records_and_logs_every_frame(tmp_path: Path, virtual_channel: str) -> None:
    frames, expected, accepted = build_traffic(60)
    codec = FrameCodec()
    schema = bus_schema(codec)
    buffer = TickBuffer(schema, capacity=8192)
    rrd = tmp_path / "monitor.rrd"
    log_path = tmp_path / "bus.log"
    publisher = TelemetryPublisher(
        [buffer], parse_rerun_spec(f"save:{rrd}"), recording_id="test-monitor", blueprint_schemas=[schema]
    ).start()
    monitor = BusMonitor(codec, telemetry=buffer)
    writer = open_candump_log(log_path)
    rx_bus = can.Bus(interface="virtual", channel=virtual_channel)
    tx_bus = can.Bus(interface="virtual", channel=virtual_channel)

    def send_all() -> None:
        for msg in frames:
            tx_bus.send(msg)

    sender = threading.Thread(target=send_all)
    try:
        sender.start()
        summary = monitor_bus(rx_bus, monitor, max_frames=len(frames), duration_s=20.0, log_writer=writer)
        sender.join()
    finally:
        stats = publisher.close()
        writer.stop()
        rx_bus.shutdown()
        tx_bus.shutdown()

    # Counts by cause: every frame classified, nothing lost.
    assert summary.frames == len(frames)
    assert summary.by_cause == expected
    assert summary.by_message["FbForce"]["bad_crc"] == expected["bad_crc"]
    assert summary.unknown_ids == {0x555: expected["unknown_id"]}
    assert stats.rows_sent == {"monitor": len(frames)}
    assert stats.rows_dropped == {"monitor": 0}
    report = summary.format()
    assert "CmdCurrent" in report and "bad_crc" in report

    # The recording: one row per frame on the tick (= frame index) and sim_time lines.
    rec = load_recording(rrd)
    assert rec.has_blueprint
    assert {g.entity_path for g in schema.groups} <= set(rec.scalars)
    force = rec.scalars["/bus/msg/FbForce/N"]
    assert force.timelines >= {"tick", "sim_time"}
    np.testing.assert_array_equal(force.ticks, np.arange(len(frames)))
    assert force.sim_time_s[0] == 0.0
    assert np.all(np.diff(force.sim_time_s) >= 0)
    series = {name: dict(zip(*rec.series(schema, name), strict=True)) for name in schema.names}
    for index, (name, values) in accepted.items():
        for sig, value in values.items():
            got = series[signal_series_name(name, sig)][index]
            assert got == pytest.approx(value, rel=1e-9, abs=1e-12), (index, name, sig)
    last = rec.scalars["/bus/frames/monitor"].values[-1]
    assert dict(zip(FRAME_CAUSES, last.tolist(), strict=True)) == {k: float(v) for k, v in expected.items()}

    # The candump log reads back (python-can and cantools) into the same engineering values.
    logged = list(can.LogReader(log_path))
    assert len(logged) == len(frames)
    check = FrameCodec()
    for i, msg in enumerate(logged):
        result = check.decode_message(msg)
        if i in accepted:
            name, values = accepted[i]
            assert result.status is RxStatus.OK and result.name == name
            assert result.values is not None
            for sig, value in values.items():
                assert result.values[sig] == pytest.approx(value, rel=1e-9, abs=1e-12)
    assert {s.value: n for s, n in check.counts.items()} == expected
    parsed = list(cantools.logreader.Parser(io.StringIO(log_path.read_text())))
    assert len(parsed) == len(frames)
    db = codec.database
    decoded = db.decode_message(parsed[0].frame_id, parsed[0].data)
    assert isinstance(decoded, dict)
    current = decoded["ValveCurrent1"]
    assert isinstance(current, float)
    assert current == pytest.approx(accepted[0][1]["ValveCurrent1"], abs=1e-9)


def test_bus_load_is_wire_time_over_the_last_second() -> None:
    monitor = BusMonitor(FrameCodec(), bitrate=500_000)
    frame = can.Message(arbitration_id=0x555, data=bytes(8), is_extended_id=False)
    bits = classic_frame_bits(8)
    for k in range(1000):  # 1000 frames/s for 2 s
        frame.timestamp = 100.0 + k * 2e-3
        monitor.observe(frame)
        frame.timestamp += 1e-3
        monitor.observe(frame)
    # Window (t-1 s, t]: exactly 1000 frames.
    assert monitor.load == pytest.approx(1000 * bits / 500_000)
    assert monitor.summary.peak_load == pytest.approx(1000 * bits / 500_000)
    frame.timestamp = 200.0  # long silence, then one frame
    monitor.observe(frame)
    assert monitor.load == pytest.approx(bits / 500_000)


def test_frame_time_covers_every_kind_of_frame() -> None:
    classic = can.Message(arbitration_id=0x1, data=bytes(8), is_extended_id=False)
    assert frame_time_s(classic, 1_000_000) == pytest.approx(135e-6)
    assert frame_time_s(can.Message(is_error_frame=True), 1_000_000) == 0.0
    remote = can.Message(arbitration_id=0x1, is_remote_frame=True, dlc=8, is_extended_id=False)
    assert frame_time_s(remote, 1_000_000) == pytest.approx(classic_frame_bits(0) * 1e-6)
    fd = can.Message(arbitration_id=0x1, data=bytes(64), is_fd=True, bitrate_switch=True)
    slow, fast = frame_time_s(fd, 1_000_000), frame_time_s(fd, 1_000_000, 5_000_000)
    assert 0 < fast < slow


FUZZ_CODEC = FrameCodec()  # shared: loading the DBC for every example would dominate the test
FUZZ_SCHEMA = bus_schema(FUZZ_CODEC)


@settings(max_examples=300, deadline=None)
@given(
    frame_id=st.integers(0, 0x1FFFFFFF),
    data=st.binary(max_size=64),
    extended=st.booleans(),
    remote=st.booleans(),
    error=st.booleans(),
    fd=st.booleans(),
    stamp=st.floats(allow_nan=True, allow_infinity=True),
)
def test_any_frame_is_counted_and_never_raises(
    frame_id: int, data: bytes, extended: bool, remote: bool, error: bool, fd: bool, stamp: float
) -> None:
    buffer = TickBuffer(FUZZ_SCHEMA, capacity=16)
    monitor = BusMonitor(FUZZ_CODEC, telemetry=buffer)
    msg = can.Message(
        arbitration_id=frame_id if extended else frame_id & 0x7FF,
        data=data,
        is_extended_id=extended,
        is_remote_frame=remote,
        is_error_frame=error,
        is_fd=fd,
        check=False,
    )
    msg.timestamp = stamp
    monitor.observe(msg)
    assert monitor.summary.frames == 1
    assert sum(monitor.summary.by_cause.values()) == 1
    assert buffer.pushed == 1
    assert math.isfinite(monitor.load)


def test_log_file_must_be_candump(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"must end in \.log"):
        open_candump_log(tmp_path / "bus.asc")


@pytest.mark.slow
def test_cli_stops_cleanly_on_sigint(tmp_path: Path) -> None:
    """`hil monitor` on an idle bus: SIGINT ends it with status 0, a summary and a readable recording."""
    cmd = [
        sys.executable,
        "-m",
        "hil",
        "monitor",
        "-i",
        "virtual",
        "-c",
        "idle",
        "--run-dir",
        str(tmp_path),
        "--log",
        str(tmp_path / "bus.log"),
        "--summary-json",
        str(tmp_path / "summary.json"),
    ]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()  # printed once the loop is about to start
        assert "listening on" in first, first + (proc.stderr.read() if proc.stderr else "")
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert "stopped on request" in out
    assert (tmp_path / "summary.json").exists()
    assert (tmp_path / "bus.log").read_text() == ""
    rec = load_recording(tmp_path / "monitor.rrd")
    assert rec.has_blueprint
