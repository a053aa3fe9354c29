"""The design file: ``hil design --save`` and ``hil controller --design`` (numpy only on load).

One checked design is saved once per module; every refusal is a fixture made from it
(another law, settings, period or rig on the command line; a file cut short, of another
version, missing a member, with a bad member or no metadata).
"""

from __future__ import annotations

import dataclasses
import io
import json
import re
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil.cli import main
from hil.control.design import ControllerDesign
from hil.control.design_file import FORMAT_VERSION, DesignFileError, load_design, save_design
from hil.control.laws import LawInputs
from hil.control.registry import design_law, saved_law, settings_for_law
from hil.control.settings import ControllerSettings
from hil.params import DEFAULT_COMMAND_LATENCY_S, RigParameters

PARAMS = RigParameters.paper()
PERIOD_S = 1e-3
SETTINGS = settings_for_law("paper", {"command_latency_s": 1e-3})


@pytest.fixture(scope="module")
def checked() -> ControllerDesign:
    return design_law("paper", PARAMS, PERIOD_S, SETTINGS).design


@pytest.fixture(scope="module")
def saved(checked: ControllerDesign, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("design") / "paper.npz"
    save_design(path, checked)
    return path


def _load(path: Path, **changes: object) -> ControllerDesign:
    kwargs: dict[str, object] = {"law_name": "paper", "params": PARAMS, "period_s": PERIOD_S, "settings": SETTINGS}
    kwargs.update(changes)
    return load_design(path, **kwargs)  # type: ignore[arg-type]


def _members(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as archive:
        return {name: archive[name] for name in archive.files}


def _write(path: Path, members: dict[str, np.ndarray]) -> Path:
    # Typed Any for savez's **kwds: its stubs type the keyword allow_pickle (bool) alongside the arrays.
    arrays: dict[str, Any] = dict(members)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    path.write_bytes(buffer.getvalue())
    return path


def _with_metadata(path: Path, out: Path, edit: Callable[[dict[str, object]], None]) -> Path:
    members = _members(path)
    meta = json.loads(members["metadata"].tobytes().decode())
    edit(meta)
    members["metadata"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    return _write(out, members)


def _drive(law: object, steps: int = 200) -> np.ndarray:
    """Currents [A] of ``steps`` ticks of a step command on made-up, consistent feedback."""
    inputs = LawInputs()
    currents = []
    for k in range(steps):
        inputs.theta_ref_rad = 0.05 if k > 10 else 0.0
        inputs.position_m[:] = 1e-4 * np.sin(0.01 * k) + np.array([0.0, 1e-6, -1e-6])
        inputs.force_N[:] = np.array([100.0, -50.0, -50.0]) * np.cos(0.02 * k)
        inputs.rudder_angle_rad = 1e-3 * np.sin(0.01 * k)
        currents.append(law.step(inputs).current_A.copy())  # type: ignore[attr-defined]
    return np.array(currents)


def test_a_saved_design_loads_as_it_was_and_runs_the_same_law(checked: ControllerDesign, saved: Path) -> None:
    loaded = _load(saved)
    assert loaded.law_name == "paper" and loaded.settings == checked.settings and loaded.h_A == checked.h_A
    for n, cd in checked.by_n_active.items():
        for f in dataclasses.fields(cd):
            a, b = getattr(cd, f.name), getattr(loaded.by_n_active[n], f.name)
            if isinstance(a, np.ndarray):
                np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(loaded.for_n(3).model.A, checked.for_n(3).model.A)
    assert [(c.active, c.operating_point, c.slowest_rad_s) for c in loaded.coupled] == [
        (c.active, c.operating_point, c.slowest_rad_s) for c in checked.coupled
    ]
    computed = design_law("paper", PARAMS, PERIOD_S, SETTINGS).law
    from_file = saved_law(saved, "paper", PARAMS, PERIOD_S, SETTINGS).law
    np.testing.assert_array_equal(_drive(from_file), _drive(computed))


def test_only_a_checked_design_is_saved(tmp_path: Path, checked: ControllerDesign) -> None:
    with pytest.raises(ValueError, match="only a checked design"):
        save_design(tmp_path / "x.npz", dataclasses.replace(checked, coupled=(), law_name=None))


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"law_name": "force-eq"}, "checked for law 'paper', not 'force-eq'"),
        ({"period_s": 2e-3}, "control period of 0.001 s, not 0.002 s"),
        (
            {"settings": settings_for_law("paper")},
            rf"settings differ .*command_latency_s \(file 0.001, command line {DEFAULT_COMMAND_LATENCY_S:g}\)",
        ),
        (
            {"settings": dataclasses.replace(SETTINGS, k_s=3.0)},
            r"settings differ .*k_s \(file 10.0, command line 3.0\)",
        ),
        ({"params": RigParameters.paper().with_channel(0, kqx=2.75)}, "other rig parameters"),
    ],
    ids=["law", "period", "delay", "gain", "rig"],
)
def test_a_design_for_another_set_up_is_refused(saved: Path, changes: dict[str, object], match: str) -> None:
    with pytest.raises(DesignFileError, match=match):
        _load(saved, **changes)


