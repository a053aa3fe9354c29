"""One (scenario, law) of a campaign, set up once per worker process: the scenario, its resolved set-up, the design.

Shared by the batches (:mod:`hil.campaign.execute`) and the runs on the wire (bus faults, node kills, the
E2E flood), so every row of a campaign runs the same design.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import lru_cache
from typing import Any


@dataclass(frozen=True)
class RigSetup:
    """What every run of one (scenario, law) shares: the scenario, its resolved set-up and the checked design."""

    scenario: Any  # hil.scenario.Scenario, duration as the campaign runs it
    sim: Any  # hil.sim.SimSetup
    design: Any  # ControllerDesign, or None when refused
    refused: str | None


@lru_cache(maxsize=64)
def rig_setup(scenario_ref: str, law: str, duration_s: float | None) -> RigSetup:
    """Scenario, resolved setup and checked design of one (scenario, law): once per worker process."""
    from hil.control.design import DesignError
    from hil.control.registry import design_law, settings_for_law
    from hil.scenario import load_scenario
    from hil.sim import resolve_scenario

    sc = load_scenario(scenario_ref)
    if duration_s is not None:
        sc = dataclasses.replace(sc, duration_s=duration_s)
    sim = resolve_scenario(sc)
    try:
        design = design_law(law, sim.params, sim.control_period_s, settings_for_law(law, sim.law_settings)).design
    except DesignError as exc:
        return RigSetup(sc, sim, None, f"design refused: {exc}")
    return RigSetup(sc, sim, design, None)


__all__ = ["RigSetup", "rig_setup"]
