"""Scenario files: one TOML file describes a run for the plant and the controller.

``load_scenario("paper")`` loads the packaged ``hil/scenarios/paper.toml``;
``load_scenario("runs/my.toml")`` (anything with a ``/`` or ending in ``.toml``)
loads a file.  Every key is checked: an unknown key, a wrong type or an
out-of-range value raises :class:`ScenarioError` naming the file, the key
(dotted path, e.g. ``fault[2].channel``) and the reason.

Layout (all keys optional unless noted; SI units, the unit is in the key name)::

    name = "paper"                      # default: the file stem
    description = "..."
    duration_s = 0.5                    # required, > 0
    control_period_s = 0.001            # > 0, <= duration_s
    seed = 0                            # int >= 0 (sensor noise, Monte Carlo)

    [plant]                             # ChannelParameters fields, applied to all channels
    supply_pressure = 21e6
    [[plant.channel]]                   # per-channel overrides: exactly 3 entries (1, 2, 3)
    kqx = 2.7
    [plant.rudder]                      # RudderParameters fields
    inertia = 13.5

    [sensors.position]                  # force, position, pressure, spool, rudder_angle, rudder_rate
    bias = 0.0
    drift_per_s = 0.0
    noise_std = 0.0

    [command]                           # kind = step | ramp | sine | chirp | csv
    kind = "step"
    amplitude_rad = 0.05

    [controller]                        # law (str) + scalar settings, validated by the controller
    law = "paper"
    k_s = 10.0

    [[fault]]                           # channel numbers are 1-based in files
    kind = "sensor_bias"
    sensor = "position"
    channel = 1
    bias = 10e-6
    start_s = 0.0                       # every fault: start_s >= 0 (default 0), end_s > start_s (default: none)

    # kind = the KIND of a hil.faults type; its other keys are that type's fields (docs/model.md):
    #   valve_null_bias  channel, current_A          hard_over     channel, current_A, ramp_s = 0
    #   oscillatory      channel, amplitude_A, frequency_hz, phase_rad = 0
    #   valve_jam        channel                     spurious_damping  channel
    #   pressure_loss    channel, final_pressure_Pa = 0, ramp_s = 0.05
    #   silent_channel   channel
    #   sensor_bias      sensor, channel, bias       sensor_drift  sensor, channel, rate_per_s
    #   sensor_noise     sensor, channel, std        sensor_stuck  sensor, channel
    #   sensor_gain      sensor, channel, gain
    #   sensor_spike     sensor, channel, amplitude, width_s = 0.001, period_s (none: one spike)
    # (sensor: force, position, pressure, spool, rudder_angle, rudder_rate; no channel for the rudder ones)

    [[load]]                            # external torque M_L on the rudder: constant | step, sine, table
    kind = "sine"
    amplitude_Nm = 500.0
    frequency_hz = 1.0

Defaults not given in a file are the seed paper's (``hil.params``), including the
``KQx`` mismatch 2.7 / 2.8 / 2.9.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar, cast, overload

from hil.faults import (
    FAULT_TYPES,
    LOAD_TYPES,
    RUDDER_SENSORS,
    SENSOR_NAMES,
    ConstantLoad,
    Fault,
    FaultError,
    FaultSet,
    LoadTorque,
    SensorConfig,
    SensorFault,
    SensorSpec,
    TimedFault,
)
from hil.params import N_CHANNELS, ChannelParameters, RigParameters, RudderParameters

COMMAND_KINDS: tuple[str, ...] = ("step", "ramp", "sine", "chirp", "csv")
_FAULT_OF_KIND: dict[str, type[TimedFault]] = {cls.KIND: cls for cls in FAULT_TYPES}
_LOAD_OF_KIND: dict[str, type[TimedFault]] = {"step": ConstantLoad, **{cls.KIND: cls for cls in LOAD_TYPES}}
FAULT_KINDS: tuple[str, ...] = tuple(_FAULT_OF_KIND)
"""The ``kind`` of a ``[[fault]]`` table: the ``KIND`` of each :data:`hil.faults.FAULT_TYPES` member."""
LOAD_KINDS: tuple[str, ...] = tuple(_LOAD_OF_KIND)
"""The ``kind`` of a ``[[load]]`` table (``step`` is ``constant`` starting at ``start_s``)."""


class RigFileError(ValueError):
    """A file of the rig's TOML formats (scenario, campaign, fault file) that cannot be used (a base).

    Attributes
    ----------
    file : str
        The file (or packaged name).
    key : str
        Dotted key path, e.g. ``plant.channel[2].kqx`` (empty for the whole file).
    reason : str
        What is wrong.
    """

    def __init__(self, file: str, key: str, reason: str):
        self.file = file
        self.key = key
        self.reason = reason
        super().__init__(f"{file}: {key}: {reason}" if key else f"{file}: {reason}")


class ScenarioError(RigFileError):
    """A scenario file that cannot be used: ``file``, dotted ``key`` (``plant.channel[2].kqx``) and ``reason``."""


# --------------------------------------------------------------------------- dataclasses


DEFAULT_LAW = "paper-diag"
"""The law a scenario that names none runs: the paper's law with its diagonal ``k`` per state, the
paper-family law that synchronises (``paper``, the law as written, does not: its scalar ``k`` cancels
inside the boundary layer, docs/controller.md)."""


@dataclass(frozen=True)
class CommandSpec:
    """The rudder angle command, parsed and validated (the generator is the controller's).

    Attributes
    ----------
    kind : str
        ``step``, ``ramp``, ``sine``, ``chirp`` or ``csv``.
    amplitude_rad : float
        Step size, ramp end value, sine / chirp amplitude [rad].
    start_s : float
        When the command starts [s].
    offset_rad : float
        Constant added to the command [rad].
    rate_rad_s : float or None
        Ramp rate [rad/s] (ramp only, > 0).
    frequency_hz : float or None
        Sine frequency [Hz] (sine only, > 0).
    f0_hz, f1_hz : float or None
        Chirp start and end frequencies [Hz] (chirp only, > 0).
    sweep_s : float or None
        Chirp sweep duration [s] (default: from ``start_s`` to the end of the run).
    path : Path or None
        CSV file (csv only) with columns ``t_s, theta_rad``; relative paths are
        relative to the scenario file.
    """

    kind: str
    amplitude_rad: float = 0.0
    start_s: float = 0.0
    offset_rad: float = 0.0
    rate_rad_s: float | None = None
    frequency_hz: float | None = None
    f0_hz: float | None = None
    f1_hz: float | None = None
    sweep_s: float | None = None
    path: Path | None = None


@dataclass(frozen=True)
class ControllerSpec:
    """Which law and settings the controller uses (validated by the controller code).

    Attributes
    ----------
    law : str or None
        Law name; None: :data:`DEFAULT_LAW`.
    settings : dict
        Scalar settings by name (ints are given as floats).
    """

    law: str | None = None
    settings: Mapping[str, float | str | bool] = field(default_factory=dict)


@dataclass(frozen=True)
class Scenario:
    """A whole run.

    Attributes
    ----------
    name, description : str
    duration_s : float
        Run length [s].
    control_period_s : float
        Controller period [s].
    params : RigParameters
        The rig (paper defaults with the file's overrides).
    sensors : SensorConfig
        Baseline sensor imperfections.
    faults : FaultSet
        Faults and load torque profiles (channels 0-based).
    command : CommandSpec
    controller : ControllerSpec
    seed : int
    source : str
        Where the scenario came from (file path or ``package:hil/scenarios/<name>.toml``).
    """

    name: str
    description: str
    duration_s: float
    control_period_s: float
    params: RigParameters
    sensors: SensorConfig
    faults: FaultSet
    command: CommandSpec
    controller: ControllerSpec
    seed: int
    source: str = ""

    @property
    def load(self) -> tuple[LoadTorque, ...]:
        """The external load torque profiles (also part of :attr:`faults`)."""
        return self.faults.loads

    @property
    def n_periods(self) -> int:
        """Number of control periods in the run."""
        return round(self.duration_s / self.control_period_s)


# --------------------------------------------------------------------------- reading helpers


def checked_number(value: Any, *, minimum: float | None = None, positive: bool = False) -> float:
    """``value`` of a TOML file as a finite float (bools refused), optionally > 0 or >= ``minimum``.

    Raises
    ------
    ValueError
        With the reason alone ("must be a number, got ..."); the file readers add file and key.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"must be a number, got {type(value).__name__} {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise ValueError(f"must be finite, got {out}")
    if positive and not out > 0.0:
        raise ValueError(f"must be > 0, got {out}")
    if minimum is not None and out < minimum:
        raise ValueError(f"must be >= {minimum}, got {out}")
    return out


class _Table:
    """One TOML table being read: typed getters, and a check that nothing is left over.

    Errors are :attr:`error_type` (a fault file's reader raises its own subclass).
    """

    error_type: ClassVar[type[ScenarioError]] = ScenarioError

    def __init__(self, file: str, path: str, data: Any):
        self.file = file
        self.path = path
        if not isinstance(data, dict):
            raise self.error_type(file, path, f"must be a table, got {type(data).__name__}")
        self.data: dict[str, Any] = data
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def error(self, name: str, reason: str) -> ScenarioError:
        return self.error_type(self.file, self.key(name), reason)

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str) -> Any:
        self.used.add(name)
        return self.data[name]

    @overload
    def number(
        self, name: str, default: float, *, required: bool = False, minimum: float | None = None, positive: bool = False
    ) -> float: ...

    @overload
    def number(
        self,
        name: str,
        default: None = None,
        *,
        required: bool = False,
        minimum: float | None = None,
        positive: bool = False,
    ) -> float | None: ...

    def number(
        self,
        name: str,
        default: float | None = None,
        *,
        required: bool = False,
        minimum: float | None = None,
        positive: bool = False,
    ) -> float | None:
        if name not in self.data:
            if required:
                raise self.error(name, "is required")
            return default
        try:
            return checked_number(self.raw(name), minimum=minimum, positive=positive)
        except ValueError as exc:
            raise self.error(name, str(exc)) from None

    def req_number(self, name: str, *, minimum: float | None = None, positive: bool = False) -> float:
        value = self.number(name, required=True, minimum=minimum, positive=positive)
        assert value is not None
        return value

    def string(self, name: str, default: str | None = None, *, required: bool = False) -> str | None:
        if name not in self.data:
            if required:
                raise self.error(name, "is required")
            return default
        value = self.raw(name)
        if not isinstance(value, str):
            raise self.error(name, f"must be a string, got {type(value).__name__} {value!r}")
        return value

    def integer(self, name: str, default: int, *, minimum: int | None = None, maximum: int | None = None) -> int:
        if name not in self.data:
            return default
        value = self.raw(name)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(name, f"must be an integer, got {type(value).__name__} {value!r}")
        if minimum is not None and value < minimum:
            raise self.error(name, f"must be >= {minimum}, got {value}")
        if maximum is not None and value > maximum:
            raise self.error(name, f"must be <= {maximum}, got {value}")
        return value

    def channel(self, name: str = "channel", *, required: bool = True) -> int | None:
        """A 1-based channel number in the file, returned 0-based."""
        if name not in self.data:
            if required:
                raise self.error(name, f"is required (1..{N_CHANNELS})")
            return None
        value = self.raw(name)
        if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= N_CHANNELS:
            raise self.error(name, f"must be an integer channel number 1..{N_CHANNELS}, got {value!r}")
        return value - 1

    def sub(self, name: str) -> _Table | None:
        if name not in self.data:
            return None
        return type(self)(self.file, self.key(name), self.raw(name))

    def finish(self, context: str = "") -> None:
        """Reject keys nobody read (``context`` says for what, e.g. "command kind step")."""
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            reason = "unknown key" + (f" for {context}" if context else "")
            if unknown[1:]:
                reason += f" (also unknown: {', '.join(unknown[1:])})"
            raise self.error(unknown[0], reason)


def _array_of_tables(parent: _Table, name: str) -> list[_Table]:
    if not parent.has(name):
        return []
    value = parent.raw(name)
    if not isinstance(value, list):
        raise parent.error(name, f"must be an array of tables ([[{parent.key(name)}]]), got {type(value).__name__}")
    return [_Table(parent.file, f"{parent.key(name)}[{i + 1}]", item) for i, item in enumerate(value)]


def _window(t: _Table) -> tuple[float, float | None]:
    start = t.number("start_s", 0.0, minimum=0.0)
    end = t.number("end_s")
    assert start is not None
    if end is not None and end <= start:
        raise t.error("end_s", f"must be > start_s ({start} s), got {end}")
    return start, end


# --------------------------------------------------------------------------- sections


def _field_key(where: str, message: str, values: Mapping[str, float]) -> str:
    """The dotted key of the parameter a ``hil.params`` validation message names."""
    for name in values:
        if f".{name} " in message:
            return f"{where}.{name}"
    return where


def _read_params(file: str, root: _Table) -> RigParameters:
    base = RigParameters.paper()
    plant = root.sub("plant")
    if plant is None:
        return base
    channel_fields = {f.name for f in fields(ChannelParameters)}
    rudder_fields = {f.name for f in fields(RudderParameters)}

    def overrides(table: _Table, allowed: set[str], what: str) -> dict[str, float]:
        out: dict[str, float] = {}
        for name in list(table.data):
            if name in ("channel", "rudder") and table is plant:
                continue
            if name not in allowed:
                raise table.error(name, f"unknown {what} parameter (known: {', '.join(sorted(allowed))})")
            value = table.number(name)
            assert value is not None
            out[name] = value
        return out

    common = overrides(plant, channel_fields, "channel")
    channel_tables = _array_of_tables(plant, "channel")
    if channel_tables and len(channel_tables) != N_CHANNELS:
        raise plant.error("channel", f"needs exactly {N_CHANNELS} [[plant.channel]] entries, got {len(channel_tables)}")
    chans = []
    for n, ch in enumerate(base.channels):
        values = {**common}
        if channel_tables:
            values.update(overrides(channel_tables[n], channel_fields, "channel"))
            channel_tables[n].finish()
        try:
            chans.append(dataclasses.replace(ch, **values))
        except (ValueError, TypeError) as exc:
            where = f"plant.channel[{n + 1}]" if channel_tables else "plant"
            raise ScenarioError(file, _field_key(where, str(exc), values), str(exc)) from exc
    rudder = base.rudder
    rudder_table = plant.sub("rudder")
    if rudder_table is not None:
        rudder_values = overrides(rudder_table, rudder_fields, "rudder")
        try:
            rudder = dataclasses.replace(rudder, **rudder_values)
        except (ValueError, TypeError) as exc:
            raise ScenarioError(file, _field_key("plant.rudder", str(exc), rudder_values), str(exc)) from exc
        rudder_table.finish()
    plant.finish()
    return RigParameters(channels=tuple(chans), rudder=rudder)


def _read_sensors(root: _Table) -> SensorConfig:
    sensors = root.sub("sensors")
    if sensors is None:
        return SensorConfig()
    specs: dict[str, SensorSpec] = {}
    for name in list(sensors.data):
        if name not in SENSOR_NAMES:
            raise sensors.error(name, f"unknown sensor (known: {', '.join(SENSOR_NAMES)})")
        t = sensors.sub(name)
        assert t is not None
        bias = t.number("bias", 0.0)
        drift = t.number("drift_per_s", 0.0)
        std = t.number("noise_std", 0.0, minimum=0.0)
        t.finish()
        assert bias is not None and drift is not None and std is not None
        specs[name] = SensorSpec(bias=bias, drift_per_s=drift, noise_std=std)
    sensors.finish()
    return SensorConfig(**specs)


def _read_command(file: str, root: _Table, scenario_dir: Path | None) -> CommandSpec:
    t = root.sub("command")
    if t is None:
        raise ScenarioError(file, "command", "is required ([command] with kind = step | ramp | sine | chirp | csv)")
    kind = t.string("kind", required=True)
    if kind not in COMMAND_KINDS:
        raise t.error("kind", f"must be one of {', '.join(COMMAND_KINDS)}, got {kind!r}")
    start = t.number("start_s", 0.0, minimum=0.0)
    offset = t.number("offset_rad", 0.0)
    assert start is not None and offset is not None
    spec = CommandSpec(kind=kind, start_s=start, offset_rad=offset)
    if kind == "step":
        spec = dataclasses.replace(spec, amplitude_rad=t.req_number("amplitude_rad"))
    elif kind == "ramp":
        spec = dataclasses.replace(
            spec, amplitude_rad=t.req_number("amplitude_rad"), rate_rad_s=t.req_number("rate_rad_s", positive=True)
        )
    elif kind == "sine":
        spec = dataclasses.replace(
            spec, amplitude_rad=t.req_number("amplitude_rad"), frequency_hz=t.req_number("frequency_hz", positive=True)
        )
    elif kind == "chirp":
        spec = dataclasses.replace(
            spec,
            amplitude_rad=t.req_number("amplitude_rad"),
            f0_hz=t.req_number("f0_hz", positive=True),
            f1_hz=t.req_number("f1_hz", positive=True),
            sweep_s=t.number("sweep_s", positive=True),
        )
    else:  # csv
        raw = t.string("path", required=True)
        assert raw is not None
        path = Path(raw)
        if not path.is_absolute() and scenario_dir is not None:
            path = scenario_dir / path
        if not path.is_file():
            raise t.error("path", f"CSV file not found: {path}")
        spec = dataclasses.replace(spec, path=path)
    t.finish(f"command kind {kind!r}")  # keys of other kinds are errors too
    return spec


def _read_controller(root: _Table) -> ControllerSpec:
    t = root.sub("controller")
    if t is None:
        return ControllerSpec()
    law = t.string("law")
    settings: dict[str, float | str | bool] = {}
    for name in list(t.data):
        if name == "law":
            continue
        value = t.raw(name)
        if isinstance(value, (bool, str)):
            settings[name] = value
        elif isinstance(value, (int, float)):
            settings[name] = float(value)
        else:
            raise t.error(name, f"must be a number, string or boolean, got {type(value).__name__}")
    t.finish()
    return ControllerSpec(law=law, settings=settings)


def _fault_fields(t: _Table, cls: type[TimedFault], given: dict[str, Any]) -> TimedFault:
    """``cls`` built from table ``t``: its numeric fields read with the bounds :func:`hil.faults.number` gave
    them (``given``: the fields already read, e.g. sensor and channel); the window from ``start_s``/``end_s``."""
    start, end = _window(t)
    values = dict(given)
    for f in fields(cls):
        if not f.init or f.kw_only or f.name in values:
            continue
        meta = f.metadata
        if meta.get("number"):
            required = f.default is dataclasses.MISSING
            values[f.name] = t.number(
                f.name,
                None if required else cast(float | None, f.default),
                required=required,
                minimum=meta["minimum"],
                positive=meta["positive"],
            )
        elif meta.get("numbers"):
            value = t.raw(f.name) if t.has(f.name) else None
            if value is None:
                raise t.error(f.name, "is required (array of numbers)")
            if not isinstance(value, list) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
            ):
                raise t.error(f.name, "must be an array of numbers")
            values[f.name] = tuple(float(v) for v in value)
    try:
        return cls(**values, start_s=start, end_s=end)
    except FaultError as exc:  # a check across fields (e.g. TableLoad's times): name the field it names
        named = [f.name for f in fields(cls) if f"{cls.__name__}.{f.name}" in str(exc)]
        raise (t.error(named[0], str(exc)) if named else ScenarioError(t.file, t.path, str(exc))) from exc


