"""Reference generators."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import pytest

from hil.reference import Chirp, Ramp, ReferenceSpecError, Sine, Step, from_command, load_csv_profile


def test_generators() -> None:
    assert Step(0.05, 0.1)(0.05) == 0.0 and Step(0.05, 0.1)(0.1) == 0.05
    assert Ramp(0.1, 0.0, 0.05)(0.2) == pytest.approx(0.02)
    assert Ramp(0.1, 0.0, 0.05)(2.0) == pytest.approx(0.05)
    assert Sine(0.02, 5.0)(0.05) == pytest.approx(0.02 * math.sin(2 * math.pi * 0.25))
    c = Chirp(0.01, 1.0, 11.0, 1.0)
    assert c(0.5) == pytest.approx(0.01 * math.sin(2 * math.pi * (0.5 + 0.5 * 10 * 0.25)))


def test_csv_profile(tmp_path: Path) -> None:
    p = tmp_path / "ref.csv"
    p.write_text("t,theta_ref\n0,0\n1,0.1\n")
    prof = load_csv_profile(p)
    assert prof(0.5) == pytest.approx(0.05) and prof(3.0) == pytest.approx(0.1)
    assert from_command(SimpleNamespace(kind="csv", path=str(p)))(0.25) == pytest.approx(0.025)
    bad = tmp_path / "bad.csv"
    bad.write_text("t,theta_ref\n0,0\n0,1\n")
    with pytest.raises(ReferenceSpecError, match="strictly increasing"):
        load_csv_profile(bad)


def test_from_command_rejects_unknown_kind() -> None:
    with pytest.raises(ReferenceSpecError, match="unknown command kind"):
        from_command(SimpleNamespace(kind="square"))
