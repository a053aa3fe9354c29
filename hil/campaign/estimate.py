"""``hil campaign plan``'s estimate: a short probe batch per scenario, timed here, scaled to the campaign."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

from hil.campaign.execute import run_batch_spec
from hil.campaign.plan import Plan


@dataclass(frozen=True)
class Estimate:
    """Predicted cost of a plan from a short calibration run on this machine.

    Attributes
    ----------
    s_per_rig_s : float
        Wall seconds per simulated rig-second, serial, measured (batch of ``n_rigs``).
    serial_s : float
        Predicted serial wall time [s].
    """

    s_per_rig_s: float
    serial_s: float
    calibration_rigs: int

    def on_workers(self, n: int) -> float:
        """Predicted wall time on ``n`` workers, assuming perfect balance [s]."""
        return self.serial_s / max(n, 1)


def estimate(plan: Plan, calibration_duration_s: float = 0.05, probe_rigs: int | None = None) -> Estimate:
    """Time a short probe batch per scenario (runs spread over its fault cases) and scale by the rig-seconds.

    The probe runs the scenario's first law; laws differ little in cost (the plant and the
    per-rig loop dominate), sensor models and faults more, hence the spread over fault cases.
    """
    # a probe of the batch's own size: the plant's per-step cost is shared by the rigs of a batch
    probe_rigs = probe_rigs or min(plan.campaign.batch_size, 64)
    total = 0.0
    n_probed = 0
    for ref in plan.campaign.scenarios:
        batches = [b for b in plan.batches if b.scenario_ref == ref]
        runs = [r for b in batches if b.law == batches[0].law for r in b.runs]
        step = max(1, len(runs) // probe_rigs)
        probe = dataclasses.replace(
            batches[0], runs=tuple(runs[::step][:probe_rigs]), duration_s=calibration_duration_s
        )
        run_batch_spec(probe)  # warm: design, imports, caches
        t0 = time.perf_counter()
        run_batch_spec(probe)
        per = (time.perf_counter() - t0) / (len(probe.runs) * calibration_duration_s)
        n_probed += len(probe.runs)
        duration = batches[0].duration_s or load_duration(ref)
        total += per * duration * sum(len(b.runs) for b in batches)
    rig_s = plan.rig_seconds()
    return Estimate(total / rig_s if rig_s > 0 else 0.0, total, n_probed)


def load_duration(ref: str) -> float:
    """The scenario's own duration [s]."""
    from hil.scenario import load_scenario

    return float(load_scenario(ref).duration_s)


__all__ = ["Estimate", "estimate", "load_duration"]
