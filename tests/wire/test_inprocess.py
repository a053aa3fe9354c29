"""``WireImage``: the in-process image of the wire is, in each frame layout, what a node decodes from that
layout's frames (so ``hil sim --wire [--fd]`` is the offline twin of a lockstep run with or without ``--fd``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.cli import main as hil_main
from hil.wire.codec import FrameCodec, RxStatus
from hil.wire.inprocess import WireImage
from hil.wire.schedule import FD_FEEDBACK_MESSAGES, FEEDBACK_MESSAGES, layout_carrier
from plant_emulator.sensors import Measurement

LAYOUTS = pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
CHANNEL_GROUPS = {
    "force_N": "Force",
    "position_m": "Position",
    "pressure_Pa": "LoadPressure",
    "spool_m": "SpoolPosition",
}


def _random_measurement(rng: np.random.Generator) -> Measurement:
    return Measurement(
        t_s=0.0,
        force_N=rng.uniform(-2e5, 2e5, 3),
        position_m=rng.uniform(-0.04, 0.04, 3),
        pressure_Pa=rng.uniform(-3e7, 3e7, 3),
        spool_m=rng.uniform(-1.5e-3, 1.5e-3, 3),
        rudder_angle_rad=float(rng.uniform(-0.5, 0.5)),
        rudder_rate_rad_s=float(rng.uniform(-5, 5)),
    )


def _decoded_from_the_layout(m: Measurement, fd: bool) -> dict[str, float]:
    """Every feedback signal of ``m`` sent in the layout's frames and decoded by another codec."""
    tx, rx = FrameCodec(), FrameCodec()
    values: dict[str, float] = {"RudderAngle": m.rudder_angle_rad, "RudderRate": m.rudder_rate_rad_s}
    for field, prefix in CHANNEL_GROUPS.items():
        values |= {f"{prefix}{n}": float(v) for n, v in zip((1, 2, 3), getattr(m, field), strict=True)}
    decoded: dict[str, float] = {}
    for name in sorted(set((FD_FEEDBACK_MESSAGES if fd else FEEDBACK_MESSAGES).values())):
        spec = tx.spec(name)
        frame = {sig.name: values.get(sig.name, 0.0) for sig in spec.signals}  # flags and modes: 0
        result = rx.decode_message(tx.encode_message(name, frame))
        assert result.status is RxStatus.OK and result.values is not None, name
        decoded |= {k: v for k, v in result.values.items() if k in values}
    assert set(decoded) == set(values)
    return decoded


@LAYOUTS
def test_the_image_is_what_the_controller_decodes_from_the_layouts_frames(fd: bool) -> None:
    rng = np.random.default_rng(20)
    image = WireImage(fd=fd)
    for _ in range(30):
        m = _random_measurement(rng)
        seen = image.measurement(m)
        decoded = _decoded_from_the_layout(m, fd)
        for field, prefix in CHANNEL_GROUPS.items():
            np.testing.assert_array_equal(getattr(seen, field), [decoded[f"{prefix}{n}"] for n in (1, 2, 3)])
        assert seen.rudder_angle_rad == decoded["RudderAngle"] and seen.rudder_rate_rad_s == decoded["RudderRate"]
        current = rng.uniform(-0.45, 0.45, 3)
        command = layout_carrier(FrameCodec(), "ValveCurrent1", fd=fd)
        sent = FrameCodec().encode_message(command, {f"ValveCurrent{n}": float(current[n - 1]) for n in (1, 2, 3)})
        got = FrameCodec().decode_message(sent).values
        assert got is not None
        np.testing.assert_array_equal(image.command(current), [got[f"ValveCurrent{n}"] for n in (1, 2, 3)])


def test_the_fd_image_differs_from_the_classic_one_in_the_positions_only() -> None:
    rng = np.random.default_rng(7)
    classic, fd = WireImage(), WireImage(fd=True)
    assert classic.position_resolution_m == pytest.approx(1e-6) and fd.position_resolution_m == pytest.approx(1e-7)
    m = _random_measurement(rng)
    a, b = classic.measurement(m), fd.measurement(m)
    for field in ("force_N", "pressure_Pa", "spool_m"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert np.all(np.abs(b.position_m - m.position_m) <= 0.5e-7 + 1e-15)
    assert np.abs(a.position_m - m.position_m).max() > 0.5e-7  # at 1 um steps (seeded draw)
    np.testing.assert_array_equal(classic.command(np.array([0.1, -0.2, 0.3])), fd.command(np.array([0.1, -0.2, 0.3])))


def test_layout_carrier_names_one_message_per_layout_and_refuses_unknown_signals() -> None:
    codec = FrameCodec()
    assert layout_carrier(codec, "Position2") == "FbPosition"
    assert layout_carrier(codec, "Position2", fd=True) == "FbForcePositionFd"
    assert layout_carrier(codec, "ValveCurrent3", fd=True) == "CmdCurrentFd"
    assert layout_carrier(codec, "RudderAngle", fd=True) == layout_carrier(codec, "RudderAngle") == "FbRudder"
    with pytest.raises(KeyError, match="carried by 0 messages"):
        layout_carrier(codec, "NoSuchSignal")


def test_hil_sim_fd_quantises_as_the_fd_layout_and_needs_wire(capsys: pytest.CaptureFixture[str]) -> None:
    assert hil_main(["sim", "--law", "paper-diag", "--duration", "0.05", "--fd"]) == 2
    assert "needs --wire" in capsys.readouterr().err
    peaks = {}
    for flags in ([], ["--fd"]):
        assert hil_main(["sim", "--law", "paper-diag", "--duration", "0.05", "--wire", *flags]) == 0
        out = capsys.readouterr().out
        line = next(x for x in out.splitlines() if x.startswith("peak_force_spread_N"))
        peaks[bool(flags)] = float(line.split()[1])
    assert all(math.isfinite(v) for v in peaks.values()) and peaks[True] != peaks[False]
