"""Declarative telemetry schemas: which series a process logs, where, and in what unit.

A :class:`TelemetrySchema` is an ordered list of :class:`Series`. The position of a
series in the list is its column in the :class:`~hil.telemetry.buffer.TickBuffer`
row the real-time tick fills, so the tick looks a column up once at start-up
(:meth:`TelemetrySchema.index`) and then writes plain floats.

Values are pushed in SI units (rad, N, m, Pa, A, s, fraction). Each series carries a
display ``scale`` and ``unit`` (e.g. rad -> deg, s -> us) applied by the publisher,
off the real-time path.

Series that share an entity path are sent as one multi-instance ``Scalars`` entity
(one plotted line per series, legend from :attr:`Series.label`). Rerun's cost is per
entity and per call, almost independent of the number of rows (about 40-80 us per
entity per batch measured with 0.41), so grouping the three channels of one quantity
into one entity keeps the publisher at a few percent of a core.

This module does not import Rerun.
"""

from __future__ import annotations

import functools
import math
import re
import struct
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
import numpy.typing as npt

from hil.params import N_CHANNELS, N_STATES, POSITION, PRESSURE, SPOOL, THETA

_ENTITY_PATH_RE = re.compile(r"^(/[A-Za-z0-9_.\-]+)+$")
_NAME_RE = re.compile(r"^[a-z][a-z0-9_]*$")
_SOURCE_RE = re.compile(r"^[a-z][a-z0-9_]*$")

#: Causes a received frame can be classified under by the controller's frame checker,
#: in the order the ``/bus/frames/controller`` entity lists them. ``ok`` counts accepted frames.
FRAME_CAUSES: tuple[str, ...] = (
    "ok",
    "skipped",
    "repeated",
    "wrong_sequence",
    "bad_crc",
    "bad_length",
    "unknown_id",
    "id_type_mismatch",
    "not_data",
    "decode_error",
)
"""In :class:`hil.wire.codec.RxStatus` order (tested), so a tick copies the codec's counts in one store."""

#: Channel health states, as pushed in the ``health_<n>`` series.
HEALTH_STATES: Mapping[int, str] = MappingProxyType({0: "ok", 1: "suspect", 2: "failed", 3: "readmitting"})

RAD_TO_DEG = 180.0 / math.pi


class SchemaError(ValueError):
    """A telemetry schema is malformed (duplicate name, bad entity path, mixed units in an entity...)."""


@dataclass(frozen=True)
class Series:
    """One scalar signal logged once per tick.

    Attributes
    ----------
    name : str
        Key unique within a schema (``[a-z][a-z0-9_]*``), e.g. ``"force_1"``. The tick
        finds its column with :meth:`TelemetrySchema.index`.
    entity_path : str
        Rerun entity path, e.g. ``"/force/controller"``. Series sharing a path become
        instances of one multi-instance entity (one line each).
    unit : str
        Display unit after scaling, e.g. ``"deg"``, ``"us"``, ``"N"``; ``""`` for counts.
    scale : float
        Display value = pushed SI value * ``scale`` (e.g. ``180/pi`` for rad -> deg).
    label : str
        Legend text of the line, e.g. ``"F1"``.
    view : str
        Key of the blueprint view that shows it (see :data:`hil.telemetry.blueprint.VIEWS`).
    labels : Mapping[str, str]
        Free-form tags (``channel``, ``source``, ``quantity``...) for tooling and docs.
    """

    name: str
    entity_path: str
    unit: str
    label: str
    view: str
    scale: float = 1.0
    labels: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not _NAME_RE.match(self.name):
            raise SchemaError(f"series name {self.name!r}: must match {_NAME_RE.pattern}")
        if not _ENTITY_PATH_RE.match(self.entity_path):
            raise SchemaError(
                f"series {self.name!r}: entity path {self.entity_path!r} must be '/'-separated "
                "parts of letters, digits, '_', '-', '.'"
            )
        if not (math.isfinite(self.scale) and self.scale != 0.0):
            raise SchemaError(f"series {self.name!r}: scale must be finite and non-zero, got {self.scale!r}")
        # Freeze the tags so a schema stays immutable.
        object.__setattr__(self, "labels", MappingProxyType(dict(self.labels)))

    def __reduce__(self) -> tuple[object, ...]:
        # A mappingproxy does not pickle; the publisher process gets schemas by pickle.
        return (Series, (self.name, self.entity_path, self.unit, self.label, self.view, self.scale, dict(self.labels)))


