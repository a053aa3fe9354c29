"""Fault files: the bus faults of one run, in TOML, read into a :class:`FaultPlan`.

The layout follows the scenario files (:mod:`hil.scenario`): an array of ``[[fault]]`` tables,
each with a ``kind``, an activity window ``start_s`` / ``end_s`` (seconds of the gateway's clock,
``end_s`` omitted: to the end of the run) and the kind's own keys; SI units, the unit in the key
name. Every key is checked: an unknown key, a wrong type or an out-of-range value raises
:class:`FaultFileError` naming the file, the key (``fault[2].count``) and the reason.

::

    description = "FbForce lost for 3 frames, then masqueraded"
    seed = 1                         # the faults' random draws (jitter, probability, random bits)

    [[fault]]
    kind = "drop"
    message = "FbForce"              # or messages = [...], sender = "ACT", id = 0x110, ids = [...]
    start_s = 0.2
    count = 3                        # a burst; period_s = 0.05: again every 50 ms

Targets name DBC messages (``message``, ``messages``), every message of a DBC node (``sender``:
``"CTRL"`` or ``"ACT"``; the lockstep handshake ``SimStep`` / ``SimAck`` is left out, it is the
harness's, not the node's: name it explicitly to fault it) or raw identifiers (``id``, ``ids``).
The kinds and their keys are in docs/fiu.md.
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.fiu.faults import (
    FAULT_TYPES,
    MAX_CLASSIC_LENGTH,
    BitFlip,
    BusFault,
    Delay,
    DlcChange,
    Drop,
    Duplicate,
    FaultSpecError,
    Flood,
    IdSwap,
    Masquerade,
    Reorder,
    Replay,
    Side,
    Silence,
    Wire,
)
from hil.scenario import ScenarioError, packaged_names, read_source
from hil.scenario import _Table as _ScenarioTable
from hil.wire.codec import UnknownMessageError

HARNESS_MESSAGES: tuple[str, ...] = ("SimStep", "SimAck")
"""The lockstep handshake: never a target of ``sender`` (a lost step stops a lockstep run, it tests nothing)."""

TARGET_KEYS: tuple[str, ...] = ("message", "messages", "sender", "id", "ids")
SIDE_NAMES: dict[str, tuple[Side, ...]] = {
    "controller": (Side.CONTROLLER,),
    "emulator": (Side.EMULATOR,),
    "both": (Side.CONTROLLER, Side.EMULATOR),
}


class FaultFileError(ScenarioError):
    """A fault file that cannot be used: ``file``, dotted ``key`` (``fault[2].count``) and ``reason``."""


@dataclass(frozen=True)
class FaultPlan:
    """The faults of one run and the seed of their draws.

    Attributes
    ----------
    faults : tuple of BusFault
        In file order (the order a frame passes them).
    seed : int
        Seed of the faults' random draws.
    description : str
    source : str
        The file it came from (errors and logs name it).
    """

    faults: tuple[BusFault, ...]
    seed: int = 0
    description: str = ""
    source: str = "<plan>"


class _Table(_ScenarioTable):
    """One TOML table of a fault file: the scenario reader's typed getters, raising :class:`FaultFileError`."""

    error_type = FaultFileError

    def boolean(self, name: str, default: bool) -> bool:
        if name not in self.data:
            return default
        value = self.raw(name)
        if not isinstance(value, bool):
            raise self.error(name, f"must be true or false, got {type(value).__name__} {value!r}")
        return value

    def int_list(self, name: str, *, minimum: int, maximum: int) -> tuple[int, ...]:
        value = self.raw(name)
        if not isinstance(value, list) or not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            raise self.error(name, f"must be an array of integers, got {value!r}")
        for v in value:
            if not minimum <= v <= maximum:
                raise self.error(name, f"values must be in {minimum}..{maximum}, got {v}")
        return tuple(value)


def _targets(t: _Table, wire: Wire) -> frozenset[int]:
    given = [k for k in TARGET_KEYS if t.has(k)]
    if not given:
        raise t.error("message", f"a target is required: one of {', '.join(TARGET_KEYS)}")
    codec = wire.codec
    ids: set[int] = set()

    def message_id(key: str, name: Any) -> int:
        if not isinstance(name, str):
            raise t.error(key, f"must name a DBC message (a string), got {name!r}")
        try:
            return codec.spec(name).frame_id
        except UnknownMessageError as exc:
            raise t.error(key, str(exc).strip("'\"")) from None

    for key in given:
        if key == "message":
            ids.add(message_id(key, t.raw(key)))
        elif key == "messages":
            names = t.raw(key)
            if not isinstance(names, list) or not names:
                raise t.error(key, f"must be a non-empty array of message names, got {names!r}")
            ids.update(message_id(key, n) for n in names)
        elif key == "sender":
            sender = t.string(key)
            nodes = sorted({s for spec in codec.specs.values() for s in spec.senders})
            if sender not in nodes:
                raise t.error(key, f"must be a DBC node ({', '.join(nodes)}), got {sender!r}")
            ids.update(
                spec.frame_id
                for spec in codec.specs.values()
                if sender in spec.senders and spec.name not in HARNESS_MESSAGES
            )
        elif key == "id":
            ids.add(t.integer(key, 0, minimum=0, maximum=0x1FFFFFFF))
        else:
            ids.update(t.int_list(key, minimum=0, maximum=0x1FFFFFFF))
    return frozenset(ids)


