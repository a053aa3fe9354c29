"""Rudder-angle reference generators: step, ramp, sine, chirp, CSV profile.

Each generator is a frozen dataclass with ``__call__(t_s) -> theta_ref_rad``;
:func:`from_command` builds one from a scenario's command spec.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from hil.arrays import FloatArray


class ReferenceSpecError(ValueError):
    """An invalid reference specification (bad kind, parameter or CSV profile)."""


class Reference(Protocol):
    """Anything that maps time [s] to a commanded rudder angle [rad]."""

    def __call__(self, t_s: float) -> float: ...


@dataclass(frozen=True)
class Step:
    """``amplitude_rad`` from ``start_s`` on, 0 before."""

    amplitude_rad: float
    start_s: float = 0.0

    def __call__(self, t_s: float) -> float:
        return self.amplitude_rad if t_s >= self.start_s else 0.0


@dataclass(frozen=True)
class Ramp:
    """Ramp at ``rate_rad_s`` from ``start_s``, held at ``amplitude_rad`` (its sign ignored) once reached."""

    rate_rad_s: float
    start_s: float = 0.0
    amplitude_rad: float | None = None

    def __call__(self, t_s: float) -> float:
        value = self.rate_rad_s * max(0.0, t_s - self.start_s)
        if self.amplitude_rad is not None:
            cap = abs(self.amplitude_rad)
            value = min(max(value, -cap), cap)
        return value


@dataclass(frozen=True)
class Sine:
    """``amplitude_rad sin(2 pi f (t - start_s))`` after ``start_s``."""

    amplitude_rad: float
    frequency_hz: float
    start_s: float = 0.0

    def __call__(self, t_s: float) -> float:
        if t_s < self.start_s:
            return 0.0
        return self.amplitude_rad * math.sin(2.0 * math.pi * self.frequency_hz * (t_s - self.start_s))


@dataclass(frozen=True)
class Chirp:
    """Linear chirp from ``f0_hz`` to ``f1_hz`` over ``duration_s`` after ``start_s`` (then held at f1)."""

    amplitude_rad: float
    f0_hz: float
    f1_hz: float
    duration_s: float
    start_s: float = 0.0

    def __post_init__(self) -> None:
        if not self.duration_s > 0.0:
            raise ReferenceSpecError(f"chirp duration_s must be > 0, got {self.duration_s}")

    def __call__(self, t_s: float) -> float:
        tau = t_s - self.start_s
        if tau < 0.0:
            return 0.0
        k = (self.f1_hz - self.f0_hz) / self.duration_s
        if tau <= self.duration_s:
            phase = 2.0 * math.pi * (self.f0_hz * tau + 0.5 * k * tau * tau)
        else:
            end = self.f0_hz * self.duration_s + 0.5 * k * self.duration_s**2
            phase = 2.0 * math.pi * (end + self.f1_hz * (tau - self.duration_s))
        return self.amplitude_rad * math.sin(phase)


@dataclass(frozen=True)
class Profile:
    """Piecewise-linear profile from samples (held at the ends)."""

    t_s: FloatArray
    theta_rad: FloatArray

    def __call__(self, t_s: float) -> float:
        return float(np.interp(t_s, self.t_s, self.theta_rad))


def load_csv_profile(path: str | Path) -> Profile:
    """Read a CSV with a header; time column ``t`` or ``t_s`` [s], angle ``theta_ref`` or ``theta_rad`` [rad].

    Without those names the first two columns are used.

    Raises
    ------
    ReferenceSpecError
        Missing file, non-numeric value, fewer than one row, or time not increasing.
    """
    p = Path(path)
    try:
        with p.open(newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise ReferenceSpecError(f"{p}: cannot read reference profile: {exc}") from exc
    if len(rows) < 2:
        raise ReferenceSpecError(f"{p}: reference profile needs a header and at least one row")
    header = [h.strip() for h in rows[0]]
    it = next((header.index(n) for n in ("t", "t_s") if n in header), 0)
    iv = next((header.index(n) for n in ("theta_ref", "theta_rad") if n in header), 1)
    t, v = [], []
    for line_no, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        try:
            t.append(float(row[it]))
            v.append(float(row[iv]))
        except (ValueError, IndexError) as exc:
            raise ReferenceSpecError(f"{p}:{line_no}: bad reference row {row!r}: {exc}") from exc
    ta = np.asarray(t)
    if np.any(np.diff(ta) <= 0.0):
        raise ReferenceSpecError(f"{p}: column t must be strictly increasing")
    return Profile(ta, np.asarray(v))


@dataclass(frozen=True)
class Offset:
    """``base(t) + offset_rad``."""

    base: Reference
    offset_rad: float

    def __call__(self, t_s: float) -> float:
        return self.base(t_s) + self.offset_rad


def from_command(command: Any, duration_s: float | None = None) -> Reference:
    """Build a reference from a scenario command spec (``hil.scenario.CommandSpec``).

    Uses ``kind``, ``amplitude_rad``, ``start_s``, ``offset_rad``, ``rate_rad_s``,
    ``frequency_hz``, ``f0_hz``, ``f1_hz``, ``sweep_s`` (chirp; default: to the end
    of the run) and ``path`` (csv).

    Raises
    ------
    ReferenceSpecError
        Unknown ``kind`` or missing parameter.
    """
    kind = getattr(command, "kind", None)

    def get(name: str, default: Any = None) -> Any:
        value = getattr(command, name, default)
        if value is None:
            value = default
        if value is None:
            raise ReferenceSpecError(f"command kind {kind!r} needs {name}")
        return value

    base = _base_reference(command, kind, get, duration_s)
    offset = float(getattr(command, "offset_rad", 0.0) or 0.0)
    return Offset(base, offset) if offset else base


def _base_reference(command: Any, kind: Any, get: Any, duration_s: float | None) -> Reference:
    start = float(get("start_s", 0.0))
    if kind == "step":
        return Step(float(get("amplitude_rad")), start)
    if kind == "ramp":
        amp = getattr(command, "amplitude_rad", None)
        return Ramp(float(get("rate_rad_s")), start, None if amp is None else float(amp))
    if kind == "sine":
        return Sine(float(get("amplitude_rad")), float(get("frequency_hz")), start)
    if kind == "chirp":
        sweep = getattr(command, "sweep_s", None)
        if sweep is None:
            if duration_s is None:
                raise ReferenceSpecError("chirp needs sweep_s or the run duration")
            sweep = float(duration_s) - start
        return Chirp(float(get("amplitude_rad")), float(get("f0_hz")), float(get("f1_hz")), float(sweep), start)
    if kind == "csv":
        return load_csv_profile(get("path"))
    raise ReferenceSpecError(f"unknown command kind {kind!r} (step, ramp, sine, chirp, csv)")