def _read_fault(t: _Table) -> Fault:
    """One ``[[fault]]`` table (also the campaign files' fault cases)."""
    kind = t.string("kind", required=True)
    cls = _FAULT_OF_KIND.get(kind or "")
    if cls is None:
        raise t.error("kind", f"must be one of {', '.join(FAULT_KINDS)}, got {kind!r}")
    given: dict[str, Any] = {}
    if issubclass(cls, SensorFault):
        sensor = t.string("sensor", required=True)
        if sensor not in SENSOR_NAMES:
            raise t.error("sensor", f"must be one of {', '.join(SENSOR_NAMES)}, got {sensor!r}")
        if sensor in RUDDER_SENSORS:
            if t.has("channel"):
                raise t.error("channel", f"not allowed for the single {sensor} sensor")
            given = {"sensor": sensor, "channel": None}
        else:
            given = {"sensor": sensor, "channel": t.channel()}
    else:
        given = {"channel": t.channel()}
    fault = _fault_fields(t, cls, given)
    t.finish(f"fault kind {kind!r}")
    return fault  # type: ignore[return-value]  # a FAULT_TYPES member


def _read_load(t: _Table) -> LoadTorque:
    """One ``[[load]]`` table."""
    kind = t.string("kind", required=True)
    cls = _LOAD_OF_KIND.get(kind or "")
    if cls is None:
        raise t.error("kind", f"must be one of {', '.join(LOAD_KINDS)}, got {kind!r}")
    load = _fault_fields(t, cls, {})
    t.finish(f"load kind {kind!r}")
    return load  # type: ignore[return-value]  # a LOAD_TYPES member


