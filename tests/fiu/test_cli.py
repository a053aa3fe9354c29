"""``hil fiu`` between two python-can ``virtual`` channels: frames forwarded both ways, faults applied, logged."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import can
import can.interfaces.virtual
import pytest

from hil.cli import main
from hil.fiu.telemetry import fiu_schema
from hil.telemetry.readback import load_recording
from hil.wire.codec import FrameCodec, RxStatus

FAULTS = """
[[fault]]
kind = "drop"
message = "FbForce"
count = 2
[[fault]]
kind = "duplicate"
message = "CmdCurrent"
"""


def _wait_for_receivers(channel: str, n: int) -> None:
    deadline = time.monotonic() + 30
    while len(can.interfaces.virtual.channels.get(channel, [])) < n:
        assert time.monotonic() < deadline, f"nobody opened {channel}"
        time.sleep(0.01)


def test_hil_fiu_forwards_both_ways_applies_the_faults_and_logs_them(tmp_path: Path) -> None:
    faults = tmp_path / "faults.toml"
    faults.write_text(FAULTS)
    events, summary = tmp_path / "events.jsonl", tmp_path / "summary.json"
    ctrl_ch, emu_ch = f"fiu-cli-c-{id(tmp_path)}", f"fiu-cli-e-{id(tmp_path)}"
    controller = can.Bus(interface="virtual", channel=ctrl_ch)
    emulator = can.Bus(interface="virtual", channel=emu_ch)
    sender, receiver = FrameCodec(), FrameCodec()
    got: dict[str, list[can.Message]] = {"controller": [], "emulator": []}

    def peers() -> None:
        _wait_for_receivers(ctrl_ch, 2)
        _wait_for_receivers(emu_ch, 2)
        controller.send(sender.encode_message("CmdCurrent", {f"ValveCurrent{n}": 0.01 for n in (1, 2, 3)}))
        values = {**{f"Force{n}": 100.0 for n in (1, 2, 3)}, **{f"FailSafe{n}": 0 for n in (1, 2, 3)}}
        for _ in range(6):
            emulator.send(sender.encode_message("FbForce", values))
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and (len(got["controller"]) < 4 or len(got["emulator"]) < 2):
            for side, bus in (("controller", controller), ("emulator", emulator)):
                msg = bus.recv(0.05)
                if msg is not None:
                    got[side].append(msg)

    thread = threading.Thread(target=peers, daemon=True)
    thread.start()
    try:
        code = main(
            [
                "fiu",
                "--faults",
                str(faults),
                "--idle-exit",
                "1.0",
                "--events",
                str(events),
                "--summary-json",
                str(summary),
                "--ctrl-interface",
                "virtual",
                "--ctrl-channel",
                ctrl_ch,
                "--emu-interface",
                "virtual",
                "--emu-channel",
                emu_ch,
            ]
        )
        thread.join(15)
    finally:
        controller.shutdown()
        emulator.shutdown()
    assert code == 0
    # the first two FbForce frames lost, the command sent twice
    assert [receiver.decode_message(m).status for m in got["controller"]] == [RxStatus.OK] * 4
    assert [m.data[1] & 0x0F for m in got["controller"]] == [2, 3, 4, 5], "the first two counters lost"
    assert [receiver.decode_message(m).status for m in got["emulator"]] == [RxStatus.OK, RxStatus.REPEATED]
    logged = [json.loads(line) for line in events.read_text().splitlines()]
    # the two readers' frames interleave as they come: the events in any order
    assert sorted((e["fault"], e["action"], e["message"]) for e in logged) == [
        (1, "drop", "FbForce"),
        (1, "drop", "FbForce"),
        (2, "duplicate", "CmdCurrent"),
    ]
    result = json.loads(summary.read_text())
    assert result["received"] == {"controller": 1, "emulator": 6}
    assert result["released"] == {"controller": 4, "emulator": 2}
    assert result["actions"] == {"drop": 2, "duplicate": 1}
    assert result["stop_reason"] == "no frame for 1 s"
    # the events and the gateway's counts in its Rerun recording, saved beside the event log by default
    recording = load_recording(tmp_path / "fiu.rrd")
    texts = [t.text for t in recording.texts if t.entity_path == "/events/fiu"]
    assert sorted(t.split(":")[1].split()[0] for t in texts) == ["drop", "drop", "duplicate"]
    _, released = recording.series(fiu_schema(), "to_controller")
    assert released[-1] == 4


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--faults", "nonesuch"], "no packaged fault file"),
        (["--faults", "catalogue", "--period", "0"], "--period must be > 0"),
        (
            [
                "--faults",
                "catalogue",
                "--ctrl-interface",
                "virtual",
                "--ctrl-channel",
                "x",
                "--emu-interface",
                "virtual",
                "--emu-channel",
                "x",
            ],
            "same channel",
        ),
        (
            ["--faults", "catalogue", "--ctrl-interface", "udp_multicast", "--ctrl-channel", "x"],
            "sends CAN traffic onto the network",
        ),
    ],
)
def test_bad_arguments_are_one_line_errors(extra: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["fiu", *extra]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_hil_run_with_fiu_puts_the_gateway_between_the_nodes(tmp_path: Path) -> None:
    """``hil run --fiu`` in one process: the nodes count what the gateway logged, and the run ends normally."""
    faults = tmp_path / "faults.toml"
    faults.write_text(
        '[[fault]]\nkind = "dlc"\nmessage = "FbPressure"\nlength = 2\nstart_s = 0.1\nend_s = 0.2\n'
        '[[fault]]\nkind = "duplicate"\nmessage = "CmdCurrent"\nstart_s = 0.1\nend_s = 0.2\n'
    )
    code = main(
        [
            "run",
            "--scenario",
            "paper",
            "--transport",
            "virtual",
            "--rerun",
            "none",
            "--viewer",
            "no",
            "--run-dir",
            str(tmp_path),
            "--fiu",
            str(faults),
        ]
    )
    assert code == 0
    events = [json.loads(line) for line in (tmp_path / "fiu-events.jsonl").read_text().splitlines()]
    gateway = json.loads((tmp_path / "fiu-summary.json").read_text())
    ctrl = json.loads((tmp_path / "controller-summary.json").read_text())
    plant = json.loads((tmp_path / "plant-summary.json").read_text())
    dlc = sum(e["action"] == "dlc" for e in events)
    copies = sum(e["action"] == "duplicate" for e in events)
    assert dlc > 0 and copies > 0 and gateway["actions"] == {"dlc": dlc, "duplicate": copies}
    assert ctrl["frames"]["bad_length"] == dlc
    assert plant["frames"]["repeated"] == copies
    assert ctrl["stop_reason"] == "duration 0.5 s reached"


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--fiu", "nonesuch"], "no packaged fault file"),
        (["--fiu", "catalogue", "--transport", "vcan"], "--fiu runs on the in-process transport"),
    ],
)
def test_hil_run_refuses_a_bad_fault_file_or_transport(
    extra: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["run", "--scenario", "paper", "--rerun", "none", "--viewer", "no", "--run-dir", str(tmp_path), *extra]
    if "--transport" not in extra:
        args += ["--transport", "virtual"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
