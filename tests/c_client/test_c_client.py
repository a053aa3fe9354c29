"""A C client of the DBC: cantools' generated C, compiled with the system C compiler.

The proof an ECU developer needs that the DBC works outside Python (issue 15, item 6): the
C source is generated at test time into ``tmp_path`` (never committed), compiled with the
hand-written driver beside this file, and then

* decodes a candump log written by the rig's log writer from the rig's codec, with frames
  broken, lost and replayed on the way: every frame's classification (E2E in C, its CRC the
  C code printed in docs/protocol.md, taken from the page) and every value equal to what the
  Python codec makes of the same file, NaN for SNA included;
* encodes CmdCurrent frames that the rig's codec accepts, byte for byte the codec's own.

No C compiler: the test fails under ``CI=true`` and skips with the reason elsewhere.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hil.cli.monitor import open_candump_log
from hil.wire import e2e
from hil.wire.codec import FrameCodec, MessageSpec, RxStatus
from hil.wire.database import dbc_path

DRIVER_SOURCE = Path(__file__).with_name("driver.c")
PROTOCOL_DOC = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"


def c_compiler() -> str:
    """The system C compiler (``$CC`` or gcc); fails under CI=true when there is none, else skips."""
    compiler = shutil.which(os.environ.get("CC", "gcc"))
    if compiler is None:
        reason = f"no C compiler: {os.environ.get('CC', 'gcc')!r} is not on PATH (apt-get install gcc)"
        if os.environ.get("CI") == "true":
            pytest.fail(reason)
        pytest.skip(reason)
    return compiler


@pytest.fixture(scope="module")
def driver(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The driver compiled with the C source cantools generates from the rig's DBC."""
    compiler = c_compiler()
    build = tmp_path_factory.mktemp("c_client")
    # --use-round: quantise by rounding, as the codec does (cantools' default truncates).
    subprocess.run(
        [sys.executable, "-m", "cantools", "generate_c_source", "--use-round", "-o", str(build), str(dbc_path())],
        check=True,
        capture_output=True,
        text=True,
    )
    (build / "p01_crc.h").write_text(crc_from_the_docs())
    program = build / "driver"
    compiled = subprocess.run(
        [
            compiler,
            "-std=c11",
            "-Wall",
            "-Wextra",
            "-O1",
            "-I",
            str(build),
            "-o",
            str(program),
            str(DRIVER_SOURCE),
            str(build / "rudder_hil.c"),
            "-lm",
        ],
        capture_output=True,
        text=True,
    )
    assert compiled.returncode == 0, compiled.stderr
    return program


def crc_from_the_docs() -> str:
    """The C code block of docs/protocol.md (the Profile 1 CRC an ECU developer would copy)."""
    text = PROTOCOL_DOC.read_text()
    blocks = re.findall(r"```c\n(.*?)```", text, flags=re.DOTALL)
    assert len(blocks) == 1, "docs/protocol.md should print exactly one C block: the E2E CRC"
    block: str = blocks[0]  # re.findall is typed list[Any]
    return "#include <stddef.h>\n#include <stdint.h>\n\n" + block


def data_id_args(codec: FrameCodec) -> list[str]:
    """The E2E data IDs as docs/protocol.md lists them, one ``ID:DATAID`` argument per message."""
    return [f"{s.frame_id:X}:{s.data_id:X}" for s in codec.specs.values() if s.data_id is not None]


def values_of(spec: MessageSpec, rng: np.random.Generator) -> dict[str, float]:
    """Random values in range, and now and then SNA (NaN) where the signal has one."""
    return {
        s.name: math.nan if s.sna_raw is not None and rng.random() < 0.1 else float(rng.uniform(s.minimum, s.maximum))
        for s in spec.signals
    }


