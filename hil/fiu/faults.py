"""The bus faults: what each does to one frame, as a deterministic function of the frames, the time and an RNG.

This is the core of the fault insertion unit (:mod:`hil.fiu`): no bus, no clock, no thread. A fault
is a frozen *spec* (read from a fault file by :mod:`hil.fiu.plan`) and a small *action* made from
it for one run (:meth:`BusFault.action`), which keeps what the fault needs to remember (frames
counted, a held frame, a counter offset). The :class:`~hil.fiu.injector.FaultInjector` passes
every frame through the actions in file order; each returns the frames that leave it, each with
its release time. Given the same frames at the same times and the same seed, the output and the
logged events are the same: the property the lockstep tier and the unit tests rely on.

Every spec has the activity window of the scenario faults (:mod:`hil.faults`): active for
``start_s <= t < end_s`` (``end_s`` None: to the end of the run), times in seconds of the
gateway's clock (the lockstep tick times the period, or wall time since the first controller
frame in realtime). A fault acts on the frames of its *targets* (arbitration identifiers, read
from message names in the file); the flood sends frames of its own.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from hil.wire import e2e
from hil.wire.codec import BitLayout, FrameCodec, MessageSpec

MAX_CLASSIC_LENGTH = 8
"""Longest classic CAN payload [bytes]: the DLC fault's limit."""


class Side(enum.Enum):
    """A side of the gateway: the bus of the controller or the bus of the emulator (actuators)."""

    CONTROLLER = "controller"
    EMULATOR = "emulator"

    @property
    def other(self) -> Side:
        return Side.EMULATOR if self is Side.CONTROLLER else Side.CONTROLLER


@dataclass(frozen=True, slots=True)
class Frame:
    """One CAN frame as the gateway handles it (the DLC is ``len(data)``; a remote frame's is ``remote_dlc``).

    The faults are written for the rig's classic data frames; remote and FD frames cross the
    gateway with their flags kept (a fault that needs the DBC's layout leaves them alone).
    """

    arbitration_id: int
    data: bytes
    is_extended_id: bool = False
    is_remote_frame: bool = False
    is_fd: bool = False
    remote_dlc: int = 0

    def replace(self, *, arbitration_id: int | None = None, data: bytes | None = None) -> Frame:
        return Frame(
            self.arbitration_id if arbitration_id is None else arbitration_id,
            self.data if data is None else data,
            self.is_extended_id,
            self.is_remote_frame,
            self.is_fd,
            self.remote_dlc,
        )


@dataclass(slots=True)
class Routed:
    """A frame on its way through the gateway: where it goes and when it may leave [s]."""

    to: Side
    frame: Frame
    release_s: float


Log = Callable[[str, Frame | None, Mapping[str, Any]], None]
"""How an action reports what it did: ``log(action, frame, detail)`` (the injector adds time, tick, fault)."""


class FaultSpecError(ValueError):
    """A fault spec with an invalid field (names the fault kind and the field)."""


class Wire:
    """What the faults know of the wire: the DBC's messages by identifier (data IDs, layouts)."""

    def __init__(self, codec: FrameCodec | None = None) -> None:
        self.codec = codec or FrameCodec()
        self.by_id: dict[int, MessageSpec] = {spec.frame_id: spec for spec in self.codec.specs.values()}
        self._layouts: dict[str, BitLayout | None] = {m.name: BitLayout.of(m) for m in self.codec.database.messages}

    def layout(self, name: str) -> BitLayout:
        layout = self._layouts.get(name)
        if layout is None:
            raise FaultSpecError(f"message {name} has no little-endian layout the masquerade can repack")
        return layout


# --------------------------------------------------------------------------- specs