def _window(t: _Table) -> tuple[float, float | None]:
    start: float = t.number("start_s", 0.0, minimum=0.0)
    end: float | None = t.number("end_s", None)
    if end is not None and end <= start:
        raise t.error("end_s", f"must be > start_s ({start} s), got {end}")
    return start, end


def _probability(t: _Table) -> float:
    p: float = t.number("probability", 1.0)
    if not 0.0 < p <= 1.0:
        raise t.error("probability", f"must be in (0, 1], got {p}")
    return p


def _read_drop(t: _Table, common: dict[str, Any], wire: Wire) -> BusFault:
    if common["probability"] < 1.0:
        for key in ("count", "period_s"):
            if t.has(key):
                raise t.error(key, "not allowed with probability < 1 (a random drop loses frames one by one)")
    period: float | None = t.number("period_s", None, positive=True)
    return Drop(_targets(t, wire), **common, count=t.integer("count", 1, minimum=1), period_s=period)


def _read_delay(t: _Table, common: dict[str, Any], wire: Wire) -> BusFault:
    delay: float = t.number("delay_s", 0.0, minimum=0.0)
    jitter: float = t.number("jitter_s", 0.0, minimum=0.0)
    if delay == 0.0 and jitter == 0.0:
        raise t.error("delay_s", "delay_s or jitter_s must be > 0")
    return Delay(_targets(t, wire), **common, delay_s=delay, jitter_s=jitter)


def _read_reorder(t: _Table, common: dict[str, Any], wire: Wire) -> BusFault:
    hold: float = t.number("max_hold_s", 0.05, positive=True)
    return Reorder(_targets(t, wire), **common, depth=t.integer("depth", 1, minimum=1), max_hold_s=hold)


def _read_duplicate(t: _Table, common: dict[str, Any], wire: Wire) -> BusFault:
    return Duplicate(_targets(t, wire), **common, copies=t.integer("copies", 1, minimum=1))


def _read_replay(t: _Table, common: dict[str, Any], wire: Wire) -> BusFault:
    lag = t.integer("lag_frames", Replay.lag_frames, minimum=1)
    return Replay(_targets(t, wire), **common, lag_frames=lag, replace=t.boolean("replace", False))


def _read_bit_flip(t: _Table, common: dict[str, Any], wire: Wire) -> BusFault:
    positions = t.int_list("positions", minimum=0, maximum=8 * MAX_CLASSIC_LENGTH - 1) if t.has("positions") else ()
    if positions and t.has("bits"):
        raise t.error("bits", "give bits (random positions) or positions, not both")
    if t.has("positions") and not positions:
        raise t.error("positions", "must name at least one bit")
    return BitFlip(_targets(t, wire), **common, bits=t.integer("bits", 1, minimum=1), positions=positions)


def _read_masquerade(t: _Table, common: dict[str, Any], wire: Wire) -> BusFault:
    values: list[tuple[str, float]] = []
    if t.has("values"):
        table = _Table(t.file, f"{t.path}.values", t.raw("values"))
        for name in list(table.data):
            values.append((name, table.req_number(name)))
        table.finish("masquerade values")
        if not values:
            raise t.error("values", "must set at least one signal")
    data_id = t.integer("data_id", -1, minimum=0, maximum=0xFFFF) if t.has("data_id") else None
    offset = t.integer("counter_offset", 0)
    if data_id is None and offset == 0 and not values:
        raise t.error("kind", "masquerade needs data_id, counter_offset (not 0) or values")
    targets = _targets(t, wire)
    spec = Masquerade(targets, **common, data_id=data_id, counter_offset=offset, values=tuple(values))
    try:
        spec.action(wire, _NO_RNG, _no_log)  # checks the targets are protected and the signals exist
    except FaultSpecError as exc:
        raise t.error("message", str(exc)) from None
    except UnknownMessageError as exc:
        raise t.error("values", str(exc).strip("'\"")) from None
    return spec


def _read_dlc(t: _Table, common: dict[str, Any], wire: Wire) -> BusFault:
    if not t.has("length"):
        raise t.error("length", f"is required (0..{MAX_CLASSIC_LENGTH} bytes)")
    length = t.integer("length", 0, minimum=0, maximum=MAX_CLASSIC_LENGTH)
    return DlcChange(_targets(t, wire), **common, length=length)


