"""The plan of a campaign: every run of the product, its run key, and the batches (tasks).

A run is one rig (scenario, law, parameter draw, fault case, seed).  Everything a run
uses is a pure function of its coordinates, never of the batch it lands in or of the
machine that runs it:

* the rig's parameters: ``numpy.random.default_rng([seed, draw])`` around the scenario's
  own channels (the same rig for every law and every fault case: paired comparisons);
* the fault's drawn magnitudes: ``default_rng([seed, draw, crc32(fault name)])``;
* the sensor-noise seed of the scenario's sensor model: from ``[seed, draw]``.

Runs of one (scenario, law) share a controller design (for the scenario's nominal rig,
as in :mod:`hil.analysis.montecarlo`) and are cut into batches of ``batch_size`` rigs in
plan order; the batches are the same whichever executor runs them, so serial, local
cluster and external scheduler step exactly the same :class:`~plant_emulator.batch.BatchPlant`
groups and give the same bits.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from hil.campaign.model import Campaign, FaultCase, Tolerance
from hil.params import N_CHANNELS, RigParameters

KEY_SEPARATOR = "/"


def run_key(scenario: str, law: str, fault: str, seed: int, draw: int) -> str:
    """The run's identity in the results: ``scenario/law/fault/s<seed>/d<draw>``."""
    return KEY_SEPARATOR.join((scenario, law, fault, f"s{seed}", f"d{draw}"))


@dataclass(frozen=True)
class RunSpec:
    """One run, fully resolved.

    Attributes
    ----------
    key : str
        :func:`run_key`.
    params : RigParameters
        The drawn rig.
    fault_table : dict
        The drawn scenario ``[[fault]]`` table (channel 1-based), empty for ``none``.
    sensor_seed : int
        Seed of the scenario's sensor model for this run.
    """

    key: str
    scenario: str
    law: str
    fault: str
    fault_kind: str
    seed: int
    draw: int
    params: RigParameters
    fault_table: Mapping[str, Any]
    sensor_seed: int


@dataclass(frozen=True)
class BatchSpec:
    """One task: runs of one (scenario, law), stepped together in one BatchPlant."""

    index: int
    scenario: str
    scenario_ref: str
    law: str
    duration_s: float | None
    criteria: Mapping[str, float | bool]
    runs: tuple[RunSpec, ...]


def _apply(value: float, tol: Tolerance, rng: np.random.Generator) -> float:
    u = rng.uniform(-1.0, 1.0) if tol.dist == "uniform" else rng.standard_normal()
    return float(value * (1.0 + tol.rel * u))


def draw_rig(base: RigParameters, campaign: Campaign, seed: int, draw: int) -> RigParameters:
    """The rig of ``(seed, draw)``: each toleranced field of each channel, then of the rudder, drawn in turn.

    Normal draws are clipped at 1e-3 of the nominal value so that parameters stay > 0.
    """
    if not campaign.channel_tolerances and not campaign.rudder_tolerances:
        return base
    rng = np.random.default_rng([seed, draw])
    channels = []
    for ch in base.channels:
        changes = {
            k: max(_apply(getattr(ch, k), tol, rng), 1e-3 * getattr(ch, k))
            for k, tol in campaign.channel_tolerances.items()
        }
        channels.append(dataclasses.replace(ch, **changes))
    rud = base.rudder
    r_changes = {
        k: max(_apply(getattr(rud, k), tol, rng), 1e-3 * getattr(rud, k))
        for k, tol in campaign.rudder_tolerances.items()
    }
    return RigParameters(channels=tuple(channels), rudder=dataclasses.replace(rud, **r_changes))


def draw_fault(case: FaultCase, seed: int, draw: int) -> dict[str, Any]:
    """The scenario ``[[fault]]`` table of ``case`` for ``(seed, draw)`` (ranges drawn uniformly, in key order)."""
    if case.kind == "none":
        return dict(case.fixed)  # at most the window its costs are measured over (no fault)
    table: dict[str, Any] = {"kind": case.kind, **case.fixed}
    if case.ranges:
        rng = np.random.default_rng([seed, draw, case.stream])
        for k in sorted(case.ranges):
            lo, hi = case.ranges[k]
            table[k] = float(rng.uniform(lo, hi))
    return table


def sensor_seed(seed: int, draw: int) -> int:
    """Seed of the sensor model's noise for ``(seed, draw)`` (a 32-bit int from a SeedSequence)."""
    return int(np.random.SeedSequence([seed, draw, 0x5E5]).generate_state(1)[0])


def scenario_label(ref: str) -> str:
    """Short name of a scenario reference (the file stem for paths)."""
    from pathlib import Path

    return Path(ref).stem if ("/" in ref or ref.endswith(".toml")) else ref


@dataclass(frozen=True)
class Plan:
    """All batches of a campaign, in order."""

    campaign: Campaign
    batches: tuple[BatchSpec, ...]

    @property
    def n_runs(self) -> int:
        return sum(len(b.runs) for b in self.batches)

    def runs(self) -> Iterator[RunSpec]:
        for b in self.batches:
            yield from b.runs

    def rig_seconds(self) -> float:
        """Simulated rig time of the whole campaign [s]."""
        from hil.scenario import load_scenario

        total = 0.0
        durations: dict[str, float] = {}
        for b in self.batches:
            if b.scenario_ref not in durations:
                durations[b.scenario_ref] = b.duration_s or load_scenario(b.scenario_ref).duration_s
            total += durations[b.scenario_ref] * len(b.runs)
        return total


def build_plan(campaign: Campaign) -> Plan:
    """Every run of ``campaign``, cut into batches (see the module docstring)."""
    from hil.scenario import load_scenario

    labels = [scenario_label(s) for s in campaign.scenarios]
    for i, lab in enumerate(labels):
        if lab in labels[:i]:
            from hil.campaign.model import CampaignError

            raise CampaignError(campaign.source, f"scenarios[{i + 1}]", f"two scenarios are both named {lab!r}")
    batches: list[BatchSpec] = []
    for ref, label in zip(campaign.scenarios, labels, strict=True):
        base = load_scenario(ref).params
        rigs = {(s, d): draw_rig(base, campaign, s, d) for s in campaign.seeds for d in range(campaign.draws)}
        for law in campaign.laws:
            runs = [
                RunSpec(
                    key=run_key(label, law, case.name, s, d),
                    scenario=label,
                    law=law,
                    fault=case.name,
                    fault_kind=case.kind,
                    seed=s,
                    draw=d,
                    params=rigs[(s, d)],
                    fault_table=draw_fault(case, s, d),
                    sensor_seed=sensor_seed(s, d),
                )
                for case in campaign.faults
                for s in campaign.seeds
                for d in range(campaign.draws)
            ]
            for start in range(0, len(runs), campaign.batch_size):
                batches.append(
                    BatchSpec(
                        index=len(batches),
                        scenario=label,
                        scenario_ref=ref,
                        law=law,
                        duration_s=campaign.duration_s,
                        criteria=campaign.criteria,
                        runs=tuple(runs[start : start + campaign.batch_size]),
                    )
                )
    return Plan(campaign, tuple(batches))


__all__ = ["N_CHANNELS", "BatchSpec", "Plan", "RunSpec", "build_plan", "draw_rig", "run_key"]