@dataclass(frozen=True)
class BusFault:
    """What every bus fault has: its targets and its window (a base, not a fault by itself).

    Attributes
    ----------
    targets : frozenset of int
        Arbitration identifiers the fault acts on.
    start_s, end_s : float, float or None
        Activity window [s].
    probability : float
        Each targeted frame in the window is hit with this probability (seeded RNG); 1: every one.
    """

    kind: ClassVar[str] = "fault"

    targets: frozenset[int]
    start_s: float = 0.0
    end_s: float | None = None
    probability: float = 1.0

    def __post_init__(self) -> None:
        kind = self.kind
        if not (math.isfinite(self.start_s) and self.start_s >= 0.0):
            raise FaultSpecError(f"{kind}.start_s must be a finite number >= 0 s, got {self.start_s!r}")
        if self.end_s is not None and not self.end_s > self.start_s:
            raise FaultSpecError(f"{kind}.end_s must be > start_s ({self.start_s} s), got {self.end_s!r}")
        if not 0.0 < self.probability <= 1.0:
            raise FaultSpecError(f"{kind}.probability must be in (0, 1], got {self.probability!r}")
        self._check()

    def _check(self) -> None:
        """The kind's own checks (raise :class:`FaultSpecError`)."""

    def _require_count(self, field: str) -> None:
        """Raise :class:`FaultSpecError` unless the field ``field`` is an integer >= 1 (a bool is not)."""
        value = getattr(self, field)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise FaultSpecError(f"{self.kind}.{field} must be an integer >= 1, got {value!r}")

    def is_active(self, t_s: float) -> bool:
        """True when ``start_s <= t_s < end_s``."""
        return self.start_s <= t_s and (self.end_s is None or t_s < self.end_s)

    def action(self, wire: Wire, rng: np.random.Generator, log: Log) -> Action:
        """This fault's action for one run (an instance of its kind's :data:`ACTION_TYPES` class)."""
        return ACTION_TYPES[type(self)](self, rng, log, wire)


@dataclass(frozen=True)
class Drop(BusFault):
    """Frames lost: ``count`` consecutive frames of each target at ``start_s`` (and again every ``period_s``).

    One frame (``count = 1``), a burst (``count = N``), periodic (``period_s``: e.g. the window of
    a monitor, so that the losses fall once into each of its windows), or, with ``probability`` < 1,
    each frame of the window lost at random.
    """

    kind: ClassVar[str] = "drop"
    count: int = 1
    period_s: float | None = None

    def _check(self) -> None:
        self._require_count("count")
        if self.period_s is not None and not (math.isfinite(self.period_s) and self.period_s > 0):
            raise FaultSpecError(f"drop.period_s must be > 0 s, got {self.period_s!r}")


