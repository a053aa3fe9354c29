"""Running a campaign's batches: in process, on a local Dask cluster, or on an existing scheduler.

One batch is one task: :func:`run_batch_spec` steps its fault-free rigs together through
:func:`hil.analysis.montecarlo.run_batch` (one :class:`~plant_emulator.batch.BatchPlant`,
the law per rig), runs each rig with a fault alone in :func:`hil.sim.run_closed_loop` (the
rig's health monitor acts there), and returns one row per run.  Tasks only compute; the client writes the
rows (:class:`hil.campaign.results.ResultsWriter`) as each task finishes, so the workers
need no shared disk.  Dask re-runs a task whose worker died (up to its
``distributed.scheduler.allowed-failures``); the writer is idempotent per run key, so a
retried batch neither loses nor duplicates a row.
"""

from __future__ import annotations

import importlib
import math
import sys
import time
import uuid
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from hil.analysis.montecarlo import rig_stable, run_batch
from hil.campaign.model import HEALTH_METRIC_NAMES, METRIC_NAMES, RESULT_METRIC_NAMES, Campaign, CampaignError
from hil.campaign.plan import BatchSpec, Plan, RunSpec, build_plan
from hil.campaign.results import ResultsWriter, fault_parameter_columns, parameter_columns
from hil.campaign.setup import RigSetup, rig_setup
from hil.metrics import compute_metrics

LOOPBACK = "127.0.0.1"


# --------------------------------------------------------------------------- one batch


# The (scenario, law) set-up is hil.campaign.setup's: the runs on the wire share it.
_Setup = RigSetup
_setup = rig_setup


def fault_set(scenario: Any, run: RunSpec) -> Any:
    """The scenario's own faults plus the run's injected one (read by the scenario file's fault reader)."""
    if run.fault_kind == "none":  # its table holds at most a window to measure over
        return scenario.faults
    from hil.scenario import _read_fault, _Table  # the same mapping as a scenario file's [[fault]]

    return scenario.faults.with_fault(_read_fault(_Table(run.key, "fault", dict(run.fault_table))))


def sensor_model(scenario: Any, run: RunSpec, faults: Any) -> Any:
    """The run's sensor model, or None where the law may read the true state (ideal sensors, no sensor fault)."""
    from plant_emulator.sensors import SensorConfig, SensorModel

    if scenario.sensors == SensorConfig() and not faults.all_sensor_faults:
        return None
    return SensorModel(run.params, scenario.sensors, run.sensor_seed, faults=faults)


def judge(criteria: Mapping[str, float | bool], metrics: Mapping[str, Any], stable: bool) -> tuple[str, str]:
    """``("pass" | "fail", reasons)`` of one run against the campaign's criteria."""
    reasons = []
    if criteria.get("stable") is True and not stable:
        reasons.append("not stable")
    for k, bound in criteria.items():
        if k == "stable":
            continue
        side, _, metric = k.partition("_")
        value = metrics.get(metric)
        if value is None:
            reasons.append(f"{metric} undefined")
        elif side == "max" and value > bound:
            reasons.append(f"{metric} {value:.4g} > {bound:.4g}")
        elif side == "min" and value < bound:
            reasons.append(f"{metric} {value:.4g} < {bound:.4g}")
    return ("fail" if reasons else "pass"), "; ".join(reasons)


def _worker_name() -> str:
    """The Dask worker's address, or ``in-process`` (without importing distributed: 1.5 s here)."""
    if "distributed" not in sys.modules:
        return "in-process"
    from distributed import get_worker

    try:
        return str(get_worker().address)
    except ValueError:
        return "in-process"


def _input_row(batch: BatchSpec, run: RunSpec, fault_cols: list[str]) -> dict[str, Any]:
    row: dict[str, Any] = {
        "run_key": run.key,
        "batch": batch.index,
        "scenario": run.scenario,
        "law": run.law,
        "fault": run.fault,
        "fault_kind": run.fault_kind,
        "fault_channel": run.fault_table.get("channel"),
        "fault_sensor": run.fault_table.get("sensor"),
        "seed": run.seed,
        "draw": run.draw,
        "sensor_seed": run.sensor_seed,
    }
    for col in parameter_columns():
        part, _, name = col.partition("_")
        obj = run.params.rudder if part == "rudder" else run.params.channels[int(part[2:]) - 1]
        row[col] = float(getattr(obj, name))
    for col in fault_cols:
        v = run.fault_table.get(col.removeprefix("fault_"))
        row[col] = float(v) if v is not None else None
    return row


