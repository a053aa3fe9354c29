"""Control laws by name, so every comparison is one flag.

``none``            each channel on its own modal controller (observer + ``K`` + feed-forward)
``paper``           the seed's adaptive synchronisation law (24), exact ``eta_n``
``force-eq``        modal controller + PI force equalisation on ``F_n - mean(F)``
``paper+force-eq``  both terms

:func:`design_law` is the one way to get a law to run: it designs, checks the coupled loop
of *that* law (:mod:`hil.control.check`) and returns the checked design and the law
together (:class:`DesignedLaw`); :func:`saved_law` does the same from a design file
(:mod:`hil.control.design_file`, no scipy). :func:`make_law` builds a law on a design and
refuses a design that was checked for another law.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

from hil.control.check import LawFactory, check_design
from hil.control.design import ControllerDesign, DesignError, build_design
from hil.control.design_file import load_design
from hil.control.laws import ControlLaw
from hil.control.settings import ControllerSettings
from hil.params import RigParameters

# name -> (sync term, force equalisation)
_FEATURES: dict[str, tuple[bool, bool]] = {
    "none": (False, False),
    "paper": (True, False),
    "force-eq": (False, True),
    "paper+force-eq": (True, True),
}
LAW_NAMES: tuple[str, ...] = tuple(_FEATURES)

# Per-law defaults under the user's overrides. In the combination the paper term
# already feeds back the position sync error (a force-fight measure, F = K (x - r theta)),
# so force equalisation adds only its integral (static spreads, sensor biases).
LAW_DEFAULTS: dict[str, dict[str, Any]] = {
    "paper+force-eq": {"kp_force": 0.0, "ki_force": 1e-3},
}


REALTIME_DEFAULTS: dict[str, dict[str, Any]] = {
    "paper": {"k_deflection": 250.0},
    "force-eq": {"kp_force": 0.5e-5, "ki_force": 2e-4},
    "paper+force-eq": {"k_deflection": 250.0, "ki_force": 2e-4},
}
"""Defaults when the coupled check includes one period of transport delay (a realtime rig).

Measured: with the zero-delay defaults a realtime loop ran into a 50-75 kN force-fight limit
cycle (paper, force-eq, paper+force-eq) while the rudder angle stayed on command; the
delay-aware check refuses those gains, and accepts these (slowest coupled pole about -22 to
-30 1/s at 1 ms)."""


def settings_for_law(name: str, overrides: Mapping[str, Any] | None = None) -> ControllerSettings:
    """Default settings for law ``name`` with ``overrides`` (strings or values) applied.

    With ``transport_delay_ticks = 1`` among the overrides the realtime defaults
    (:data:`REALTIME_DEFAULTS`) replace the zero-delay ones; explicit overrides still win.
    """
    _features(name)
    overrides = dict(overrides or {})
    defaults = dict(LAW_DEFAULTS.get(name, {}))
    if str(overrides.get("transport_delay_ticks", "0")).strip() in ("1", "1.0"):
        defaults.update(REALTIME_DEFAULTS.get(name, {}))
    return ControllerSettings().with_overrides({**defaults, **overrides})


class UnknownLawError(KeyError):
    """A law name that is not in the registry."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "unknown law"


def _features(name: str) -> tuple[bool, bool]:
    try:
        return _FEATURES[name]
    except KeyError:
        raise UnknownLawError(f"unknown law {name!r}; known: {', '.join(LAW_NAMES)}") from None


def _build(name: str, design: ControllerDesign) -> ControlLaw:
    sync, force_eq = _FEATURES[name]
    return ControlLaw(design, name, sync=sync, force_eq=force_eq)


def law_factory(name: str) -> LawFactory:
    """``design -> ControlLaw`` for the law ``name`` (what :mod:`hil.control.check` probes).

    Raises
    ------
    UnknownLawError
        If ``name`` is not one of :data:`LAW_NAMES`.
    """
    _features(name)
    return functools.partial(_build, name)


def make_law(name: str, design: ControllerDesign) -> ControlLaw:
    """Build the law ``name`` on ``design`` (a law of its own for each call: laws keep state).

    Raises
    ------
    UnknownLawError
        If ``name`` is not one of :data:`LAW_NAMES`.
    DesignError
        If ``design`` was checked for another law (:attr:`ControllerDesign.law_name`).
    """
    _features(name)
    if design.law_name is not None and design.law_name != name:
        raise DesignError(f"the design was checked for law {design.law_name!r}, not {name!r}")
    return _build(name, design)


class DesignedLaw(NamedTuple):
    """A checked design and the law it was checked for."""

    design: ControllerDesign
    law: ControlLaw


def design_law(
    name: str, params: RigParameters, period_s: float, settings: ControllerSettings | None = None
) -> DesignedLaw:
    """Design for law ``name``, check its coupled closed loop, and build it.

    Parameters
    ----------
    name : str
        One of :data:`LAW_NAMES`.
    params : RigParameters
        The rig (design model: the mean channel; the check: every channel's own parameters).
    period_s : float
        Control period [s].
    settings : ControllerSettings, optional
        Gains and poles (default: :func:`settings_for_law` of ``name``).

    Raises
    ------
    UnknownLawError
        If ``name`` is not a law.
    DesignError
        If the design fails or the coupled loop of this law is unstable or lacks the margin.
    """
    factory = law_factory(name)
    design = build_design(params, period_s, settings if settings is not None else settings_for_law(name))
    checked = dataclasses.replace(design, coupled=check_design(design, factory), law_name=name)
    return DesignedLaw(checked, factory(checked))


def saved_law(
    path: Path, name: str, params: RigParameters, period_s: float, settings: ControllerSettings
) -> DesignedLaw:
    """The law ``name`` on the checked design saved in ``path`` (no scipy, no design computed).

    Raises
    ------
    UnknownLawError
        If ``name`` is not a law.
    DesignFileError
        If the file is malformed, truncated, of another format version, or does not match
        ``name``, ``settings``, ``period_s`` and ``params``.
    """
    factory = law_factory(name)
    design = load_design(path, law_name=name, params=params, period_s=period_s, settings=settings)
    return DesignedLaw(design, factory(design))
