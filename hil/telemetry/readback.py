"""Read a recorded ``.rrd`` back with Rerun's own chunk API (for tests and offline analysis).

Uses :class:`rerun.chunk.RrdReader` (no DataFusion or pandas needed). Values come back
in display units (as plotted); divide by :attr:`~hil.telemetry.schema.Series.scale` for SI.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from hil.telemetry.schema import TelemetrySchema

if TYPE_CHECKING:
    import pyarrow as pa


@dataclass(frozen=True)
class RecordedScalars:
    """All temporal ``Scalars`` rows of one entity, sorted by tick.

    Attributes
    ----------
    entity_path : str
    timelines : frozenset of str
        Time lines the rows carry (e.g. ``{"tick", "sim_time", "wall_time"}``).
    ticks : ndarray of int64, shape (n,)
    sim_time_s : ndarray of float64, shape (n,)
        ``sim_time`` [s] (NaN where absent).
    values : ndarray of float64, shape (n, k)
        One column per instance (series), display units.
    """

    entity_path: str
    timelines: frozenset[str]
    ticks: npt.NDArray[np.int64]
    sim_time_s: npt.NDArray[np.float64]
    values: npt.NDArray[np.float64]


@dataclass(frozen=True)
class RecordedText:
    """One ``TextLog`` row."""

    entity_path: str
    tick: int
    sim_time_s: float
    level: str
    text: str


@dataclass(frozen=True)
class Recording:
    """What a ``.rrd`` file holds, per entity.

    Attributes
    ----------
    application_id : str
    recording_id : str
    scalars : dict of str to RecordedScalars
    texts : list of RecordedText
        Sorted by tick.
    static_entities : frozenset of str
        Entities with static data (legend names, ...).
    has_blueprint : bool
        The file carries a blueprint store.
    """

    application_id: str
    recording_id: str
    scalars: dict[str, RecordedScalars]
    texts: list[RecordedText]
    static_entities: frozenset[str]
    has_blueprint: bool

    def series(self, schema: TelemetrySchema, name: str) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
        """Ticks and SI values of one series of ``schema`` (display scale undone).

        Raises
        ------
        KeyError
            If the series or its entity is not in the recording.
        """
        col = schema.index(name)
        for group in schema.groups:
            if col in group.columns:
                rec = self.scalars[group.entity_path]
                k = group.columns.index(col)
                return rec.ticks, rec.values[:, k] / schema.series[col].scale
        raise KeyError(name)  # pragma: no cover - every column belongs to a group


def _column(batch: pa.RecordBatch, name: str) -> pa.Array | None:
    idx = batch.schema.get_field_index(name)
    return None if idx < 0 else batch.column(idx)


def _as_ns(array: pa.Array) -> npt.NDArray[np.float64]:
    import pyarrow as pa

    return np.asarray(array.cast(pa.int64()).to_numpy(zero_copy_only=False), dtype=np.float64)


def load_recording(paths: Path | str | Iterable[Path | str], *, recording_id: str | None = None) -> Recording:
    """Load the recording store of one or several ``.rrd`` files (e.g. controller + plant).

    Parameters
    ----------
    paths : path or iterable of paths
        Files written by :class:`~hil.telemetry.publisher.TelemetryPublisher` save sinks.
    recording_id : str, optional
        Which recording to read when a file holds several (default: the first of each file).

    Raises
    ------
    ValueError
        If a file holds no (matching) recording, or the files belong to different recordings.
    """
    # Imported here: importing hil.telemetry must not load Rerun (the real-time process does not need it).
    import pyarrow as pa
    from rerun.chunk import RrdReader

    path_list = [Path(paths)] if isinstance(paths, (str, Path)) else [Path(p) for p in paths]
    parts: dict[str, dict[str, list[npt.NDArray[np.float64]]]] = {}
    timelines: dict[str, set[str]] = {}
    texts: list[RecordedText] = []
    static: set[str] = set()
    app_id = rec_id = ""
    has_blueprint = False
    for path in path_list:
        reader = RrdReader(path)
        stores = reader.recordings()
        if recording_id is not None:
            stores = [s for s in stores if s.recording_id == recording_id]
        if not stores:
            raise ValueError(f"{path}: no recording{'' if recording_id is None else f' {recording_id!r}'}")
        store = stores[0]
        if rec_id and store.recording_id != rec_id:
            raise ValueError(f"{path}: recording {store.recording_id!r} differs from {rec_id!r}")
        app_id, rec_id = store.application_id, store.recording_id
        has_blueprint = has_blueprint or bool(reader.blueprints())
        for chunk in reader.stream(store=store):
            entity = chunk.entity_path
            if chunk.is_static:
                static.add(entity)
                continue
            batch = chunk.to_record_batch()
            tick_col = _column(batch, "tick")
            if tick_col is None:
                continue
            ticks = np.asarray(tick_col.to_numpy(zero_copy_only=False), dtype=np.float64)
            sim_col = _column(batch, "sim_time")
            sim = _as_ns(sim_col) * 1e-9 if sim_col is not None else np.full(ticks.shape, np.nan)
            scal = _column(batch, "Scalars:scalars")
            if scal is not None:
                lists = scal.cast(pa.list_(pa.float64()))
                width = int(lists.value_lengths()[0].as_py()) if len(lists) else 0
                flat = np.asarray(lists.flatten().to_numpy(zero_copy_only=False), dtype=np.float64)
                block = flat.reshape(len(lists), width) if width else np.empty((len(lists), 0))
                store_parts = parts.setdefault(entity, {"ticks": [], "sim": [], "values": []})
                store_parts["ticks"].append(ticks)
                store_parts["sim"].append(sim)
                store_parts["values"].append(block)
                timelines.setdefault(entity, set()).update(chunk.timeline_names)
            text_col = _column(batch, "TextLog:text")
            if text_col is not None:
                level_col = _column(batch, "TextLog:level")
                levels = level_col.to_pylist() if level_col is not None else [None] * len(text_col)
                for i, text in enumerate(text_col.to_pylist()):
                    level = levels[i]
                    texts.append(
                        RecordedText(
                            entity,
                            int(ticks[i]),
                            float(sim[i]),
                            str(level[0] if isinstance(level, list) else level),
                            str(text[0] if isinstance(text, list) else text),
                        )
                    )
    scalars: dict[str, RecordedScalars] = {}
    for entity, p in parts.items():
        ticks = np.concatenate(p["ticks"])
        order = np.argsort(ticks, kind="stable")
        scalars[entity] = RecordedScalars(
            entity,
            frozenset(timelines[entity]),
            ticks[order].astype(np.int64),
            np.concatenate(p["sim"])[order],
            np.concatenate(p["values"])[order],
        )
    texts.sort(key=lambda t: t.tick)
    return Recording(app_id, rec_id, scalars, texts, frozenset(static), has_blueprint)