def run_batch_spec(batch: BatchSpec, fault_cols: list[str] | None = None) -> dict[str, Any]:
    """Run one batch; returns ``{"batch", "rows", "wall_s", "worker"}`` (one row per run, plan order)."""
    t0 = time.perf_counter()
    cols = (
        fault_cols
        if fault_cols is not None
        else sorted({f"fault_{k}" for r in batch.runs for k in r.fault_table if k not in ("kind", "channel", "sensor")})
    )
    s = _setup(batch.scenario_ref, batch.law, batch.duration_s)
    rows = [_input_row(batch, run, cols) for run in batch.runs]
    if s.design is None:
        for row in rows:
            row.update({m: None for m in RESULT_METRIC_NAMES})
            row.update(stable=False, diverged=False, verdict="refused", reasons=s.refused)
    else:
        faults = [fault_set(s.scenario, run) for run in batch.runs]
        measures = [sensor_model(s.scenario, run, f) for run, f in zip(batch.runs, faults, strict=True)]
        # A run with a fault goes through the rig's one offline loop, which runs its health monitor: the
        # monitor fails and damps channels as the rig would, and the batched loop has no monitor. The
        # fault-free runs (the monitor acts on none of them) are stepped together in one BatchPlant.
        # A campaign that bounds what the monitor did runs every run with it.
        monitored = any(k.partition("_")[2] in HEALTH_METRIC_NAMES for k in batch.criteria)
        alone = [
            j
            for j, (f, m) in enumerate(zip(faults, measures, strict=True))
            if monitored or f.faults or m is not None  # f: the scenario's and the run's faults, maybe none
        ]
        together = [j for j in range(len(batch.runs)) if j not in set(alone)]
        outcomes: dict[int, tuple[bool, bool, dict[str, Any]]] = {}
        if together:
            res = run_batch(
                batch.law,
                s.design,
                [batch.runs[j].params for j in together],
                s.sim.reference,
                duration_s=s.sim.duration_s,
                control_period_s=s.sim.control_period_s,
                # The plant applies each command at the latency the law was designed for, as the rig does.
                command_latency_s=s.design.settings.command_latency_s,
            )
            for i, j in enumerate(together):
                diverged = bool(res.diverged[i])
                stable = not diverged and rig_stable(res.t, res.theta_ref, res.theta[i])
                metrics: dict[str, Any] = dict.fromkeys(RESULT_METRIC_NAMES)  # no monitor: health undefined
                if not diverged:
                    m = compute_metrics(res.t, res.theta_ref, res.theta[i], res.force[i], res.current[i])
                    metrics.update({k: m[k] for k in METRIC_NAMES})
                outcomes[j] = (diverged, stable, metrics)
        for j in alone:
            outcomes[j] = _run_alone(batch, batch.runs[j], s, faults[j], measures[j])[1:]
        for j, row in enumerate(rows):
            diverged, stable, metrics = outcomes[j]
            verdict, reasons = judge(batch.criteria, metrics, stable)
            row.update(metrics)
            row.update(stable=stable, diverged=diverged, verdict=verdict, reasons=reasons)
    wall = time.perf_counter() - t0
    worker = _worker_name()
    for row in rows:
        row.update(wall_s=wall / len(rows), batch_wall_s=wall, worker=worker)
    return {"batch": batch.index, "rows": rows, "wall_s": wall, "worker": worker}


# --------------------------------------------------------------------------- progress


class Progress:
    """A one-line progress bar on a terminal (a line per 10 % elsewhere)."""

    def __init__(self, total_runs: int, stream: TextIO | None = None, enabled: bool = True) -> None:
        self.total = max(total_runs, 1)
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = self.stream.isatty()
        self.t0 = time.perf_counter()
        self.last_decile = -1
        self.first: int | None = None  # runs already done when the clock started (a resume)
        self.last_done: int | None = None

    def restart(self) -> None:
        """Count time (and the ETA) from now: the workers are up."""
        self.t0 = time.perf_counter()
        self.first = self.last_done

    def update(self, done: int) -> None:
        if not self.enabled:
            return
        if self.first is None:
            self.first = done
        self.last_done = done
        frac = done / self.total
        elapsed = time.perf_counter() - self.t0
        rate = (done - self.first) / elapsed if elapsed > 0 else 0.0
        eta = (self.total - done) / rate if rate > 0 else math.nan
        width = 30
        bar = "#" * round(frac * width) + "-" * (width - round(frac * width))
        text = f"[{bar}] {done}/{self.total} runs  {elapsed:5.1f} s  eta {eta:5.1f} s"
        if self.tty:
            self.stream.write("\r" + text + ("\n" if done >= self.total else ""))
            self.stream.flush()
        elif int(frac * 10) > self.last_decile:
            self.last_decile = int(frac * 10)
            self.stream.write(text + "\n")