def _truncated(saved: Path, out: Path) -> Path:
    data = saved.read_bytes()
    out.write_bytes(data[: len(data) // 2])
    return out


def _other_version(saved: Path, out: Path) -> Path:
    return _with_metadata(saved, out, lambda m: m.update(format_version=FORMAT_VERSION + 1))


def _missing_member(saved: Path, out: Path) -> Path:
    members = _members(saved)
    del members["n2/K"]
    return _write(out, members)


def _wrong_shape(saved: Path, out: Path) -> Path:
    members = _members(saved)
    members["n3/A_d"] = members["n3/A_d"][:5]
    return _write(out, members)


def _not_finite(saved: Path, out: Path) -> Path:
    members = _members(saved)
    members["n1/M"] = members["n1/M"].copy()
    members["n1/M"][0, 0] = np.nan
    return _write(out, members)


def _no_metadata(saved: Path, out: Path) -> Path:
    members = _members(saved)
    del members["metadata"]
    return _write(out, members)


def _metadata_not_json(saved: Path, out: Path) -> Path:
    members = _members(saved)
    members["metadata"] = np.frombuffer(b"{not json", dtype=np.uint8)
    return _write(out, members)


def _corrupt_member(saved: Path, out: Path) -> Path:
    data = bytearray(saved.read_bytes())
    with zipfile.ZipFile(saved) as z:
        info = z.getinfo("n3/P_scaled.npy")
    start = info.header_offset + 30 + len(info.filename) + len(info.extra) + 200
    data[start : start + 8] = b"\x00" * 8 if data[start : start + 8] != b"\x00" * 8 else b"\xff" * 8
    out.write_bytes(bytes(data))
    return out


def _not_an_archive(saved: Path, out: Path) -> Path:
    out.write_text("law = paper\n")
    return out


def _pickled_member(saved: Path, out: Path) -> Path:
    members: dict[str, np.ndarray] = _members(saved)
    members["n1/K"] = np.array([{"K": 1}], dtype=object)
    return _write(out, members)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (_truncated, "not a readable design file"),
        (_not_an_archive, "not a readable design file"),
        (_corrupt_member, "not a readable design file"),
        (_pickled_member, "not a readable design file"),
        (_other_version, f"format version {FORMAT_VERSION + 1}, this hil reads {FORMAT_VERSION}"),
        (_no_metadata, "no metadata member"),
        (_metadata_not_json, "metadata is not JSON"),
        (_missing_member, "malformed design: .*'n2/K' missing"),
        (_wrong_shape, r"malformed design: .*'n3/A_d' has shape \(5, 6\), not \(6, 6\)"),
        (_not_finite, "malformed design: .*'n1/M' is not finite"),
    ],
    ids=lambda v: v.__name__.strip("_") if callable(v) else "",
)
def test_a_broken_file_is_refused(saved: Path, tmp_path: Path, make: Callable[[Path, Path], Path], match: str) -> None:
    path = make(saved, tmp_path / "broken.npz")
    with pytest.raises(DesignFileError, match=match):
        _load(path)


