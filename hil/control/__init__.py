"""Control laws for the triple-redundant rudder (pure numpy, no I/O, no CAN).

Modules, one concept each:

``model``      linearised per-channel model (7) and the coupled 3-channel plant, exact ZOH
``modal``      pole placement on scaled states (modal controller ``K``)
``observer``   state observer (the paper's ``G``), discrete current-estimator form
``lyapunov``   Lyapunov matrix ``P`` of (13)
``sync_law``   the exact algebraic solution of law (24) for ``z_n`` (both readings of (14))
``settings``   ``ControllerSettings``: every gain and pole, with ``key=value`` overrides
``design``     ``ControllerDesign``: the gains, built once (scipy only inside ``build_design``)
``laws``       the law objects (``reset()`` / ``step(inputs) -> outputs``)
``lqr``        the coupled peer: discrete LQR + Kalman estimator on the three-channel plant
``check``      the coupled closed-loop check of a law (from a factory ``design -> law``)
``registry``   laws by name (``none``, ``paper``, ``paper-diag``, ``deflection``, ``force-eq``,
               ``paper+force-eq``, ``lqr``) and
               ``design_law``: the checked design and its law, together
``design_file`` a checked design saved to ``.npz`` and loaded without scipy
"""

from __future__ import annotations

from hil.control.check import check_coupled, check_design
from hil.control.design import ControllerDesign, DesignError, build_design
from hil.control.laws import ControlLaw, LawInputs, LawOutputs
from hil.control.registry import LAW_NAMES, DesignedLaw, design_law, make_law
from hil.control.settings import ControllerSettings, SettingsError

__all__ = [
    "LAW_NAMES",
    "ControlLaw",
    "ControllerDesign",
    "ControllerSettings",
    "DesignError",
    "DesignedLaw",
    "LawInputs",
    "LawOutputs",
    "SettingsError",
    "build_design",
    "check_coupled",
    "check_design",
    "design_law",
    "make_law",
]