# --------------------------------------------------------------------------- the campaign


def interleaved(batches: list[BatchSpec]) -> list[BatchSpec]:
    """Batches in round-robin order over (scenario, law), so that a campaign cut short covers every law alike.

    The order of execution changes no row: the batches themselves are fixed by the plan.
    """
    groups: dict[tuple[str, str], list[BatchSpec]] = {}
    for b in batches:
        groups.setdefault((b.scenario, b.law), []).append(b)
    out: list[BatchSpec] = []
    queues = list(groups.values())
    while queues:
        out.extend(q.pop(0) for q in queues)
        queues = [q for q in queues if q]
    return out


@dataclass
class CampaignSummary:
    """What a ``run`` did.

    Attributes
    ----------
    executed_batches : list of int
        Batches computed in this call (not those skipped by a resume).
    compute_s : float
        Sum over executed batches of their wall time inside the task [s].
    wall_s : float
        Wall time from the first submission to the last write [s] (workers started and warm).
    startup_s : float
        Starting (or connecting to) the cluster and importing the code on its workers [s].
    n_workers : int
        Worker processes (1 in process).
    """

    n_runs: int
    n_batches: int
    skipped_runs: int
    written_runs: int
    executed_batches: list[int] = field(default_factory=list)
    compute_s: float = 0.0
    wall_s: float = 0.0
    startup_s: float = 0.0
    n_workers: int = 1
    dashboard: str | None = None
    workers_seen: set[str] = field(default_factory=set)

    @property
    def overhead(self) -> float:
        """``1 - compute / (wall x workers)``: scheduling, transfer, writing and idle workers together."""
        capacity = self.wall_s * self.n_workers
        return 1.0 - self.compute_s / capacity if capacity > 0 else math.nan


BatchCallback = Callable[[int, CampaignSummary], None]


def run_campaign(
    campaign: Campaign,
    out_dir: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    progress: bool = True,
    on_batch: BatchCallback | None = None,
    log: Callable[[str], None] | None = None,
) -> CampaignSummary:
    """Run every batch not yet written in ``out_dir`` and write its rows as it finishes.

    Parameters
    ----------
    workers : int, optional
        A local cluster of this many worker processes (one thread each, all on 127.0.0.1);
        ``0`` or None without ``scheduler``: in this process, serially.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://HOST:PORT``); its workers need this
        package installed.
    resume : bool
        Skip the run keys already in ``out_dir`` (same campaign file required).
    on_batch : callable, optional
        ``on_batch(batch_index, summary)`` after each written batch (tests use it to
        interrupt a campaign or kill a worker mid-way).
    log : callable, optional
        Where the dashboard link and notes go (default: stderr).

    Raises
    ------
    CampaignError
        The output folder holds other results, or results without ``resume``.
    """
    say = log or (lambda s: print(s, file=sys.stderr))
    plan = build_plan(campaign)
    writer = ResultsWriter(out_dir, campaign, resume=resume, n_batches=len(plan.batches))
    todo = interleaved([b for b in plan.batches if not all(r.key in writer.done for r in b.runs)])
    skipped = plan.n_runs - sum(len(b.runs) for b in todo)
    summary = CampaignSummary(plan.n_runs, len(plan.batches), skipped, 0)
    if resume and skipped:
        say(f"resume: {skipped} of {plan.n_runs} runs already written, {len(todo)} batches to run")
    bar = Progress(plan.n_runs, enabled=progress)
    bar.update(skipped)
    fault_cols = fault_parameter_columns(campaign)

    def record(result: dict[str, Any]) -> None:
        summary.written_runs += writer.write(result["batch"], result["rows"])
        summary.executed_batches.append(result["batch"])
        summary.compute_s += result["wall_s"]
        summary.workers_seen.add(result["worker"])
        bar.update(summary.skipped_runs + summary.written_runs)
        if on_batch is not None:
            on_batch(result["batch"], summary)

    wire_writer = WireResults(out_dir, keep=resume)
    wire_todo = [t for t in wire_tasks(campaign) if t.key not in wire_writer.done]

    def record_wire(result: dict[str, Any]) -> None:
        wire_writer.write(result)
        summary.compute_s += result["wall_s"]
        summary.workers_seen.add(result["worker"])

    if scheduler is None and not workers:
        t0 = time.perf_counter()
        try:
            for b in todo:
                record(run_batch_spec(b, fault_cols))
            for task in wire_todo:
                record_wire(run_wire_task(task))
        finally:
            summary.wall_s = time.perf_counter() - t0
    else:
        _run_on_dask(
            todo,
            fault_cols,
            record,
            summary,
            workers=workers,
            scheduler=scheduler,
            say=say,
            on_started=bar.restart,
            wire=(wire_todo, record_wire),
        )
    return summary


