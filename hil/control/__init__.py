"""Control laws for the triple-redundant rudder (pure numpy, no I/O, no CAN).

Modules, one concept each:

``model``      linearised per-channel model (7) and the coupled 3-channel plant, exact ZOH
``modal``      pole placement on scaled states (modal controller ``K``)
``observer``   state observer (the paper's ``G``), discrete current-estimator form
``lyapunov``   Lyapunov matrix ``P`` of (13)
``sync_law``   the exact algebraic solution of law (24) for ``z_n`` (both readings of (14))
``settings``   ``ControllerSettings``: every gain and pole, with ``key=value`` overrides
``design``     ``ControllerDesign`` (built once) and the coupled closed-loop check
``laws``       the law objects (``reset()`` / ``step(inputs) -> outputs``)
``registry``   laws by name: ``none``, ``force-eq``, ``paper``, ``paper+force-eq``, ...
"""

from __future__ import annotations

from hil.control.design import ControllerDesign, DesignError, build_design, check_coupled
from hil.control.laws import ControlLaw, LawInputs, LawOutputs
from hil.control.registry import LAW_NAMES, make_law
from hil.control.settings import ControllerSettings, SettingsError

__all__ = [
    "LAW_NAMES",
    "ControlLaw",
    "ControllerDesign",
    "ControllerSettings",
    "DesignError",
    "LawInputs",
    "LawOutputs",
    "SettingsError",
    "build_design",
    "check_coupled",
    "make_law",
]
