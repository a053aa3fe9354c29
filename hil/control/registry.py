"""Control laws by name, so every comparison is one flag, and the name says whose law it is.

``none``            each channel on its own modal controller (observer + ``K`` + feed-forward)
``paper``           the paper's law (24) as written: scalar ``k`` (``k_s``), ``sign`` with a
                    boundary layer, exact ``eta_n``
``paper-diag``      the paper's law with its diagonal ``k = diag(k_i)`` read per state: the
                    best such ``k`` the coupled check accepts (docs/controller.md, the search)
``deflection``      ours: the paper's law with ``k`` on the attachment deflection ``x - r theta``
``force-eq``        ours: modal controller + PI force equalisation on ``F_n - mean(F)``
``paper+force-eq``  the paper's law as written + force equalisation
``lqr``             the coupled peer: discrete LQR on the three-channel plant with a Kalman
                    estimator, designed for the command latency (:mod:`hil.control.lqr`)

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
from hil.control.lqr import LqrLaw
from hil.control.lqr import design_arrays as lqr_design_arrays
from hil.control.settings import ControllerSettings
from hil.params import RigParameters

# name -> (sync term, force equalisation); lqr is its own class.
_FEATURES: dict[str, tuple[bool, bool]] = {
    "none": (False, False),
    "paper": (True, False),
    "paper-diag": (True, False),
    "deflection": (True, False),
    "force-eq": (False, True),
    "paper+force-eq": (True, True),
    "lqr": (False, False),
}
LAW_NAMES: tuple[str, ...] = tuple(_FEATURES)

PAPER_K_S = 10.0
"""The scalar ``k`` of ``paper``: any value gives the same currents inside the boundary layer
(``k`` cancels, docs/controller.md), so it is one plain value, not a tuned one."""

PAPER_DIAG_K: tuple[float, ...] = (0.0, 0.0, 475.0, 0.0, 0.0, 0.0)
"""``paper-diag``'s ``k = diag(...)`` (state order theta, theta_dot, x, x_dot, p, spool): the
smallest peak spread among the diagonals the coupled check accepts at the default latency at
1, 2 and 5 ms (the search of docs/controller.md s. 5b; ``tests/control/test_law_defaults.py``
re-checks that the next step of the grid is refused)."""

DEFLECTION_K = 475.0
"""``deflection``'s ``k_deflection`` (ours): the largest value of the same grid the check accepts."""

LAW_DEFAULTS: dict[str, dict[str, Any]] = {
    "none": {"k_s": 0.0},
    "paper": {"k_s": PAPER_K_S},
    "paper-diag": {"k_per_state": PAPER_DIAG_K},
    "deflection": {"k_deflection": DEFLECTION_K},
    "force-eq": {},
    "paper+force-eq": {"k_s": PAPER_K_S},
    "lqr": {},
}
"""Per-law defaults under the user's overrides, all designed and checked for the default
command latency (:data:`hil.params.DEFAULT_COMMAND_LATENCY_S`)."""

LAW_LABELS: dict[str, str] = {
    "none": "no synchronisation (baseline)",
    "paper": "the paper's law as written (scalar k)",
    "paper-diag": "the paper's law, diagonal k per state",
    "deflection": "ours: the paper's law with k on the deflection x - r theta",
    "force-eq": "ours: modal controller + PI force equalisation",
    "paper+force-eq": "the paper's law as written + our force equalisation",
    "lqr": "coupled peer: LQR + Kalman estimator on the 3-channel plant",
}
"""Whose law each name is, for reports."""


def settings_for_law(name: str, overrides: Mapping[str, Any] | None = None) -> ControllerSettings:
    """Default settings for law ``name`` (:data:`LAW_DEFAULTS`) with ``overrides`` (strings or values) applied."""
    _features(name)
    overrides = dict(overrides or {})
    defaults = dict(LAW_DEFAULTS.get(name, {}))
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
    if name == "lqr":
        if not design.law_arrays:  # a design from build_design alone: the lqr gains are designed here
            design = dataclasses.replace(design, law_arrays=lqr_design_arrays(design))
        return LqrLaw(design, name)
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
    if name == "lqr":
        design = dataclasses.replace(design, law_arrays=lqr_design_arrays(design))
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