# --------------------------------------------------------------------------- runs on the wire


WIRE_RESULTS = "wire_rows.json"
"""The runs on the wire of a campaign (bus faults, node kills, the E2E flood), by task key, in its folder."""


@dataclass(frozen=True)
class WireTask:
    """One run on the wire: ``kind`` is ``bus`` (one bus fault case, or the fault-free lockstep run), ``kill``
    (every node kill of the campaign), ``kill-process`` (a real ``hil run`` SIGKILLed) or ``e2e`` (one direction
    of the E2E residual flood)."""

    key: str
    kind: str
    scenario: str
    law: str
    duration_s: float
    case: Any = None  # hil.campaign.bus_runs.BusCase, for a bus task (None: fault-free)
    victims: tuple[str, ...] = ()
    kills: int = 0
    target: str = ""
    frames: int = 0
    frames_per_tick: int = 48


def wire_tasks(campaign: Campaign) -> list[WireTask]:
    """The campaign's runs on the wire, per scenario and law; the E2E flood's most expensive first."""
    tasks: list[WireTask] = []
    duration = campaign.duration_s or 0.6
    for scenario in campaign.scenarios:
        for law in campaign.laws:
            if campaign.e2e_residual_frames:
                for target in ("FbForce", "CmdCurrent"):
                    tasks.append(
                        WireTask(
                            f"e2e/{law}/{Path(scenario).stem}/{target}",
                            "e2e",
                            scenario,
                            law,
                            duration,
                            target=target,
                            frames=campaign.e2e_residual_frames,
                            frames_per_tick=campaign.e2e_residual_frames_per_tick,
                        )
                    )
            if campaign.process_kill and scenario == campaign.scenarios[0] and law == campaign.laws[0]:
                tasks.append(WireTask("kill-process/hil-run", "kill-process", scenario, law, duration))
            if campaign.node_kill_victims:
                tasks.append(
                    WireTask(
                        f"kill/{law}/{Path(scenario).stem}",
                        "kill",
                        scenario,
                        law,
                        duration,
                        victims=campaign.node_kill_victims,
                        kills=campaign.node_kills,
                    )
                )
            if campaign.bus_faults:
                base = f"bus/{law}/{Path(scenario).stem}"
                tasks.append(WireTask(f"{base}/fault-free", "bus", scenario, law, duration))
                tasks += [
                    WireTask(f"{base}/{c.name}", "bus", scenario, law, duration, case=c) for c in campaign.bus_faults
                ]
    return tasks


def run_wire_task(task: WireTask) -> dict[str, Any]:
    """Run one :class:`WireTask`; ``{"key", "kind", "rows", "wall_s", "worker"}``."""
    t0 = time.perf_counter()
    rows: list[dict[str, Any]]
    if task.kind == "bus":
        from hil.campaign.bus_runs import run_bus_case

        rows = [run_bus_case(task.case, scenario_ref=task.scenario, law=task.law, duration_s=task.duration_s)]
    elif task.kind == "kill":
        from hil.campaign.node_kill import run_node_kills

        rows = run_node_kills(task.victims, task.kills, scenario_ref=task.scenario, law=task.law)
    elif task.kind == "kill-process":
        import tempfile

        from hil.campaign.node_kill import run_process_kill

        with tempfile.TemporaryDirectory(prefix="hil-process-kill-") as tmp:
            rows = [run_process_kill(Path(tmp))]
    elif task.kind == "e2e":
        from hil.campaign.e2e_residual import run_e2e_residual

        rows = [
            run_e2e_residual(
                task.frames,
                target=task.target,
                frames_per_tick=task.frames_per_tick,
                scenario_ref=task.scenario,
                law=task.law,
            )
        ]
    else:
        raise ValueError(f"unknown wire task kind {task.kind!r}")
    return {
        "key": task.key,
        "kind": task.kind,
        "rows": rows,
        "wall_s": time.perf_counter() - t0,
        "worker": _worker_name(),
    }


