"""Control laws by name, so every comparison is one flag.

``none``            each channel on its own modal controller (observer + ``K`` + feed-forward)
``paper``           the seed's adaptive synchronisation law (24), exact ``eta_n``
``force-eq``        modal controller + PI force equalisation on ``F_n - mean(F)``
``paper+force-eq``  both terms
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from hil.control.design import ControllerDesign
from hil.control.laws import ControlLaw
from hil.control.settings import ControllerSettings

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
    if name not in _FEATURES:
        raise UnknownLawError(f"unknown law {name!r}; known: {', '.join(LAW_NAMES)}")
    overrides = dict(overrides or {})
    defaults = dict(LAW_DEFAULTS.get(name, {}))
    if str(overrides.get("transport_delay_ticks", "0")).strip() in ("1", "1.0"):
        defaults.update(REALTIME_DEFAULTS.get(name, {}))
    return ControllerSettings().with_overrides({**defaults, **overrides})


class UnknownLawError(KeyError):
    """A law name that is not in the registry."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "unknown law"


def make_law(name: str, design: ControllerDesign) -> ControlLaw:
    """Build the law ``name`` on ``design``.

    Raises
    ------
    UnknownLawError
        If ``name`` is not one of :data:`LAW_NAMES`.
    """
    try:
        sync, force_eq = _FEATURES[name]
    except KeyError:
        raise UnknownLawError(f"unknown law {name!r}; known: {', '.join(LAW_NAMES)}") from None
    return ControlLaw(design, name, sync=sync, force_eq=force_eq)