@dataclass(frozen=True)
class Delay(BusFault):
    """Frames held for ``delay_s`` plus a uniform random ``0..jitter_s``; each identifier keeps its order."""

    kind: ClassVar[str] = "delay"
    delay_s: float = 0.0
    jitter_s: float = 0.0

    def _check(self) -> None:
        for name in ("delay_s", "jitter_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise FaultSpecError(f"delay.{name} must be a finite number >= 0 s, got {value!r}")
        if self.delay_s == 0.0 and self.jitter_s == 0.0:
            raise FaultSpecError("delay: delay_s or jitter_s must be > 0")


@dataclass(frozen=True)
class Reorder(BusFault):
    """Each targeted frame is held until ``depth`` later frames of its identifier have passed (a swap for 1)."""

    kind: ClassVar[str] = "reorder"
    depth: int = 1
    max_hold_s: float = 0.05
    """A held frame leaves after this long even when no later frame came [s]."""

    def _check(self) -> None:
        self._require_count("depth")
        if not (math.isfinite(self.max_hold_s) and self.max_hold_s > 0):
            raise FaultSpecError(f"reorder.max_hold_s must be > 0 s, got {self.max_hold_s!r}")


@dataclass(frozen=True)
class Duplicate(BusFault):
    """Each targeted frame sent ``copies`` more times, unchanged (same counter, same CRC)."""

    kind: ClassVar[str] = "duplicate"
    copies: int = 1

    def _check(self) -> None:
        self._require_count("copies")


@dataclass(frozen=True)
class Replay(BusFault):
    """The frame of the same identifier seen ``lag_frames`` frames earlier, sent again (stale data).

    With ``lag_frames = 15`` (the alive counter's modulus) the old frame carries the counter of the
    current one: inserted after it (``replace = false``) the receiver sees a repeated counter;
    sent instead of it (``replace = true``) it passes E2E with stale values, the case only a
    plausibility monitor can see.
    """

    kind: ClassVar[str] = "replay"
    lag_frames: int = e2e.COUNTER_MODULUS
    replace: bool = False

    def _check(self) -> None:
        self._require_count("lag_frames")


@dataclass(frozen=True)
class BitFlip(BusFault):
    """Bits of the payload inverted: the given ``positions`` (bit 0 = least significant bit of byte 0),
    else ``bits`` distinct positions drawn at random for each frame. The CRC must catch them."""

    kind: ClassVar[str] = "bit_flip"
    bits: int = 1
    positions: tuple[int, ...] = ()

    def _check(self) -> None:
        self._require_count("bits")
        for p in self.positions:
            if isinstance(p, bool) or not isinstance(p, int) or not 0 <= p < 8 * MAX_CLASSIC_LENGTH:
                raise FaultSpecError(f"bit_flip.positions must be integers 0..63, got {p!r}")


@dataclass(frozen=True)
class Masquerade(BusFault):
    """A frame rebuilt with a CRC that is valid for something else, or valid for wrong contents.

    ``data_id``: the CRC computed over this data ID instead of the message's (the receiver must
    reject it as a bad CRC). ``counter_offset``: the alive counter moved by this much (e.g. -1: a
    stale counter) with a correct CRC (the sequence check must reject it). ``values``: signals set
    to these SI values with a correct CRC and counter (passes E2E: plausibility's job).
    """

    kind: ClassVar[str] = "masquerade"
    data_id: int | None = None
    counter_offset: int = 0
    values: tuple[tuple[str, float], ...] = ()

    def _check(self) -> None:
        if self.data_id is None and self.counter_offset == 0 and not self.values:
            raise FaultSpecError("masquerade needs data_id, counter_offset or values")
        if self.data_id is not None and not 0 <= self.data_id <= 0xFFFF:
            raise FaultSpecError(f"masquerade.data_id must be in 0..65535, got {self.data_id!r}")


@dataclass(frozen=True)
class DlcChange(BusFault):
    """The payload cut or zero-padded to ``length`` bytes (0..8): the length check must reject it."""

    kind: ClassVar[str] = "dlc"
    length: int = 0

    def _check(self) -> None:
        if isinstance(self.length, bool) or not isinstance(self.length, int):
            raise FaultSpecError(f"dlc.length must be an integer, got {self.length!r}")
        if not 0 <= self.length <= MAX_CLASSIC_LENGTH:
            raise FaultSpecError(f"dlc.length must be in 0..{MAX_CLASSIC_LENGTH}, got {self.length}")


@dataclass(frozen=True)
class IdSwap(BusFault):
    """The frame sent under another identifier ``to_id`` (its payload, CRC and counter unchanged)."""

    kind: ClassVar[str] = "id_swap"
    to_id: int = 0

    def _check(self) -> None:
        if not 0 <= self.to_id <= 0x1FFFFFFF:
            raise FaultSpecError(f"id_swap.to_id must be a CAN identifier, got {self.to_id!r}")


@dataclass(frozen=True)
class Flood(BusFault):
    """A babbling node: frames of identifier ``flood_id`` (0: the highest priority) at ``rate_hz`` onto
    ``sides``. With ``starve`` the babbler also wins every arbitration: frames of a lower priority
    (a larger identifier) on those sides are lost while it babbles, as on a real bus at 100 % load."""

    kind: ClassVar[str] = "flood"
    flood_id: int = 0
    payload: bytes = bytes(MAX_CLASSIC_LENGTH)
    rate_hz: float = 1000.0
    sides: tuple[Side, ...] = (Side.CONTROLLER, Side.EMULATOR)
    starve: bool = False
    max_burst: int = 100
    """Most frames sent in one step of the clock (a stalled clock does not release a backlog)."""

    def _check(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise FaultSpecError(f"flood.rate_hz must be > 0, got {self.rate_hz!r}")
        if len(self.payload) > MAX_CLASSIC_LENGTH:
            raise FaultSpecError(f"flood.payload must be at most 8 bytes, got {len(self.payload)}")
        if not 0 <= self.flood_id <= 0x7FF:
            raise FaultSpecError(f"flood.id must be a standard identifier 0..0x7FF, got {self.flood_id!r}")
        if not self.sides:
            raise FaultSpecError("flood.side must name at least one side")


@dataclass(frozen=True)
class Silence(BusFault):
    """The sender of the targets falls silent in the window; with ``restart`` it comes back after
    ``end_s`` with its alive counters re-initialised (the first frame of each message carries 0,
    CRC recomputed), as a rebooted node's would."""

    kind: ClassVar[str] = "silence"
    restart: bool = True


FAULT_TYPES: dict[str, type[BusFault]] = {
    cls.kind: cls
    for cls in (Drop, Delay, Reorder, Duplicate, Replay, BitFlip, Masquerade, DlcChange, IdSwap, Flood, Silence)
}
"""Every fault kind by its name in fault files."""


# --------------------------------------------------------------------------- actions


def _protect(data: bytes, data_id: int, counter: int) -> bytes:
    frame = bytearray(data)
    e2e.protect(frame, data_id, counter)
    return bytes(frame)


class Action:
    """One fault's behaviour during one run (made by :meth:`BusFault.action`).

    :meth:`on_frame` gets every frame passing this stage of the pipeline (targeted or not, active
    or not: some actions act after their window, a silence's restart) and returns what leaves it;
    :meth:`on_time` is called on every step of the clock and returns frames the action releases
    or makes by itself (a held frame, a flood).
    """

    has_timer: ClassVar[bool] = False
    """:meth:`on_time` and :meth:`next_due_s` do something (a held frame, a flood)."""

    def __init__(self, spec: BusFault, rng: np.random.Generator, log: Log, wire: Wire) -> None:
        self.spec = spec
        self.rng = rng
        self.log = log
        self.wire = wire
        self.every_frame = False
        """:meth:`on_frame` wants every frame, not only its targets' (a flood that starves the bus)."""

    def idle(self, t_s: float) -> bool:
        """Nothing to do for any frame at ``t_s`` (before the window, or after it with nothing left):
        the injector passes frames by without calling :meth:`on_frame`."""
        spec = self.spec
        return t_s < spec.start_s - 1e-12 or (spec.end_s is not None and t_s >= spec.end_s)

    def hits(self, item: Routed, t_s: float) -> bool:
        """The frame is a target, the window is open and the probability draw says so."""
        spec = self.spec
        if item.frame.arbitration_id not in spec.targets or not spec.is_active(t_s):
            return False
        return spec.probability >= 1.0 or bool(self.rng.random() < spec.probability)

    def on_frame(self, item: Routed, t_s: float) -> list[Routed]:
        return [item]

    def on_time(self, t_s: float) -> list[Routed]:
        return []

    def next_due_s(self) -> float | None:
        """When :meth:`on_time` has something to do next [s] (None: nothing planned)."""
        return None


class _DropAction(Action):
    spec: Drop

    def __init__(self, spec: Drop, rng: np.random.Generator, log: Log, wire: Wire) -> None:
        super().__init__(spec, rng, log, wire)
        self._armed_period: dict[int, int] = {}
        self._remaining: dict[int, int] = {}

    def on_frame(self, item: Routed, t_s: float) -> list[Routed]:
        spec = self.spec
        frame = item.frame
        if frame.arbitration_id not in spec.targets or not spec.is_active(t_s):
            return [item]
        if spec.probability < 1.0:
            if self.rng.random() < spec.probability:
                self.log("drop", frame, {"probability": spec.probability})
                return []
            return [item]
        key = frame.arbitration_id
        period = 0 if spec.period_s is None else math.floor((t_s - spec.start_s) / spec.period_s + 1e-9)
        if self._armed_period.get(key, -1) < period:
            self._armed_period[key] = period
            self._remaining[key] = spec.count
        if self._remaining.get(key, 0) > 0:
            self._remaining[key] -= 1
            self.log("drop", frame, {"period": period, "left_in_burst": self._remaining[key]})
            return []
        return [item]


class _DelayAction(Action):
    spec: Delay

    def __init__(self, spec: Delay, rng: np.random.Generator, log: Log, wire: Wire) -> None:
        super().__init__(spec, rng, log, wire)
        self._last_release: dict[int, float] = {}
        self._latest_release = -math.inf

    def idle(self, t_s: float) -> bool:
        return super().idle(t_s) and self._latest_release <= t_s  # after the window: until the queue drained

    def on_frame(self, item: Routed, t_s: float) -> list[Routed]:
        key = item.frame.arbitration_id
        if not self.hits(item, t_s):
            last = self._last_release.get(key)
            if key in self.spec.targets and last is not None and last > item.release_s:
                # after the window the queue drains in order: a frame never overtakes the delayed ones
                self.log("delay", item.frame, {"delay_s": last - item.release_s, "queued": True})
                return [Routed(item.to, item.frame, last)]
            return [item]
        spec = self.spec
        delay = spec.delay_s + (float(self.rng.uniform(0.0, spec.jitter_s)) if spec.jitter_s > 0 else 0.0)
        # FIFO per identifier: jitter delays a frame, it never lets a later one overtake it
        release = max(item.release_s + delay, self._last_release.get(key, -math.inf))
        self._last_release[key] = release
        self._latest_release = max(self._latest_release, release)
        self.log("delay", item.frame, {"delay_s": release - item.release_s})
        return [Routed(item.to, item.frame, release)]


class _ReorderAction(Action):
    spec: Reorder
    has_timer = True

    def __init__(self, spec: Reorder, rng: np.random.Generator, log: Log, wire: Wire) -> None:
        super().__init__(spec, rng, log, wire)
        self._held: dict[int, tuple[Routed, int, float]] = {}  # id -> (frame, later frames passed, held since)

    def idle(self, t_s: float) -> bool:
        return super().idle(t_s) and not self._held

    def on_frame(self, item: Routed, t_s: float) -> list[Routed]:
        key = item.frame.arbitration_id
        held = self._held.get(key)
        if held is not None:
            first, passed, since = held
            passed += 1
            if passed >= self.spec.depth:
                del self._held[key]
                self.log("reorder", first.frame, {"overtaken_by": passed})
                return [item, Routed(first.to, first.frame, item.release_s)]
            self._held[key] = (first, passed, since)
            return [item]
        if not self.hits(item, t_s):
            return [item]
        self._held[key] = (item, 0, t_s)
        return []

    def on_time(self, t_s: float) -> list[Routed]:
        out = []
        for key, (first, passed, since) in list(self._held.items()):
            if t_s - since >= self.spec.max_hold_s - 1e-9:
                del self._held[key]
                self.log("reorder_timeout", first.frame, {"overtaken_by": passed})
                out.append(Routed(first.to, first.frame, t_s))
        return out

    def next_due_s(self) -> float | None:
        if not self._held:
            return None
        return min(since for _, _, since in self._held.values()) + self.spec.max_hold_s


class _DuplicateAction(Action):
    spec: Duplicate

    def on_frame(self, item: Routed, t_s: float) -> list[Routed]:
        if not self.hits(item, t_s):
            return [item]
        self.log("duplicate", item.frame, {"copies": self.spec.copies})
        return [item] + [Routed(item.to, item.frame, item.release_s) for _ in range(self.spec.copies)]


class _ReplayAction(Action):
    spec: Replay

    def __init__(self, spec: Replay, rng: np.random.Generator, log: Log, wire: Wire) -> None:
        super().__init__(spec, rng, log, wire)
        self._history: dict[int, deque[Frame]] = {}

    def idle(self, t_s: float) -> bool:
        return self.spec.end_s is not None and t_s >= self.spec.end_s  # before the window it records

    def on_frame(self, item: Routed, t_s: float) -> list[Routed]:
        key = item.frame.arbitration_id
        if key not in self.spec.targets:
            return [item]
        history = self._history.get(key)
        if history is None:
            history = self._history[key] = deque(maxlen=self.spec.lag_frames)
        old = history[0] if len(history) == self.spec.lag_frames else None
        history.append(item.frame)  # recorded whether active or not: a replay needs its past
        if old is None or not self.hits(item, t_s):
            return [item]
        replayed = Routed(item.to, old, item.release_s)
        self.log("replay", old, {"lag_frames": self.spec.lag_frames, "replace": self.spec.replace})
        return [replayed] if self.spec.replace else [item, replayed]


class _BitFlipAction(Action):
    spec: BitFlip

    def on_frame(self, item: Routed, t_s: float) -> list[Routed]:
        frame = item.frame
        n_bits = 8 * len(frame.data)
        if n_bits == 0 or not self.hits(item, t_s):
            return [item]
        spec = self.spec
        if spec.positions:
            positions = [p for p in spec.positions if p < n_bits]
        else:
            positions = sorted(int(p) for p in self.rng.choice(n_bits, size=min(spec.bits, n_bits), replace=False))
        value = int.from_bytes(frame.data, "little")
        for p in positions:
            value ^= 1 << p
        flipped = frame.replace(data=value.to_bytes(len(frame.data), "little"))
        self.log("bit_flip", frame, {"positions": positions})
        return [Routed(item.to, flipped, item.release_s)]


class _MasqueradeAction(Action):
    spec: Masquerade

    def __init__(self, spec: Masquerade, rng: np.random.Generator, log: Log, wire: Wire) -> None:
        super().__init__(spec, rng, log, wire)
        for frame_id in spec.targets:
            msg = wire.by_id.get(frame_id)
            if msg is None or msg.data_id is None:
                raise FaultSpecError(f"masquerade: target 0x{frame_id:X} is not an E2E-protected message of the DBC")
            for name, _ in spec.values:
                msg.signal(name)  # raises UnknownMessageError (a KeyError) naming the signal
            if spec.values:
                wire.layout(msg.name)

    def on_frame(self, item: Routed, t_s: float) -> list[Routed]:
        frame = item.frame
        msg = self.wire.by_id.get(frame.arbitration_id)
        if msg is None or msg.data_id is None or len(frame.data) != msg.length or not self.hits(item, t_s):
            return [item]
        spec = self.spec
        data = frame.data
        if spec.values:
            layout = self.wire.layout(msg.name)
            raw = layout.unpack(data)
            for name, value in spec.values:
                raw[name] = msg.signal(name).to_raw(value, clip=True)
            data = bytes(layout.pack(raw))
        counter = (data[1] & 0x0F) % e2e.COUNTER_MODULUS
        counter = (counter + spec.counter_offset) % e2e.COUNTER_MODULUS
        data_id = msg.data_id if spec.data_id is None else spec.data_id
        data = _protect(data, data_id, counter)
        self.log("masquerade", frame, {"data_id": data_id, "counter": counter, "values": dict(spec.values)})
        return [Routed(item.to, frame.replace(data=data), item.release_s)]


class _DlcAction(Action):
    spec: DlcChange

    def on_frame(self, item: Routed, t_s: float) -> list[Routed]:
        if not self.hits(item, t_s):
            return [item]
        n = self.spec.length
        data = item.frame.data[:n] + bytes(max(0, n - len(item.frame.data)))
        self.log("dlc", item.frame, {"length": n})
        return [Routed(item.to, item.frame.replace(data=data), item.release_s)]


class _IdSwapAction(Action):
    spec: IdSwap

    def on_frame(self, item: Routed, t_s: float) -> list[Routed]:
        if not self.hits(item, t_s):
            return [item]
        self.log("id_swap", item.frame, {"to_id": f"0x{self.spec.to_id:X}"})
        return [Routed(item.to, item.frame.replace(arbitration_id=self.spec.to_id), item.release_s)]


class _FloodAction(Action):
    spec: Flood
    has_timer = True

    def __init__(self, spec: Flood, rng: np.random.Generator, log: Log, wire: Wire) -> None:
        super().__init__(spec, rng, log, wire)
        self._sent = 0  # frames sent so far (on each side)
        self._frame = Frame(spec.flood_id, spec.payload)
        self.every_frame = spec.starve  # a starving flood reads every frame on its sides

    def _due_count(self, t_s: float) -> int:
        """How many flood frames (per side) the schedule has sent by ``t_s``."""
        spec = self.spec
        if t_s < spec.start_s - 1e-9:
            return 0
        # frame i is due at start_s + i / rate_hz, for those before end_s
        due = math.floor((t_s - spec.start_s) * spec.rate_hz + 1e-9) + 1
        if spec.end_s is not None:
            due = min(due, math.ceil((spec.end_s - spec.start_s) * spec.rate_hz - 1e-9))
        return due

    def idle(self, t_s: float) -> bool:
        return not self.spec.starve or super().idle(t_s)  # only a starving flood acts on frames

    def on_time(self, t_s: float) -> list[Routed]:
        due = self._due_count(t_s)
        n = min(due - self._sent, self.spec.max_burst)
        if n <= 0:
            return []
        self._sent = due  # a backlog beyond max_burst is skipped, not sent later
        self.log("flood", self._frame, {"frames": n, "sides": [s.value for s in self.spec.sides]})
        return [Routed(side, self._frame, t_s) for _ in range(n) for side in self.spec.sides]

    def next_due_s(self) -> float | None:
        spec = self.spec
        t_next = spec.start_s + self._sent / spec.rate_hz
        if spec.end_s is not None and t_next >= spec.end_s:
            return None
        return t_next

    def on_frame(self, item: Routed, t_s: float) -> list[Routed]:
        spec = self.spec
        if spec.starve and spec.is_active(t_s) and item.to in spec.sides and item.frame.arbitration_id > spec.flood_id:
            self.log("starve", item.frame, {"flood_id": f"0x{spec.flood_id:X}"})
            return []
        return [item]


@dataclass
class _Restart:
    offset: int
    first: bool = True


class _SilenceAction(Action):
    spec: Silence

    def __init__(self, spec: Silence, rng: np.random.Generator, log: Log, wire: Wire) -> None:
        super().__init__(spec, rng, log, wire)
        self._restarted: dict[int, _Restart] = {}

    def idle(self, t_s: float) -> bool:
        if self.spec.restart and self.spec.end_s is not None and t_s >= self.spec.end_s:
            return False  # the restarted sender's counters are rewritten to the end of the run
        return super().idle(t_s)

    def on_frame(self, item: Routed, t_s: float) -> list[Routed]:
        spec = self.spec
        frame = item.frame
        key = frame.arbitration_id
        if key not in spec.targets or t_s < spec.start_s:
            return [item]
        if spec.is_active(t_s):
            self.log("silence", frame, {})
            return []
        msg = self.wire.by_id.get(key)
        if not spec.restart or msg is None or msg.data_id is None or len(frame.data) != msg.length:
            return [item]
        # After the window: the restarted sender's counter began again at 0 with its first frame.
        counter = (frame.data[1] & 0x0F) % e2e.COUNTER_MODULUS
        restart = self._restarted.get(key)
        if restart is None:
            restart = self._restarted[key] = _Restart(offset=counter)
        new_counter = (counter - restart.offset) % e2e.COUNTER_MODULUS
        if restart.first:
            restart.first = False
            self.log("restart", frame, {"counter": new_counter})
        return [Routed(item.to, frame.replace(data=_protect(frame.data, msg.data_id, new_counter)), item.release_s)]


ACTION_TYPES: dict[type[BusFault], type[Action]] = {
    Drop: _DropAction,
    Delay: _DelayAction,
    Reorder: _ReorderAction,
    Duplicate: _DuplicateAction,
    Replay: _ReplayAction,
    BitFlip: _BitFlipAction,
    Masquerade: _MasqueradeAction,
    DlcChange: _DlcAction,
    IdSwap: _IdSwapAction,
    Flood: _FloodAction,
    Silence: _SilenceAction,
}
"""The action each fault kind makes for a run (:meth:`BusFault.action`)."""