class WireResults:
    """The wire runs' results of a campaign folder (:data:`WIRE_RESULTS`): JSON, rewritten whole after each
    result (tens of rows), so an interrupted campaign keeps what it finished and a resumed one skips it."""

    def __init__(self, out_dir: str | Path, *, keep: bool = True) -> None:
        self.path = Path(out_dir) / WIRE_RESULTS
        self.results: dict[str, dict[str, Any]] = read_wire_results(out_dir) if keep else {}

    @property
    def done(self) -> set[str]:
        return set(self.results)

    def write(self, result: dict[str, Any]) -> None:
        import json

        self.results[result["key"]] = result
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.results, indent=1, default=_json_default))
        tmp.replace(self.path)


def _json_default(value: Any) -> Any:
    if hasattr(value, "item"):  # numpy scalars
        return value.item()
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")


def read_wire_results(out_dir: str | Path) -> dict[str, dict[str, Any]]:
    """The wire runs' results of a campaign folder by task key (empty when it has none)."""
    import json

    path = Path(out_dir) / WIRE_RESULTS
    if not path.exists():
        return {}
    data: dict[str, dict[str, Any]] = json.loads(path.read_text())
    return data


def _run_on_dask(
    todo: list[BatchSpec],
    fault_cols: list[str],
    record: Callable[[dict[str, Any]], None],
    summary: CampaignSummary,
    *,
    workers: int | None,
    scheduler: str | None,
    say: Callable[[str], None],
    on_started: Callable[[], None],
    wire: tuple[list[WireTask], Callable[[dict[str, Any]], None]] = ([], lambda r: None),
) -> None:
    # distributed has no type hints: its objects are Any here
    import distributed

    Client: Any = distributed.Client
    LocalCluster: Any = distributed.LocalCluster
    as_completed: Any = distributed.as_completed

    t_start = time.perf_counter()
    cluster = None
    if scheduler is None:
        assert workers
        # everything on loopback: the scheduler, the workers, the dashboard
        cluster = LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, host=LOOPBACK, dashboard_address=f"{LOOPBACK}:0"
        )
    client = Client(cluster if cluster is not None else scheduler)
    try:
        if scheduler is not None:
            client.wait_for_workers(1, timeout=60)
        summary.n_workers = len(client.scheduler_info(n_workers=-1)["workers"])
        summary.dashboard = client.dashboard_link
        say(f"dask: {summary.n_workers} workers, dashboard {summary.dashboard}")
        # import the task's code on every worker before the clock of the overhead starts
        client.run(importlib.import_module, "hil.campaign.execute")
        summary.startup_s = time.perf_counter() - t_start
        on_started()
        tag = uuid.uuid4().hex[:8]  # task keys of this call: unique on a shared scheduler
        t0 = time.perf_counter()
        wire_tasks_, record_wire = wire
        # the wire runs first: the E2E floods are the longest tasks, started while the batches fill the rest
        wire_futures = {
            client.submit(run_wire_task, t, pure=False, key=f"campaign-wire-{i}-{tag}"): t
            for i, t in enumerate(wire_tasks_)
        }
        futures = list(wire_futures) + [
            client.submit(run_batch_spec, b, fault_cols, pure=False, key=f"campaign-batch-{b.index}-{tag}")
            for b in todo
        ]
        try:
            for fut in as_completed(futures):
                if fut in wire_futures:
                    record_wire(fut.result())
                else:
                    record(fut.result())
                fut.release()
        except BaseException:
            client.cancel(futures)
            raise
        finally:
            summary.wall_s = time.perf_counter() - t0
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# --------------------------------------------------------------------------- replay


def find_run(campaign: Campaign, key: str) -> tuple[BatchSpec, RunSpec]:
    """The batch and run of ``key`` in ``campaign``'s plan.

    Raises
    ------
    CampaignError
        No run has that key.
    """
    plan: Plan = build_plan(campaign)
    for b in plan.batches:
        for r in b.runs:
            if r.key == key:
                return b, r
    raise CampaignError(campaign.source, "", f"no run with key {key!r} in this campaign")