@dataclass(frozen=True)
class EntityGroup:
    """The series that are sent together as one Rerun entity.

    Attributes
    ----------
    entity_path : str
        The shared entity path.
    columns : tuple of int
        Columns of the tick row, in instance order.
    series : tuple of Series
        The series, in instance order.
    """

    entity_path: str
    columns: tuple[int, ...]
    series: tuple[Series, ...]

    @property
    def scales(self) -> tuple[float, ...]:
        """Display scale of each instance."""
        return tuple(s.scale for s in self.series)


class TelemetrySchema:
    """An ordered, validated set of series logged by one source (process role).

    Parameters
    ----------
    source : str
        Who logs it: ``"controller"``, ``"plant"``, ... Used for the drop-counter and
        event entity paths (``/telemetry/<source>/dropped``, ``/events/<source>``).
    series : iterable of Series
        The series; their order defines the tick-row columns.

    Raises
    ------
    SchemaError
        On an empty schema, duplicate names, or series of one entity with different units.
    """

    def __init__(
        self,
        source: str,
        series: Iterable[Series],
        *,
        inputs: Sequence[tuple[str, int]] = (),
        derive: Derivation | None = None,
    ) -> None:
        if not _SOURCE_RE.match(source):
            raise SchemaError(f"schema source {source!r}: must match {_SOURCE_RE.pattern}")
        self.source = source
        self.series: tuple[Series, ...] = tuple(series)
        if not self.series:
            raise SchemaError(f"schema {source!r}: no series")
        self._index: dict[str, int] = {}
        for i, s in enumerate(self.series):
            if s.name in self._index:
                raise SchemaError(f"schema {source!r}: duplicate series name {s.name!r}")
            self._index[s.name] = i
        reserved = (self.drop_entity_path, self.event_entity_path)
        groups: dict[str, list[int]] = {}
        for i, s in enumerate(self.series):
            if s.entity_path in reserved:
                raise SchemaError(f"schema {source!r}: series {s.name!r} uses reserved path {s.entity_path!r}")
            groups.setdefault(s.entity_path, []).append(i)
        self.groups: tuple[EntityGroup, ...] = tuple(
            EntityGroup(path, tuple(cols), tuple(self.series[c] for c in cols)) for path, cols in groups.items()
        )
        for g in self.groups:
            units = {s.unit for s in g.series}
            if len(units) != 1:
                raise SchemaError(
                    f"schema {source!r}: entity {g.entity_path!r} mixes units {sorted(units)} "
                    f"(series {[s.name for s in g.series]})"
                )
        # Raw input blocks follow the series: the tick writes them, the publisher derives from them.
        self.inputs: tuple[tuple[str, int], ...] = tuple((str(n), int(w)) for n, w in inputs)
        self._inputs: dict[str, slice] = {}
        column = len(self.series)
        for name, width in self.inputs:
            if not _NAME_RE.match(name) or name in self._index or name in self._inputs:
                raise SchemaError(f"schema {source!r}: input {name!r} must be a new name matching {_NAME_RE.pattern}")
            if width < 1:
                raise SchemaError(f"schema {source!r}: input {name!r} must have width >= 1, got {width}")
            self._inputs[name] = slice(column, column + width)
            column += width
        self._n_columns = column
        self.derive = derive
        self.derived: tuple[str, ...] = tuple(derive.outputs) if derive is not None else ()
        for name in self.derived:
            if name not in self._index:
                raise SchemaError(f"schema {source!r}: derived series {name!r} is not a series of the schema")

    @property
    def n_fields(self) -> int:
        """Number of columns of a tick row: one per series, then the input blocks."""
        return self._n_columns

    def input_slice(self, name: str) -> slice:
        """Columns of input block ``name`` in the tick row.

        Raises
        ------
        KeyError
            If the schema has no such input.
        """
        try:
            return self._inputs[name]
        except KeyError:
            raise KeyError(f"schema {self.source!r} has no input {name!r}; inputs: {list(self._inputs)}") from None

    def contiguous(self, names: Sequence[str]) -> slice:
        """The columns of ``names`` as one slice, so a tick can write them through one view.

        Raises
        ------
        SchemaError
            If the series do not sit next to each other in this order.
        """
        cols = self.indices(names)
        if list(cols) != list(range(cols[0], cols[0] + len(cols))):
            raise SchemaError(f"schema {self.source!r}: series {list(names)} are not contiguous (columns {cols})")
        return slice(cols[0], cols[0] + len(cols))

    def packer(self, names: Sequence[str], row: npt.NDArray[np.float64]) -> Callable[..., None]:
        """A function that stores one value per series of ``names`` into ``row`` with one ``struct.pack_into``.

        For a tick's own scalars: ``pack(a, b, c)`` costs about what one numpy item store does.
        ``row`` is a C-contiguous float64 row of this schema (the node's working row).

        Raises
        ------
        SchemaError
            If the series are not contiguous (see :meth:`contiguous`).
        ValueError
            If ``row`` is not a contiguous float64 row of ``n_fields``.
        """
        block = self.contiguous(names)
        if row.shape != (self.n_fields,) or row.dtype != np.float64 or not row.flags.c_contiguous:
            raise ValueError(f"schema {self.source!r}: packer needs a contiguous float64 row of {self.n_fields}")
        target = row.data.cast("B")[block.start * 8 : block.stop * 8]
        # A partial, not a closure: no Python frame of its own on the tick's path.
        return functools.partial(struct.Struct(f"<{len(names)}d").pack_into, target, 0)

    @property
    def names(self) -> tuple[str, ...]:
        """Series names in column order."""
        return tuple(s.name for s in self.series)

    @property
    def drop_entity_path(self) -> str:
        """Entity of the cumulative count of rows dropped from this source's buffer."""
        return f"/telemetry/{self.source}/dropped"

    @property
    def event_entity_path(self) -> str:
        """Entity of this source's text-log events."""
        return f"/events/{self.source}"

    def index(self, name: str) -> int:
        """Column of series ``name`` in the tick row.

        Raises
        ------
        KeyError
            If there is no such series (the message lists the schema).
        """
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"schema {self.source!r} has no series {name!r}") from None

    def indices(self, names: Sequence[str]) -> tuple[int, ...]:
        """Columns of several series, in the given order."""
        return tuple(self.index(n) for n in names)

    def __reduce__(self) -> tuple[object, ...]:
        return (_rebuild_schema, (self.source, self.series, self.inputs, self.derive))

    def __repr__(self) -> str:
        return (
            f"TelemetrySchema({self.source!r}, {len(self.series)} series, {len(self.groups)} entities, "
            f"{self.n_fields} columns)"
        )