# --------------------------------------------------------------------------- entry points


def packaged_names(folder: str) -> tuple[str, ...]:
    """Names of the TOML files shipped in ``hil/<folder>`` (without ``.toml``), sorted."""
    package = importlib.resources.files("hil") / folder
    return tuple(sorted(p.name[:-5] for p in package.iterdir() if p.name.endswith(".toml")))


def packaged_scenarios() -> tuple[str, ...]:
    """Names of the scenarios shipped in ``hil/scenarios``."""
    return packaged_names("scenarios")


def parse_scenario(text: str, *, source: str = "<string>", base_dir: Path | None = None) -> Scenario:
    """Parse scenario TOML ``text``; ``source`` names it in errors, ``base_dir`` resolves CSV paths."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(source, "", f"not valid TOML: {exc}") from exc
    root = _Table(source, "", data)
    default_name = Path(source).stem if source and not source.startswith("<") else "scenario"
    name = root.string("name", default_name)
    description = root.string("description", "")
    duration = root.req_number("duration_s", positive=True)
    period = root.number("control_period_s", 1e-3, positive=True)
    assert name is not None and description is not None and period is not None
    if period > duration:
        raise root.error("control_period_s", f"must be <= duration_s ({duration} s), got {period}")
    seed = root.integer("seed", 0, minimum=0)
    params = _read_params(source, root)
    sensors = _read_sensors(root)
    command = _read_command(source, root, base_dir)
    controller = _read_controller(root)
    faults: list[Fault] = []
    for t in _array_of_tables(root, "fault"):
        try:
            faults.append(_read_fault(t))
        except FaultError as exc:
            raise ScenarioError(source, t.path, str(exc)) from exc
    for t in _array_of_tables(root, "load"):
        try:
            faults.append(_read_load(t))
        except FaultError as exc:
            raise ScenarioError(source, t.path, str(exc)) from exc
    root.finish()
    return Scenario(
        name=name,
        description=description,
        duration_s=duration,
        control_period_s=period,
        params=params,
        sensors=sensors,
        faults=FaultSet(tuple(faults)),
        command=command,
        controller=controller,
        seed=seed,
        source=source,
    )


def read_source(
    path_or_name: str | Path, folder: str, error: type[RigFileError], what: str | None = None
) -> tuple[str, str, Path | None]:
    """The text of a file, or of a TOML file packaged in ``hil/<folder>`` by name: ``(text, source, base_dir)``.

    Anything with a ``/`` or ending in ``.toml`` is a path; ``source`` names it in errors (a packaged one as
    ``package:hil/<folder>/<name>.toml``), ``base_dir`` is the folder relative paths in it start from (None for
    a packaged file).  ``error`` is the reader's own error type; ``what`` names the kind of file in it (default:
    ``folder`` without its plural ``s``).
    """
    text_path = str(path_or_name)
    if isinstance(path_or_name, Path) or "/" in text_path or text_path.endswith(".toml"):
        path = Path(path_or_name)
        try:
            return path.read_text(encoding="utf-8"), str(path), path.parent
        except OSError as exc:
            raise error(str(path), "", f"cannot read: {exc.strerror or exc}") from exc
    resource = importlib.resources.files("hil") / folder / f"{text_path}.toml"
    if not resource.is_file():
        known = ", ".join(packaged_names(folder))
        raise error(text_path, "", f"no packaged {what or folder[:-1]} of that name (known: {known})")
    return resource.read_text(encoding="utf-8"), f"package:hil/{folder}/{text_path}.toml", None


def load_scenario(path_or_name: str | Path) -> Scenario:
    """Load a scenario file, or a packaged scenario by name (``"paper"``).

    Raises
    ------
    ScenarioError
        File missing, not TOML, or any invalid key (names file, key and reason).
    """
    text, source, base_dir = read_source(path_or_name, "scenarios", ScenarioError)
    return parse_scenario(text, source=source, base_dir=base_dir)