def _run_alone(
    batch: BatchSpec, run: RunSpec, s: _Setup, faults: Any, model: Any
) -> tuple[Any, bool, bool, dict[str, Any]]:
    """One run in :func:`hil.sim.run_closed_loop` (one :class:`Plant`, the rig's health monitor):
    ``(SimResult or None, diverged, stable, metrics)``."""
    from hil.control.registry import make_law
    from hil.sim import SimError, run_closed_loop
    from plant_emulator.latency import latency_substeps
    from plant_emulator.model import Plant

    assert s.design is not None
    plant = Plant(run.params, faults=faults)
    plant.reset()
    lost = _LostFeedback()
    try:
        result = run_closed_loop(
            plant,
            make_law(batch.law, s.design),
            s.sim.reference,
            duration_s=s.sim.duration_s,
            control_period_s=s.sim.control_period_s,
            measure=model.measure if model is not None else None,
            scenario_name=run.scenario,
            on_tick=lost,
            command_latency_substeps=latency_substeps(s.design.settings.command_latency_s, plant.substep_s),
        )
    except SimError:
        return None, True, False, dict.fromkeys(RESULT_METRIC_NAMES)
    m = result.metrics()
    metrics = {k: m[k] for k in METRIC_NAMES} | health_metrics(result, run, s.sim.control_period_s, lost.ticks)
    return result, False, rig_stable(result.t, result.theta_ref, result.theta), metrics


class _LostFeedback:
    """``on_tick`` of the offline loop: counts ticks on which a channel's force or position feedback was missing."""

    def __init__(self) -> None:
        self.ticks = 0

    def __call__(self, record: Any) -> None:
        fb = record.feedback
        if not (math.isfinite(sum(fb.force_N.tolist())) and math.isfinite(sum(fb.position_m.tolist()))):
            self.ticks += 1


def health_metrics(result: Any, run: RunSpec, control_period_s: float, lost_ticks: int = 0) -> dict[str, Any]:
    """What the rig's health monitor did in ``result`` and what the campaign fault cost (see
    :data:`~hil.campaign.model.HEALTH_METRIC_NAMES` and :data:`~hil.campaign.model.HEALTH_TEXT_NAMES`)."""
    import numpy as np

    from hil.runtime.health import HealthState

    failed = [e for e in result.health_events if e.new is HealthState.FAILED]
    start_s = float(run.fault_table.get("start_s", 0.0)) if run.fault_table else None
    detection = None
    if failed and start_s is not None and run.fault_kind != "none":
        detection = float(min(e.tick for e in failed) - round(start_s / control_period_s))
    # The fault's window (the whole run without a campaign fault).
    t = result.t
    end_s = run.fault_table.get("end_s") if run.fault_table else None
    inside = (t >= (start_s or 0.0) - 1e-9) & (t < (float(end_s) if end_s is not None else math.inf))
    if not inside.any():
        inside[:] = True
    force = result.force[inside]
    first = min(failed, key=lambda e: e.tick) if failed else None
    return {
        "channels_failed": float(len({e.channel for e in failed})),
        "detection_ticks": detection,
        "fault_tracking_max_rad": float(np.max(np.abs(result.theta[inside] - result.theta_ref[inside]))),
        "fault_peak_force_spread_N": float(np.max(force.max(axis=1) - force.min(axis=1))),
        "feedback_lost_ticks": float(lost_ticks),
        "detected_by": f"channel {first.channel}: {first.reason}" if first is not None else "",
    }


def replay_run(campaign: Campaign, key: str) -> tuple[Any, dict[str, Any]]:
    """Run one campaign run alone in :func:`hil.sim.run_closed_loop` (one :class:`Plant`, same design).

    Returns the :class:`hil.sim.SimResult` (None if it diverged) and its metrics with the campaign's verdict.
    """
    batch, run = find_run(campaign, key)
    s = _setup(batch.scenario_ref, batch.law, batch.duration_s)
    if s.design is None:
        raise CampaignError(campaign.source, "", f"run {key}: {s.refused}")
    faults = fault_set(s.scenario, run)
    result, diverged, stable, metrics = _run_alone(batch, run, s, faults, sensor_model(s.scenario, run, faults))
    if diverged:
        return None, {"run_key": key, "stable": False, "diverged": True, "verdict": "fail", "reasons": "diverged"}
    verdict, reasons = judge(batch.criteria, metrics, stable)
    return result, {"run_key": key, **metrics, "stable": stable, "verdict": verdict, "reasons": reasons}


__all__ = [
    "LOOPBACK",
    "WIRE_RESULTS",
    "CampaignSummary",
    "WireResults",
    "WireTask",
    "judge",
    "read_wire_results",
    "replay_run",
    "run_batch_spec",
    "run_campaign",
    "run_wire_task",
    "wire_tasks",
]