def _read_id_swap(t: _Table, common: dict[str, Any], wire: Wire) -> BusFault:
    if t.has("to_message") == t.has("to_id"):
        raise t.error("to_message", "give exactly one of to_message (a DBC name) or to_id")
    if t.has("to_message"):
        name = t.string("to_message")
        try:
            to_id = wire.codec.spec(str(name)).frame_id
        except UnknownMessageError as exc:
            raise t.error("to_message", str(exc).strip("'\"")) from None
    else:
        to_id = t.integer("to_id", 0, minimum=0, maximum=0x1FFFFFFF)
    return IdSwap(_targets(t, wire), **common, to_id=to_id)


def _read_flood(t: _Table, common: dict[str, Any], wire: Wire) -> BusFault:
    for key in TARGET_KEYS:
        if key != "id" and t.has(key):
            raise t.error(key, "a flood sends frames of its own: give its identifier as id")
    if common["probability"] != 1.0:
        raise t.error("probability", "not used by a flood (its rate is rate_hz)")
    flood_id = t.integer("id", 0, minimum=0, maximum=0x7FF)
    payload = bytes(t.int_list("data", minimum=0, maximum=255)) if t.has("data") else bytes(MAX_CLASSIC_LENGTH)
    if len(payload) > MAX_CLASSIC_LENGTH:
        raise t.error("data", f"at most {MAX_CLASSIC_LENGTH} bytes, got {len(payload)}")
    side = t.string("side", "both")
    if side not in SIDE_NAMES:
        raise t.error("side", f"must be one of {', '.join(SIDE_NAMES)}, got {side!r}")
    rate: float = t.number("rate_hz", 1000.0, positive=True)
    return Flood(
        frozenset(),
        **common,
        flood_id=flood_id,
        payload=payload,
        rate_hz=rate,
        sides=SIDE_NAMES[str(side)],
        starve=t.boolean("starve", False),
        max_burst=t.integer("max_burst", 100, minimum=1),
    )


def _read_silence(t: _Table, common: dict[str, Any], wire: Wire) -> BusFault:
    return Silence(_targets(t, wire), **common, restart=t.boolean("restart", True))


_READERS: dict[str, Callable[[_Table, dict[str, Any], Wire], BusFault]] = {
    "drop": _read_drop,
    "delay": _read_delay,
    "reorder": _read_reorder,
    "duplicate": _read_duplicate,
    "replay": _read_replay,
    "bit_flip": _read_bit_flip,
    "masquerade": _read_masquerade,
    "dlc": _read_dlc,
    "id_swap": _read_id_swap,
    "flood": _read_flood,
    "silence": _read_silence,
}
assert set(_READERS) == set(FAULT_TYPES)

FAULT_KINDS: tuple[str, ...] = tuple(_READERS)
"""The kinds a fault file may name."""


class _NoRng:
    def random(self) -> float:
        return 0.0


_NO_RNG: Any = _NoRng()


def _no_log(action: str, frame: Any, detail: Any) -> None:
    pass


def _read_fault(t: _Table, wire: Wire) -> BusFault:
    kind = t.string("kind")
    if kind is None:
        raise t.error("kind", f"is required (one of {', '.join(FAULT_KINDS)})")
    if kind not in _READERS:
        raise t.error("kind", f"must be one of {', '.join(FAULT_KINDS)}, got {kind!r}")
    start, end = _window(t)
    common = {"start_s": start, "end_s": end, "probability": _probability(t)}
    try:
        fault = _READERS[kind](t, common, wire)
    except FaultSpecError as exc:
        raise FaultFileError(t.file, t.path, str(exc)) from None
    t.finish(f"fault kind {kind!r}")
    return fault


def parse_fault_plan(text: str, *, source: str = "<string>", wire: Wire | None = None) -> FaultPlan:
    """Read fault-file TOML ``text`` (``source`` names it in errors).

    Raises
    ------
    FaultFileError
        Not TOML, or any key invalid (names the file, the key and the reason).
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise FaultFileError(source, "", f"not valid TOML: {exc}") from None
    wire = wire or Wire()
    root = _Table(source, "", data)
    description = root.string("description", "") or ""
    seed = root.integer("seed", 0, minimum=0)
    faults: list[BusFault] = []
    if root.has("fault"):
        items = root.raw("fault")
        if not isinstance(items, list):
            raise root.error("fault", "must be an array of tables ([[fault]])")
        faults = [_read_fault(_Table(source, f"fault[{i + 1}]", item), wire) for i, item in enumerate(items)]
    root.finish("a fault file (description, seed, [[fault]])")
    return FaultPlan(tuple(faults), seed=seed, description=description, source=source)


def load_fault_plan(path: str | Path, *, wire: Wire | None = None) -> FaultPlan:
    """Read the fault file at ``path``, or a packaged one by name (``hil/fiu_faults/<name>.toml``).

    Raises
    ------
    FaultFileError
        File missing or unreadable, or any key invalid.
    """
    text, source, _ = read_source(path, "fiu_faults", FaultFileError, what="fault file")
    return parse_fault_plan(text, source=source, wire=wire)


def packaged_fault_plans() -> tuple[str, ...]:
    """Names of the fault files shipped in ``hil/fiu_faults``."""
    return packaged_names("fiu_faults")
