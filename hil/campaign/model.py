"""Campaign files: the product of scenarios x laws x parameter draws x fault injections x seeds.

``load_campaign("smoke")`` loads the packaged ``hil/campaigns/smoke.toml``;
``load_campaign("runs/my.toml")`` (anything with a ``/`` or ending in ``.toml``)
loads a file.  Every key is checked: an unknown key, a wrong type or an
out-of-range value raises :class:`CampaignError` naming the file, the key
(dotted path, e.g. ``fault[2].bias.max``) and the reason.

Layout (SI units, the unit is in the key name)::

    name = "smoke"                       # default: the file stem
    description = "..."
    scenarios = ["paper", "sensor_bias"] # required: packaged names or TOML paths (relative to this file)
    laws = ["none", "paper"]             # default: every law of hil.control.registry
    seeds = [1, 2]                       # default [0]: ints >= 0 (parameter, fault and noise draws)
    duration_s = 0.3                     # optional: overrides every scenario's duration
    batch_size = 32                      # rigs stepped together in one task (default 32)

    [draws]                              # parameter draws around each scenario's own rig
    count = 10                           # draws per seed (default 1)
    tolerances = "results"               # optional preset: the tolerances `hil results` uses
    [draws.channel]                      # ChannelParameters fields, independent per channel
    kqx = 0.05                           # uniform, relative half-width
    leakage = { dist = "normal", rel = 0.2 }   # normal, relative standard deviation
    [draws.rudder]                       # RudderParameters fields, one draw per rig
    inertia = 0.10

    [[fault]]                            # fault injections; none given: one case "none"
    kind = "none"                        # the fault-free case; start_s / end_s: the window its costs are measured over

    [[fault]]
    name = "bias"                        # default: the kind (+ @chN per channel)
    kind = "sensor_bias"                 # a scenario fault kind, or "none"
    sensor = "position"
    channel = [1, 2, 3]                  # an int or a list (one case per channel), 1-based
    bias = { min = 5e-6, max = 20e-6 }   # any number may be a uniform range, drawn per run
    start_s = 0.1

    [[bus_fault]]                        # a bus fault case of `hil fiu` (run in lockstep, see hil.campaign.bus_runs)
    name = "drop-FbForce"                # required; then one fault file [[fault]] table's keys (docs/fiu.md)
    kind = "drop"
    message = "FbForce"
    start_s = 0.2

    [node_kill]                          # node kills (hil.campaign.node_kill)
    victims = ["controller", "emulator"]
    kills = 5                            # per victim, at seeded ticks
    process_kill = true                  # also SIGKILL a real `hil run` and read its logs back

    [e2e_residual]                       # the E2E profile's residual risk, measured (hil.campaign.e2e_residual)
    frames = 1000000                     # random payloads on a feedback ID, and as many on a command ID
    frames_per_tick = 48

    [criteria]                           # pass/fail per run
    stable = true                        # hil.analysis.montecarlo.rig_stable
    max_peak_force_spread_N = 20000.0    # max_<metric> / min_<metric> of hil.metrics.compute_metrics

Fault tables take the keys of a scenario file's ``[[fault]]`` (:mod:`hil.scenario`),
validated by the same code; every kind is accepted (a run with a fault runs with the rig's
health monitor, see :mod:`hil.campaign.execute`).
"""

from __future__ import annotations

import hashlib
import tomllib
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from hil.params import N_CHANNELS, ChannelParameters, RudderParameters
from hil.scenario import (  # the scenario files' rules: both formats read alike
    RigFileError,
    checked_number,
    packaged_names,
    read_source,
)

DEFAULT_BATCH_SIZE = 32
"""Rigs per task: about 0.4 s of work for a 0.5 s run at 1 kHz, so Dask's per-task cost (ms) is under 1 %."""

METRIC_NAMES: tuple[str, ...] = (
    "peak_force_spread_N",
    "rms_force_spread_N",
    "final_force_spread_N",
    "theta_final_rad",
    "theta_ref_final_rad",
    "theta_overshoot_pct",
    "settling_time_s",
    "tracking_rms_rad",
    "tracking_max_rad",
    "peak_current_A",
    "mean_abs_di_dt_A_s",
    "di_sign_changes_per_s",
)
"""Metrics of :func:`hil.metrics.compute_metrics` that criteria may bound (and the results store)."""

