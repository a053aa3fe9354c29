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


def settings_for_law(name: str, overrides: Mapping[str, Any] | None = None) -> ControllerSettings:
    """Default settings for law ``name`` with ``overrides`` (strings or values) applied."""
    if name not in _FEATURES:
        raise UnknownLawError(f"unknown law {name!r}; known: {', '.join(LAW_NAMES)}")
    return ControllerSettings().with_overrides({**LAW_DEFAULTS.get(name, {}), **(overrides or {})})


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