def _rebuild_schema(
    source: str, series: tuple[Series, ...], inputs: tuple[tuple[str, int], ...], derive: Derivation | None
) -> TelemetrySchema:
    return TelemetrySchema(source, series, inputs=inputs, derive=derive)


class Derivation:
    """Series the publisher computes from the tick's raw columns, off the real-time path.

    A tick should only copy what it already has (measurements, the law's output buffers)
    into its row; norms, spreads and means are computed here, on whole batches of rows, in
    the publisher process. Subclasses list the series they fill in :attr:`outputs` and
    implement :meth:`__call__`; they must be picklable (module-level, plain attributes).
    """

    outputs: tuple[str, ...] = ()

    def __call__(self, schema: TelemetrySchema, values: npt.NDArray[np.float64]) -> None:
        """Fill the derived columns of ``values`` (shape (n, n_fields)) in place."""
        raise NotImplementedError


class ControllerDerivation(Derivation):
    """``rudder_estimated``, ``force_spread`` and the law's error norms, from the raw controller row.

    Inputs used: ``law_rows`` (the law's tick rows ``[x_hat (3); x_M; e (3); Delta e (3); E (3)]``
    by 6 states) and ``state_scale`` (typical magnitude of each state: the norms are of scaled
    errors, since the states mix metres and pascals).
    """

    outputs = (
        "rudder_estimated",
        "force_spread",
        *(f"error_norm_{n}" for n in range(1, N_CHANNELS + 1)),
        *(f"sync_error_norm_{n}" for n in range(1, N_CHANNELS + 1)),
    )

    def __call__(self, schema: TelemetrySchema, values: npt.NDArray[np.float64]) -> None:
        n = values.shape[0]
        if n == 0:
            return
        rows = values[:, schema.input_slice("law_rows")].reshape(n, 4 * N_CHANNELS + 1, -1)
        scale = values[:, schema.input_slice("state_scale")]
        values[:, schema.index("rudder_estimated")] = rows[:, :N_CHANNELS, 0].mean(axis=1)
        force = values[:, list(schema.indices([f"force_{c}" for c in range(1, N_CHANNELS + 1)]))]
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows (no force frame) give NaN
            values[:, schema.index("force_spread")] = np.nanmax(force, axis=1) - np.nanmin(force, axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / scale[:, np.newaxis, :]
            error = rows[:, N_CHANNELS + 1 : 2 * N_CHANNELS + 1] * inv
            sync = rows[:, 2 * N_CHANNELS + 1 : 3 * N_CHANNELS + 1] * inv
        for c in range(N_CHANNELS):
            values[:, schema.index(f"error_norm_{c + 1}")] = np.sqrt(np.einsum("ij,ij->i", error[:, c], error[:, c]))
            values[:, schema.index(f"sync_error_norm_{c + 1}")] = np.sqrt(np.einsum("ij,ij->i", sync[:, c], sync[:, c]))


def _per_channel(
    stem: str, entity_path: str, unit: str, scale: float, view: str, label: str, source: str, quantity: str
) -> list[Series]:
    return [
        Series(
            name=f"{stem}_{n}",
            entity_path=entity_path,
            unit=unit,
            scale=scale,
            label=label.format(n=n),
            view=view,
            labels={"channel": str(n), "source": source, "quantity": quantity},
        )
        for n in range(1, N_CHANNELS + 1)
    ]


def _force_spread(source: str) -> Series:
    return Series(
        "force_spread",
        f"/force/spread/{source}",
        "N",
        "spread (max-min)",
        "spread",
        labels={"source": source, "quantity": "force_spread"},
    )


def _measured(source: str) -> list[Series]:
    """Forces, piston positions, load pressures and spools seen by ``source``, in that (row) order."""
    out: list[Series] = []
    out += _per_channel("force", f"/force/{source}", "N", 1.0, "forces", "F{n}", source, "force")
    out += _per_channel(
        "position", f"/piston/position/{source}", "mm", 1e3, "positions", "x{n}", source, "piston_position"
    )
    out += _per_channel(
        "pressure", f"/pressure/load/{source}", "bar", 1e-5, "pressures", "p_L{n}", source, "load_pressure"
    )
    out += _per_channel("spool", f"/spool/position/{source}", "um", 1e6, "spools", "x_v{n}", source, "spool")
    return out


def _currents(source: str) -> list[Series]:
    return _per_channel("current", f"/servo/current/{source}", "mA", 1e3, "currents", "i{n}", source, "current")


#: Series of the controller row in the order of the law's output buffer (:class:`hil.control.laws.LawOutputs`
#: rows ``current_A, current_unsaturated_A, sigma, switching_A, z_A, force_eq_A``): the law writes them in place.
LAW_OUTPUT_SERIES: tuple[str, ...] = tuple(
    f"{stem}_{n}"
    for stem in ("current", "current_unsat", "sliding", "switching", "z", "force_eq")
    for n in range(1, N_CHANNELS + 1)
)

#: Series of the controller row in the order of :class:`hil.rig.frames.Feedback`'s sample block.
FEEDBACK_SERIES: tuple[str, ...] = tuple(
    f"{stem}_{n}" for stem in ("force", "position", "pressure", "spool") for n in range(1, N_CHANNELS + 1)
)

#: Series of the controller row the tick itself stores every tick, contiguous and in this order
#: (one ``struct.pack_into``): command and measured angle, loop timing, overruns, frame counts.
TICK_SERIES: tuple[str, ...] = (
    "rudder_command",
    "rudder_measured",
    "wake_lateness",
    "compute_time",
    "io_time",
    "overruns",
    *(f"frames_{cause}" for cause in FRAME_CAUSES),
)

#: Width of the law's tick rows ``[x_hat (3); x_M; e (3); Delta e (3); E (3)]`` x 6 states.
LAW_ROWS_WIDTH = (4 * N_CHANNELS + 1) * 6


def controller_schema() -> TelemetrySchema:
    """What the controller process logs every tick.

    Columns (push SI values; display unit in brackets):

    - ``rudder_command``, ``rudder_measured`` [deg]: rudder angle, rad in;
      ``rudder_estimated`` (derived: mean of the observers' rudder angles).
    - ``force_1..3`` [N], ``position_1..3`` [mm], ``pressure_1..3`` [bar], ``spool_1..3`` [um]:
      as received this tick (N, m, Pa, m in; NaN when not received); ``force_spread`` [N]
      (derived: max-min of the received forces).
    - the law's output buffer, in its order: ``current_1..3`` [mA] (commands, A in),
      ``current_unsat_1..3`` [mA] (before the current limit), ``sliding_n`` s_n = B_m^T P E_n,
      ``switching_n`` [A] (switching term), ``z_n`` [A] (synchronisation input),
      ``force_eq_n`` [A] (force-equalisation term).
    - ``error_norm_n`` |e_n|, ``sync_error_norm_n`` |Delta e_n| (derived: norms of the scaled
      errors, from the ``law_rows`` and ``state_scale`` inputs).
    - ``health_1..3``: 0 ok, 1 suspect, 2 failed, 3 readmitting.
    - ``wake_lateness``, ``compute_time``, ``io_time`` [us] (s in); ``overruns``
      (cumulative count).
    - ``frames_<cause>`` for each of :data:`FRAME_CAUSES` (cumulative counts).

    Inputs (raw, not shown): ``law_rows`` (the law's tick rows, :data:`LAW_ROWS_WIDTH`) and
    ``state_scale`` (6, constant). The bus load is the monitor's (``hil monitor``): the
    controller only sees its own frames.
    """
    src = "controller"

    def rudder(what: str) -> Series:
        return Series(
            f"rudder_{what}",
            "/rudder/angle/controller",
            "deg",
            what,
            "rudder",
            scale=RAD_TO_DEG,
            labels={"source": src, "quantity": "rudder_angle"},
        )

    # Row order = the tick's memory layout (TICK_SERIES, FEEDBACK_SERIES, LAW_OUTPUT_SERIES blocks);
    # what a plot shows depends only on entity paths and labels.
    series: list[Series] = [rudder("command"), rudder("measured")]
    series += [
        Series(
            name,
            "/loop/timing",
            "us",
            name.replace("_", " "),
            "loop",
            scale=1e6,
            labels={"source": src, "quantity": name},
        )
        for name in ("wake_lateness", "compute_time", "io_time")
    ]
    series.append(Series("overruns", "/loop/overruns", "", "overruns", "overruns", labels={"source": src}))
    series += [
        Series(f"frames_{cause}", "/bus/frames/controller", "", cause, "frames", labels={"source": src, "cause": cause})
        for cause in FRAME_CAUSES
    ]
    series.append(rudder("estimated"))
    series += _measured(src)
    series.append(_force_spread(src))
    series += _currents(src)
    series += _per_channel(
        "current_unsat",
        f"/servo/current_unsaturated/{src}",
        "mA",
        1e3,
        "currents",
        "i{n} unsat",
        src,
        "current_unsaturated",
    )
    law = (
        ("sliding", "s{n}", "sliding_variable", ""),
        ("switching", "sw{n}", "switching_term", "A"),
        ("z", "z{n}", "sync_input", "A"),
        ("force_eq", "fe{n}", "force_eq_term", "A"),
        ("error_norm", "|e{n}|", "control_error_norm", ""),
        ("sync_error_norm", "|Δe{n}|", "sync_error_norm", ""),
    )
    for stem, label, quantity, unit in law:
        view = "law_errors" if stem.endswith("error_norm") else "law_sliding"
        series += _per_channel(stem, f"/law/{stem}", unit, 1.0, view, label, src, quantity)
    series += _per_channel("health", "/health/channel", "", 1.0, "health", "health{n}", src, "health")
    return TelemetrySchema(
        src, series, inputs=(("law_rows", LAW_ROWS_WIDTH), ("state_scale", 6)), derive=ControllerDerivation()
    )


class PlantDerivation(Derivation):
    """The truth's angle, forces, positions, pressures, spools and spread, from the raw state vector.

    Inputs used: ``state`` (the plant's state vector, layout :data:`hil.params.STATE_NAMES`:
    theta, theta_dot, x_1..3, xdot_1..3, P_1..3, xv_1..3) and ``stiffness`` / ``lever`` (constants).
    The force is ``K_n (x_n - r theta)``, the same expression as ``Plant.force_N``.
    """

    outputs = (
        "rudder_truth",
        "force_spread",
        *(f"{stem}_{n}" for stem in ("force", "position", "pressure", "spool") for n in range(1, N_CHANNELS + 1)),
    )

    def __call__(self, schema: TelemetrySchema, values: npt.NDArray[np.float64]) -> None:
        if values.shape[0] == 0:
            return
        z = values[:, schema.input_slice("state")]
        stiffness = values[:, schema.input_slice("stiffness")]
        lever = values[:, schema.input_slice("lever")]
        theta = z[:, THETA : THETA + 1]
        force = stiffness * (z[:, POSITION] - lever * theta)
        values[:, schema.index("rudder_truth")] = theta[:, 0]
        values[:, list(schema.indices([f"force_{n}" for n in range(1, N_CHANNELS + 1)]))] = force
        for stem, block in (("position", z[:, POSITION]), ("pressure", z[:, PRESSURE]), ("spool", z[:, SPOOL])):
            values[:, list(schema.indices([f"{stem}_{n}" for n in range(1, N_CHANNELS + 1)]))] = block
        values[:, schema.index("force_spread")] = force.max(axis=1) - force.min(axis=1)


#: Series of the plant row the emulator stores every tick, contiguous and in this order (one pack).
PLANT_TICK_SERIES: tuple[str, ...] = (
    *(f"current_{n}" for n in range(1, N_CHANNELS + 1)),
    *(f"mode_{n}" for n in range(1, N_CHANNELS + 1)),
    "faults_active",
    "command_latency",
)


def plant_schema() -> TelemetrySchema:
    """What the plant emulator logs every step (the truth).

    Columns (push SI values; display unit in brackets):

    - ``current_1..3`` [mA]: the servo currents applied (A in; the current the period ended
      with); ``mode_1..3``: channel mode as the DBC's raw value; ``faults_active``: injected
      faults active now; ``command_latency`` [us] (s in): feedback sample -> the period's
      command applied at the plant (NaN: no command in the period). The emulator stores these
      (:data:`PLANT_TICK_SERIES`) and the raw ``state`` vector every tick.
    - derived by the publisher (:class:`PlantDerivation`): ``rudder_truth`` [deg],
      ``force_1..3``, ``force_spread`` [N]; ``position_1..3`` [mm]; ``pressure_1..3`` [bar];
      ``spool_1..3`` [um].

    Inputs (raw, not shown): ``state`` (``N_STATES``), ``stiffness`` (``N_CHANNELS``) and ``lever`` (1, constants).
    """
    src = "plant"
    series: list[Series] = _currents(src)
    series += _per_channel("mode", "/plant/channel_mode", "", 1.0, "health", "mode{n}", src, "channel_mode")
    series.append(
        Series("faults_active", "/plant/faults_active", "", "faults active", "health", labels={"source": src})
    )
    series.append(
        Series(
            "command_latency",
            "/loop/command_latency",
            "us",
            "command latency",
            "loop",
            scale=1e6,
            labels={"source": src, "quantity": "command_latency"},
        )
    )
    series.append(
        Series(
            "rudder_truth",
            "/rudder/angle/plant",
            "deg",
            "truth",
            "rudder",
            scale=RAD_TO_DEG,
            labels={"source": src, "quantity": "rudder_angle"},
        )
    )
    series += _measured(src)
    series.append(_force_spread(src))
    return TelemetrySchema(
        src, series, inputs=(("state", N_STATES), ("stiffness", N_CHANNELS), ("lever", 1)), derive=PlantDerivation()
    )