HEALTH_METRIC_NAMES: tuple[str, ...] = (
    "channels_failed",
    "detection_ticks",
    "fault_tracking_max_rad",
    "fault_peak_force_spread_N",
    "feedback_lost_ticks",
)
"""What the rig's health monitor did in a run, and what the campaign fault cost: channels it failed; ticks from the
campaign fault's start to the first failed channel (undefined when nothing was failed or the run has no fault);
the rudder's worst tracking error ``max |theta - theta_ref|`` [rad] and the peak force spread over the three
channels [N] from the fault's start to its end (or the run's); and the ticks on which the controller lacked a
channel's every-tick feedback (force or position: lost, SNA).  Criteria may bound them (``max_detection_ticks = 3``:
detected within 3 ticks); a campaign that bounds them runs every run alone in the loop with the monitor, fault-free
ones included."""

HEALTH_TEXT_NAMES: tuple[str, ...] = ("detected_by",)
"""Text the monitor gave: the reason of its first failed channel, ``"channel N: <reason>"`` (empty when none)."""

RESULT_METRIC_NAMES: tuple[str, ...] = METRIC_NAMES + HEALTH_METRIC_NAMES
"""Every metric a result row holds."""

DISTRIBUTIONS: tuple[str, ...] = ("uniform", "normal")
UNSUPPORTED_FAULTS: dict[str, str] = {}
"""Fault kinds a campaign refuses, with the reason (none since faulted runs run with the health monitor)."""


class CampaignError(RigFileError):
    """A campaign file that cannot be used: ``file``, dotted ``key`` (``fault[2].bias``) and ``reason``."""


@dataclass(frozen=True)
class Tolerance:
    """One drawn parameter: ``value * (1 + rel * u)``, ``u`` uniform in [-1, 1] or standard normal."""

    dist: str
    rel: float


@dataclass(frozen=True)
class FaultCase:
    """One fault injection of the product (one channel).

    Attributes
    ----------
    name : str
        Unique name in the campaign (part of the run key).
    kind : str
        A scenario fault kind, or ``"none"``.
    fixed : dict
        Keys of the scenario ``[[fault]]`` table with their fixed values (channel 1-based).
    ranges : dict
        Numeric keys drawn uniformly per run: name -> (min, max).
    """

    name: str
    kind: str
    fixed: Mapping[str, Any] = field(default_factory=dict)
    ranges: Mapping[str, tuple[float, float]] = field(default_factory=dict)

    @property
    def channel(self) -> int | None:
        """The 1-based channel, if the fault has one."""
        ch = self.fixed.get("channel")
        return int(ch) if ch is not None else None

    @property
    def stream(self) -> int:
        """Random stream of this case's draws: from its name, so reordering the file changes nothing."""
        return zlib.crc32(self.name.encode())


@dataclass(frozen=True)
class Campaign:
    """A parsed campaign file (see the module docstring).

    Attributes
    ----------
    scenarios : tuple of str
        As given (packaged names, or paths resolved against the campaign file).
    text_sha256 : str
        Hash of the file's text: a resumed campaign must be the same file.
    """

    name: str
    description: str
    source: str
    text: str
    scenarios: tuple[str, ...]
    laws: tuple[str, ...]
    seeds: tuple[int, ...]
    draws: int
    channel_tolerances: Mapping[str, Tolerance]
    rudder_tolerances: Mapping[str, Tolerance]
    faults: tuple[FaultCase, ...]
    criteria: Mapping[str, float | bool]
    duration_s: float | None = None
    batch_size: int = DEFAULT_BATCH_SIZE
    bus_faults: tuple[Any, ...] = ()
    """:class:`hil.campaign.bus_runs.BusCase` of each ``[[bus_fault]]`` (with them: a fault-free lockstep run)."""
    node_kill_victims: tuple[str, ...] = ()
    node_kills: int = 0
    """Kills per victim (``[node_kill]``)."""
    process_kill: bool = False
    """Also SIGKILL a real ``hil run`` process and read its logs back (``[node_kill] process_kill``)."""
    e2e_residual_frames: int = 0
    """Random frames per direction of the E2E residual flood (``[e2e_residual]``; 0: none)."""
    e2e_residual_frames_per_tick: int = 48

    @property
    def text_sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()

    @property
    def n_runs(self) -> int:
        return len(self.scenarios) * len(self.laws) * self.draws * len(self.faults) * len(self.seeds)


# --------------------------------------------------------------------------- reading