def test_a_missing_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(DesignFileError, match="not a readable design file"):
        _load(tmp_path / "none.npz")


# ------------------------------------------------------------------ command line


@pytest.fixture(scope="module")
def cli_saved(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("cli") / "paper.npz"
    assert main(["design", "--law", "paper", "--save", str(path)]) == 0
    return path


def test_hil_design_saves_what_the_controller_asks_for(cli_saved: Path) -> None:
    # one design for realtime and lockstep alike: both are checked for the rig's command latency
    design = _load(cli_saved, settings=settings_for_law("paper"))
    assert design.settings.command_latency_s == DEFAULT_COMMAND_LATENCY_S and len(design.coupled) == 14


def _controller_with_design(design: Path, run_dir: Path, *argv: str) -> int:
    """``hil controller --law paper --design DESIGN`` on an in-process bus with ``argv`` added; its exit code."""
    bus = ["-i", "virtual", "-c", "design-file-test"]
    return main(
        [
            "controller",
            *bus,
            "--law",
            "paper",
            "--rerun",
            "none",
            "--run-dir",
            str(run_dir),
            "--design",
            str(design),
            *argv,
        ]
    )


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--law", "none"], "checked for law 'paper', not 'none'"),
        (
            ["--set", "command_latency_s=0.001"],
            rf"command_latency_s \(file {DEFAULT_COMMAND_LATENCY_S:g}, command line 0.001\)",
        ),
        (["--period", "0.002"], "control period"),
        (["--scenario", "tolerances"], "other rig parameters"),
        (["--set", "k_s=3"], "settings differ"),
    ],
    ids=["law", "latency", "period", "scenario", "setting"],
)
def test_hil_controller_refuses_a_design_file_that_does_not_match_in_one_line(
    cli_saved: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], match: str
) -> None:
    code = _controller_with_design(cli_saved, tmp_path, *argv)
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"hil controller: --design {cli_saved}: ")
    assert re.search(match, err), err


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (_truncated, "not a readable design file"),
        (_other_version, "format version"),
        (_missing_member, "malformed design"),
        (_metadata_not_json, "metadata is not JSON"),
    ],
    ids=["truncated", "version", "member", "metadata"],
)
def test_hil_controller_refuses_a_broken_design_file_in_one_line(
    cli_saved: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    make: Callable[[Path, Path], Path],
    match: str,
) -> None:
    broken = make(cli_saved, tmp_path / "broken.npz")
    code = _controller_with_design(broken, tmp_path)
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"hil controller: --design {broken}: ") and match in err, err


def test_settings_record_keeps_complex_poles_exactly() -> None:
    from hil.control.design_file import settings_record

    record = json.loads(json.dumps(settings_record(ControllerSettings())))
    assert record["observer_poles_rad_s"][2] == [-1000.0, 1000.0]
    assert record == settings_record(ControllerSettings())


def test_the_lqr_design_round_trips_with_its_own_arrays(tmp_path: Path) -> None:
    settings = settings_for_law("lqr")
    checked = design_law("lqr", PARAMS, PERIOD_S, settings)
    path = tmp_path / "lqr.npz"
    save_design(path, checked.design)
    from_file = saved_law(path, "lqr", PARAMS, PERIOD_S, settings)
    assert sorted(from_file.design.law_arrays) == sorted(checked.design.law_arrays)
    np.testing.assert_array_equal(_drive(from_file.law), _drive(checked.law))
    # a file missing one of the law's arrays is refused, not run with a gap
    members = _members(path)
    del members["law/p7/K"]
    with pytest.raises(DesignFileError, match=r"malformed design: .member 'law/p7/K' missing"):
        load_design(
            _write(tmp_path / "cut.npz", members), law_name="lqr", params=PARAMS, period_s=PERIOD_S, settings=settings
        )