def write_rig_log(path: Path, rounds: int, seed: int) -> None:
    """A candump log as the rig writes one (its log writer, its codec), with some broken frames."""
    import can

    rng = np.random.default_rng(seed)
    codec = FrameCodec()
    log = open_candump_log(path)
    stamp = 1_700_000_000.0
    for _ in range(rounds):
        for spec in codec.specs.values():
            data = bytearray(codec.encode(spec.name, values_of(spec, rng)))
            fault = rng.random()
            if fault < 0.04:  # a bit flipped on the way: the CRC must catch it
                bit = int(rng.integers(0, 8 * len(data)))
                data[bit // 8] ^= 1 << (bit % 8)
            elif fault < 0.06:
                data = data[:-1]
            elif fault < 0.10:  # 1..4 frames lost before this one: skipped, or a wrong sequence past 3
                for _ in range(int(rng.integers(1, 5))):
                    codec.encode(spec.name, values_of(spec, rng))
            frames = [data, data] if 0.10 <= fault < 0.12 else [data]  # replayed: repeated
            for frame in frames:
                stamp += 1e-4
                log.on_message_received(
                    can.Message(
                        timestamp=stamp,
                        arbitration_id=spec.frame_id,
                        is_extended_id=False,
                        data=frame,
                        is_fd=spec.is_fd,  # candump's ID##<flags><data> for the CAN FD layout's frames
                        bitrate_switch=spec.is_fd,
                    )
                )
    log.on_message_received(
        can.Message(timestamp=stamp + 1e-4, arbitration_id=0x3FF, is_extended_id=False, data=b"\x01\x02")
    )
    log.stop()


def parse_driver_line(line: str) -> tuple[str, str, int | None, dict[str, float]]:
    """``(message, check, counter, values)`` of one line of ``driver decode``."""
    _index, name, check, counter, *fields = line.split(" ")
    values = {key: float(text) for key, text in (field.split("=") for field in fields)}
    return name, check, None if counter == "-1" else int(counter), values


def test_c_decodes_the_rigs_candump_log_as_the_codec(driver: Path, tmp_path: Path) -> None:
    import can

    log_path = tmp_path / "rig.log"
    write_rig_log(log_path, rounds=60, seed=7)
    codec = FrameCodec()
    frames = list(can.LogReader(log_path))
    expected = [codec.decode_message(msg) for msg in frames]
    with log_path.open() as log:
        run = subprocess.run(
            [str(driver), "decode", *data_id_args(codec)], stdin=log, capture_output=True, text=True, check=True
        )
    lines = run.stdout.splitlines()
    assert len(lines) == len(frames)
    statuses = {result.status for result in expected}
    assert {RxStatus.OK, RxStatus.SKIPPED, RxStatus.BAD_CRC, RxStatus.BAD_LENGTH, RxStatus.UNKNOWN_ID} <= statuses
    assert RxStatus.REPEATED in statuses and RxStatus.WRONG_SEQUENCE in statuses
    compared = 0
    for result, line in zip(expected, lines, strict=True):
        name, check, counter, values = parse_driver_line(line)
        context = f"{line!r} vs {result}"
        assert check == result.status.value, context
        if result.status.accepted:
            assert result.values is not None
            assert name == result.name and counter == result.counter, context
            assert set(values) == set(result.values), context
            for signal, value in result.values.items():
                c_value = values[signal]
                assert (math.isnan(c_value) and math.isnan(value)) or c_value == value, f"{signal}: {context}"
            compared += 1
        else:
            assert values == {}, context
    assert compared > 0.8 * len(frames)


def test_c_encodes_cmd_current_frames_the_codec_accepts(driver: Path) -> None:
    rng = np.random.default_rng(11)
    tx, rx = FrameCodec(), FrameCodec()
    spec = tx.spec("CmdCurrent")
    assert spec.data_id is not None
    for frame_number in range(2 * e2e.COUNTER_MODULUS + 3):
        currents = [float(rng.uniform(s.minimum, s.maximum)) for s in spec.signals]
        if frame_number == 0:
            currents = [spec.signals[0].minimum, 0.0, spec.signals[2].maximum]
        values = dict(zip([s.name for s in spec.signals], currents, strict=True))
        python_frame = tx.encode("CmdCurrent", values)
        counter = frame_number % e2e.COUNTER_MODULUS
        run = subprocess.run(
            [str(driver), "encode", f"0x{spec.data_id:04X}", str(counter), *(repr(i) for i in currents)],
            capture_output=True,
            text=True,
            check=True,
        )
        c_frame = bytes.fromhex(run.stdout.strip())
        assert c_frame == python_frame, (currents, c_frame.hex(), python_frame.hex())
        result = rx.decode(spec.frame_id, c_frame)
        assert result.status is RxStatus.OK, result
        assert result.counter == counter
        assert result.values == tx.quantize("CmdCurrent", values)