class _Reader:
    def __init__(self, file: str):
        self.file = file

    def error(self, key: str, reason: str) -> CampaignError:
        return CampaignError(self.file, key, reason)

    def table(self, key: str, value: Any) -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.error(key, f"must be a table, got {type(value).__name__}")
        return value

    def finish(self, key: str, data: Mapping[str, Any], known: set[str], context: str = "") -> None:
        unknown = sorted(set(data) - known)
        if unknown:
            reason = "unknown key" + (f" for {context}" if context else "")
            if unknown[1:]:
                reason += f" (also unknown: {', '.join(unknown[1:])})"
            raise self.error(f"{key}.{unknown[0]}" if key else unknown[0], reason)

    def number(self, key: str, value: Any, *, minimum: float | None = None, positive: bool = False) -> float:
        try:
            return checked_number(value, minimum=minimum, positive=positive)
        except ValueError as exc:
            raise self.error(key, str(exc)) from None

    def integer(self, key: str, value: Any, *, minimum: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"must be an integer, got {type(value).__name__} {value!r}")
        if value < minimum:
            raise self.error(key, f"must be >= {minimum}, got {value}")
        return value

    def string(self, key: str, value: Any) -> str:
        if not isinstance(value, str):
            raise self.error(key, f"must be a string, got {type(value).__name__} {value!r}")
        return value

    def string_list(self, key: str, value: Any) -> tuple[str, ...]:
        if not isinstance(value, list) or not value:
            raise self.error(key, "must be a non-empty array of strings")
        out = tuple(self.string(f"{key}[{i + 1}]", v) for i, v in enumerate(value))
        for i, v in enumerate(out):
            if v in out[:i]:
                raise self.error(f"{key}[{i + 1}]", f"{v!r} is listed twice")
        return out


def _tolerances(r: _Reader, key: str, data: Any, allowed: set[str], what: str) -> dict[str, Tolerance]:
    table = r.table(key, data)
    out: dict[str, Tolerance] = {}
    for name, value in table.items():
        k = f"{key}.{name}"
        if name not in allowed:
            raise r.error(k, f"unknown {what} parameter (known: {', '.join(sorted(allowed))})")
        if isinstance(value, dict):
            r.finish(k, value, {"dist", "rel"})
            dist = r.string(f"{k}.dist", value.get("dist", "uniform"))
            if dist not in DISTRIBUTIONS:
                raise r.error(f"{k}.dist", f"must be one of {', '.join(DISTRIBUTIONS)}, got {dist!r}")
            if "rel" not in value:
                raise r.error(f"{k}.rel", "is required (relative half-width or standard deviation)")
            rel = r.number(f"{k}.rel", value["rel"], minimum=0.0)
        else:
            dist, rel = "uniform", r.number(k, value, minimum=0.0)
        if dist == "uniform" and rel >= 1.0:
            raise r.error(k, f"a uniform relative half-width must be < 1 (parameters stay > 0), got {rel}")
        out[name] = Tolerance(dist, rel)
    return out


def _draws(r: _Reader, data: Any) -> tuple[int, dict[str, Tolerance], dict[str, Tolerance]]:
    if data is None:
        return 1, {}, {}
    table = r.table("draws", data)
    r.finish("draws", table, {"count", "tolerances", "channel", "rudder"})
    count = r.integer("draws.count", table.get("count", 1), minimum=1)
    channel: dict[str, Tolerance] = {}
    rudder: dict[str, Tolerance] = {}
    if "tolerances" in table:
        preset = r.string("draws.tolerances", table["tolerances"])
        if preset != "results":
            raise r.error("draws.tolerances", f"the only preset is 'results' (hil results' tolerances), got {preset!r}")
        from hil.analysis.montecarlo import CHANNEL_TOLERANCES, RUDDER_TOLERANCES

        channel = {k: Tolerance("uniform", v) for k, v in CHANNEL_TOLERANCES.items()}
        rudder = {k: Tolerance("uniform", v) for k, v in RUDDER_TOLERANCES.items()}
    channel_fields = {f.name for f in fields(ChannelParameters)}
    rudder_fields = {f.name for f in fields(RudderParameters)}
    if "channel" in table:
        channel.update(_tolerances(r, "draws.channel", table["channel"], channel_fields, "channel"))
    if "rudder" in table:
        rudder.update(_tolerances(r, "draws.rudder", table["rudder"], rudder_fields, "rudder"))
    return count, channel, rudder


def _check_fault(r: _Reader, key: str, kind: str, sample: Mapping[str, Any]) -> None:
    """Validate one fault case with the scenario reader's own code (the same rules as a scenario file)."""
    from hil.faults import FaultError
    from hil.scenario import ScenarioError, _read_fault, _Table  # the scenario file's fault reader

    try:
        _read_fault(_Table(r.file, key, {"kind": kind, **sample}))
    except ScenarioError as exc:
        raise CampaignError(r.file, exc.key, exc.reason) from exc
    except FaultError as exc:
        raise CampaignError(r.file, key, str(exc)) from exc


def _faults(r: _Reader, data: Any) -> tuple[FaultCase, ...]:
    if data is None:
        return (FaultCase("none", "none"),)
    if not isinstance(data, list) or not data:
        raise r.error("fault", "must be an array of tables ([[fault]])")
    from hil.scenario import FAULT_KINDS

    cases: list[FaultCase] = []
    for i, raw in enumerate(data):
        key = f"fault[{i + 1}]"
        table = dict(r.table(key, raw))
        if "kind" not in table:
            raise r.error(f"{key}.kind", f"is required (none, {', '.join(FAULT_KINDS)})")
        kind = r.string(f"{key}.kind", table.pop("kind"))
        name = r.string(f"{key}.name", table.pop("name")) if "name" in table else None
        if kind in UNSUPPORTED_FAULTS:
            raise r.error(f"{key}.kind", f"{kind!r} is {UNSUPPORTED_FAULTS[kind]}")
        if kind == "none":
            # Optional window: the fault-free run's costs measured over the faulted runs' window, to compare.
            r.finish(key, table, {"start_s", "end_s"}, "fault kind 'none'")
            window: dict[str, Any] = {
                k: r.number(f"{key}.{k}", table[k], minimum=0.0) for k in ("start_s", "end_s") if k in table
            }
            if "end_s" in window and not window["end_s"] > window.get("start_s", 0.0):
                raise r.error(
                    f"{key}.end_s", f"must be > start_s ({window.get('start_s', 0.0)} s), got {window['end_s']}"
                )
            cases.append(FaultCase(name or "none", "none", window))
            continue
        if kind not in FAULT_KINDS:
            kinds = ", ".join(k for k in FAULT_KINDS if k not in UNSUPPORTED_FAULTS)
            raise r.error(f"{key}.kind", f"must be one of none, {kinds}, got {kind!r}")
        channels: list[Any] = [None]
        if "channel" in table:
            raw_ch = table.pop("channel")
            channels = raw_ch if isinstance(raw_ch, list) else [raw_ch]
            if not channels:
                raise r.error(f"{key}.channel", "must be a channel number or a non-empty array of them")
        fixed: dict[str, Any] = {}
        ranges: dict[str, tuple[float, float]] = {}
        for k, v in table.items():
            if isinstance(v, dict):
                r.finish(f"{key}.{k}", v, {"min", "max"})
                if "min" not in v or "max" not in v:
                    raise r.error(f"{key}.{k}", "a range needs both min and max")
                lo = r.number(f"{key}.{k}.min", v["min"])
                hi = r.number(f"{key}.{k}.max", v["max"])
                if hi < lo:
                    raise r.error(f"{key}.{k}.max", f"must be >= min ({lo}), got {hi}")
                ranges[k] = (lo, hi)
            else:
                fixed[k] = v
        for j, ch in enumerate(channels):
            ch_key = f"{key}.channel" + (f"[{j + 1}]" if len(channels) > 1 else "")
            with_ch = {**fixed, **({"channel": ch} if ch is not None else {})}
            for end in (0, 1):  # both ends of every range must make a valid fault
                sample = {**with_ch, **{k: v[end] for k, v in ranges.items()}}
                try:
                    _check_fault(r, key, kind, sample)
                except CampaignError as exc:
                    if exc.key == f"{key}.channel" and len(channels) > 1:
                        raise CampaignError(exc.file, ch_key, exc.reason) from exc
                    if exc.key.removeprefix(f"{key}.") in ranges:
                        which = "min" if end == 0 else "max"
                        raise CampaignError(exc.file, f"{exc.key}.{which}", exc.reason) from exc
                    raise
            base = name or kind
            case_name = f"{base}@ch{ch}" if len(channels) > 1 else base
            cases.append(FaultCase(case_name, kind, with_ch, ranges))
    names = [c.name for c in cases]
    for i, n in enumerate(names):
        if n in names[:i]:
            raise r.error(f"fault[{i + 1}].name", f"fault case name {n!r} is used twice (give each a name)")
        if "/" in n or not n:
            raise r.error(f"fault[{i + 1}].name", f"must be non-empty without '/' (the run key separator), got {n!r}")
    return tuple(cases)


def _criteria(r: _Reader, data: Any) -> dict[str, float | bool]:
    if data is None:
        return {"stable": True}
    table = r.table("criteria", data)
    out: dict[str, float | bool] = {}
    for k, v in table.items():
        key = f"criteria.{k}"
        if k == "stable":
            if not isinstance(v, bool):
                raise r.error(key, f"must be true or false, got {v!r}")
            out[k] = v
            continue
        bound, _, metric = k.partition("_")
        if bound not in ("max", "min") or metric not in RESULT_METRIC_NAMES:
            raise r.error(key, f"unknown criterion (stable, or max_/min_ + one of {', '.join(RESULT_METRIC_NAMES)})")
        out[k] = r.number(key, v)
    return out


def _resolve_scenario(r: _Reader, key: str, name: str, base_dir: Path | None) -> str:
    from hil.scenario import ScenarioError, load_scenario

    is_path = "/" in name or name.endswith(".toml")
    resolved = str(base_dir / name) if is_path and base_dir is not None and not Path(name).is_absolute() else name

    try:
        load_scenario(resolved)
    except ScenarioError as exc:
        raise r.error(key, f"scenario does not load: {exc}") from exc
    return resolved


def parse_campaign(text: str, *, source: str = "<string>", base_dir: Path | None = None) -> Campaign:
    """Parse campaign TOML ``text``; ``source`` names it in errors, ``base_dir`` resolves scenario paths.

    Raises
    ------
    CampaignError
        Any invalid key (names file, key and reason).
    """
    from hil.control.registry import LAW_NAMES

    r = _Reader(source)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise r.error("", f"not valid TOML: {exc}") from exc
    known = {
        "name",
        "description",
        "scenarios",
        "laws",
        "seeds",
        "duration_s",
        "batch_size",
        "draws",
        "fault",
        "criteria",
        "bus_fault",
        "node_kill",
        "e2e_residual",
    }
    r.finish("", data, known)
    default_name = Path(source).stem if source and not source.startswith("<") else "campaign"
    name = r.string("name", data.get("name", default_name))
    if not name or "/" in name:
        raise r.error("name", f"must be a non-empty name without '/', got {name!r}")
    description = r.string("description", data.get("description", ""))
    if "scenarios" not in data:
        raise r.error("scenarios", "is required (packaged scenario names or TOML paths)")
    scenarios = tuple(
        _resolve_scenario(r, f"scenarios[{i + 1}]", s, base_dir)
        for i, s in enumerate(r.string_list("scenarios", data["scenarios"]))
    )
    laws = r.string_list("laws", data["laws"]) if "laws" in data else LAW_NAMES
    for i, law in enumerate(laws):
        if law not in LAW_NAMES:
            raise r.error(f"laws[{i + 1}]", f"unknown law {law!r} (known: {', '.join(LAW_NAMES)})")
    seeds: tuple[int, ...] = (0,)
    if "seeds" in data:
        raw = data["seeds"]
        if not isinstance(raw, list) or not raw:
            raise r.error("seeds", "must be a non-empty array of integers >= 0")
        seeds = tuple(r.integer(f"seeds[{i + 1}]", s, minimum=0) for i, s in enumerate(raw))
        for i, s in enumerate(seeds):
            if s in seeds[:i]:
                raise r.error(f"seeds[{i + 1}]", f"seed {s} is listed twice")
    duration = r.number("duration_s", data["duration_s"], positive=True) if "duration_s" in data else None
    batch_size = r.integer("batch_size", data.get("batch_size", DEFAULT_BATCH_SIZE), minimum=1)
    draws, ch_tol, rud_tol = _draws(r, data.get("draws"))
    faults = _faults(r, data.get("fault"))
    criteria = _criteria(r, data.get("criteria"))
    bus_faults = _bus_faults(r, data.get("bus_fault"))
    victims, kills, process_kill = _node_kill(r, data.get("node_kill"))
    residual_frames, residual_per_tick = _e2e_residual(r, data.get("e2e_residual"))
    return Campaign(
        name=name,
        description=description,
        source=source,
        text=text,
        scenarios=scenarios,
        laws=tuple(laws),
        seeds=seeds,
        draws=draws,
        channel_tolerances=ch_tol,
        rudder_tolerances=rud_tol,
        faults=faults,
        criteria=criteria,
        duration_s=duration,
        batch_size=batch_size,
        bus_faults=bus_faults,
        node_kill_victims=victims,
        node_kills=kills,
        process_kill=process_kill,
        e2e_residual_frames=residual_frames,
        e2e_residual_frames_per_tick=residual_per_tick,
    )


def _bus_faults(r: _Reader, data: Any) -> tuple[Any, ...]:
    """Each ``[[bus_fault]]`` read by the fault files' own reader (its error names the campaign file and key)."""
    if data is None:
        return ()
    if not isinstance(data, list) or not all(isinstance(t, dict) for t in data):
        raise r.error("bus_fault", "must be an array of tables ([[bus_fault]])")
    from hil.campaign.bus_cases import read_bus_case
    from hil.fiu.faults import Wire
    from hil.fiu.plan import FaultFileError

    wire = Wire()
    cases: list[Any] = []
    for i, table in enumerate(data):
        key = f"bus_fault[{i + 1}]"
        try:
            case = read_bus_case(r.file, key, table, wire)
        except FaultFileError as exc:
            raise r.error(exc.key, exc.reason) from None
        if any(c.name == case.name for c in cases):
            raise r.error(f"{key}.name", f"{case.name!r} is used twice")
        cases.append(case)
    return tuple(cases)


NODE_KILL_VICTIMS: tuple[str, ...] = ("controller", "emulator")


def _node_kill(r: _Reader, data: Any) -> tuple[tuple[str, ...], int, bool]:
    if data is None:
        return (), 0, False
    table = r.table("node_kill", data)
    r.finish("node_kill", table, {"victims", "kills", "process_kill"})
    process_kill = table.get("process_kill", False)
    if not isinstance(process_kill, bool):
        raise r.error("node_kill.process_kill", f"must be true or false, got {process_kill!r}")
    victims = r.string_list("node_kill.victims", table.get("victims", list(NODE_KILL_VICTIMS)))
    for i, v in enumerate(victims):
        if v not in NODE_KILL_VICTIMS:
            raise r.error(f"node_kill.victims[{i + 1}]", f"must be one of {', '.join(NODE_KILL_VICTIMS)}, got {v!r}")
    return victims, r.integer("node_kill.kills", table.get("kills", 5), minimum=1), process_kill


def _e2e_residual(r: _Reader, data: Any) -> tuple[int, int]:
    if data is None:
        return 0, 48
    table = r.table("e2e_residual", data)
    r.finish("e2e_residual", table, {"frames", "frames_per_tick"})
    frames = r.integer("e2e_residual.frames", table.get("frames", 1_000_000), minimum=1)
    per_tick = r.integer("e2e_residual.frames_per_tick", table.get("frames_per_tick", 48), minimum=1)
    if per_tick > 48:
        raise r.error("e2e_residual.frames_per_tick", f"must be <= 48 (a tick reads 64 frames at most), got {per_tick}")
    return frames, per_tick


def packaged_campaigns() -> tuple[str, ...]:
    """Names of the campaigns shipped in ``hil/campaigns``."""
    return packaged_names("campaigns")


def load_campaign(path_or_name: str | Path) -> Campaign:
    """Load a campaign file, or a packaged campaign by name (``"smoke"``).

    Every scenario the campaign names is loaded once here, so a campaign that would fail on its
    first case fails before it starts.

    Raises
    ------
    CampaignError
        File missing, not TOML, any invalid key, or a named scenario that does not load (names the
        file, the key and the reason; a scenario's own :class:`~hil.scenario.ScenarioError` is its cause).
    """
    text, source, base_dir = read_source(path_or_name, "campaigns", CampaignError)
    return parse_campaign(text, source=source, base_dir=base_dir)


__all__ = [
    "DEFAULT_BATCH_SIZE",
    "HEALTH_METRIC_NAMES",
    "HEALTH_TEXT_NAMES",
    "METRIC_NAMES",
    "N_CHANNELS",
    "RESULT_METRIC_NAMES",
    "Campaign",
    "CampaignError",
    "FaultCase",
    "Tolerance",
    "load_campaign",
    "packaged_campaigns",
    "parse_campaign",
]
