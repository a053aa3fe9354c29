"""Engineering values <-> CAN frames, with end-to-end protection, driven by the DBC.

The codec compiles every message of the database once (cantools does the bit packing)
and adds what the rig needs around it:

* SI values in, SI values out; the most negative raw value of a measured signal means
  *signal not available* (``SNA`` in the DBC's value table) and decodes to NaN;
* out-of-range values on encode raise :class:`EncodeRangeError` naming the signal and
  its range (clipping only when asked with ``clip=True``);
* AUTOSAR E2E Profile 1 protection (CRC-8 + alive counter) on every message that has an
  ``E2EDataID`` attribute;
* a receive path that *classifies* every frame (:class:`RxStatus`) and never raises;
* compiled per-message encoders (:meth:`FrameCodec.encoder`) for the nodes' hot paths:
  values as a sequence, one fused loop per frame, the very same bytes as
  :meth:`FrameCodec.encode`.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from cantools.database.can import Database, Signal

from hil.wire import e2e
from hil.wire.database import load_database

if TYPE_CHECKING:
    import can


class UnknownMessageError(KeyError):
    """A message name that the DBC does not define."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "unknown message"


class EncodeRangeError(ValueError):
    """A value given to :meth:`FrameCodec.encode` is outside its signal's range, or missing."""


class RxStatus(enum.Enum):
    """Classification of one received frame."""

    OK = "ok"
    """Valid and fresh (also the first frame after start: E2E 'initial')."""
    SKIPPED = "skipped"
    """Valid and fresh, but the alive counter shows that frames were lost before it."""
    REPEATED = "repeated"
    """Valid CRC but the same counter as the previous frame: stale, rejected."""
    WRONG_SEQUENCE = "wrong_sequence"
    """Counter jumped too far: rejected, the receiver resynchronises on the next frame."""
    BAD_CRC = "bad_crc"
    """CRC does not match (or counter 15, invalid in Profile 1): rejected."""
    BAD_LENGTH = "bad_length"
    """Known identifier with a data length other than the DBC's: rejected."""
    UNKNOWN_ID = "unknown_id"
    """Identifier not in the DBC: ignored."""
    ID_TYPE_MISMATCH = "id_type_mismatch"
    """Identifier known, but standard where the DBC says extended or vice versa: rejected."""
    NOT_DATA = "not_data"
    """Remote or error frame: ignored."""
    DECODE_ERROR = "decode_error"
    """cantools could not unpack the payload: rejected."""

    # Both nodes count every frame into dicts keyed by status; Enum's own __hash__ is Python code
    # (hash of the name), a call per count. Members are singletons compared by identity, so the
    # identity hash is consistent with equality, and it is a C slot.
    __hash__ = object.__hash__

    @property
    def accepted(self) -> bool:
        """True when the frame's values may be used."""
        return self in (RxStatus.OK, RxStatus.SKIPPED)


@dataclass(frozen=True, slots=True)
class SignalSpec:
    """One signal as the DBC defines it (scale/offset map raw integers to SI)."""

    name: str
    scale: float
    offset: float
    minimum: float
    maximum: float
    unit: str
    raw_min: int
    raw_max: int
    sna_raw: int | None

    @property
    def resolution(self) -> float:
        """One raw step in SI units."""
        return abs(self.scale)

    def to_raw(self, value: float, *, clip: bool) -> int:
        """Quantise ``value`` (SI) to the nearest raw step; NaN encodes as SNA."""
        if math.isnan(value):
            if self.sna_raw is None:
                raise EncodeRangeError(f"signal {self.name}: NaN given but the signal has no SNA value")
            return self.sna_raw
        half_step = 0.5 * self.resolution
        if not self.minimum - half_step <= value <= self.maximum + half_step:
            if not clip:
                raise EncodeRangeError(
                    f"signal {self.name} = {value:g} {self.unit} is outside "
                    f"[{self.minimum:g}, {self.maximum:g}] {self.unit}"
                )
            value = min(max(value, self.minimum), self.maximum)
        raw = round((value - self.offset) / self.scale)
        return min(max(raw, self.raw_min), self.raw_max)

    def to_si(self, raw: int) -> float:
        """Raw integer to SI (NaN for SNA)."""
        if raw == self.sna_raw:
            return math.nan
        return raw * self.scale + self.offset

    def quantize(self, value: float, *, clip: bool = True) -> float:
        """The value a receiver sees after this signal crossed the wire."""
        return self.to_si(self.to_raw(value, clip=clip))


@dataclass(frozen=True, slots=True)
class MessageSpec:
    """One message of the DBC, with its schedule and E2E attributes."""

    name: str
    frame_id: int
    is_extended_id: bool
    length: int
    senders: tuple[str, ...]
    cycle_time_s: float | None
    start_delay_s: float
    send_type: str
    data_id: int | None
    crc_signal: str | None
    counter_signal: str | None
    signals: tuple[SignalSpec, ...]
    """Signals the application fills and reads (CRC and counter excluded)."""
    is_fd: bool = False
    """Sent as a CAN FD frame with bit-rate switching (the DBC's ``VFrameFormat`` is ``StandardCAN_FD``)."""

    @property
    def protected(self) -> bool:
        """True when the frame carries E2E Profile 1 protection."""
        return self.data_id is not None

    def signal(self, name: str) -> SignalSpec:
        for spec in self.signals:
            if spec.name == name:
                return spec
        raise UnknownMessageError(f"message {self.name} has no signal {name!r}")

    def in_order(self, order: Sequence[str] | None) -> tuple[SignalSpec, ...]:
        """The signals in ``order`` (each named once; None: the DBC's order), for per-message encoders.

        Raises
        ------
        ValueError
            ``order`` does not name each of the message's signals exactly once.
        """
        by_name = {s.name: s for s in self.signals}
        names = tuple(order) if order is not None else tuple(by_name)
        if sorted(names) != sorted(by_name):
            raise ValueError(
                f"message {self.name}: order must name each of its signals once "
                f"({', '.join(by_name)}), got {', '.join(names) or 'none'}"
            )
        return tuple(by_name[n] for n in names)


@dataclass(frozen=True, slots=True)
class BitLayout:
    """Where every signal of one little-endian message sits in its payload (compiled from the DBC).

    Packing is then one Python integer per frame: ``sum((raw & mask) << start)`` and
    ``int.to_bytes``. It gives exactly cantools' bytes (tested against it for every message)
    at a fraction of the cost; messages with big-endian or multiplexed signals keep using
    cantools.
    """

    length: int
    fields: tuple[tuple[str, int, int, bool], ...]
    """``(name, start bit, bit length, signed)`` for every signal, CRC and counter included."""

    @classmethod
    def of(cls, message: object) -> BitLayout | None:
        signals = getattr(message, "signals", ())
        if getattr(message, "is_multiplexed", lambda: False)() or any(
            sig.byte_order != "little_endian" for sig in signals
        ):
            return None
        return cls(
            int(getattr(message, "length", 0)),
            tuple((sig.name, int(sig.start), int(sig.length), bool(sig.is_signed)) for sig in signals),
        )

    def pack(self, raw: Mapping[str, int]) -> bytearray:
        value = 0
        for name, start, length, _signed in self.fields:
            value |= (raw[name] & ((1 << length) - 1)) << start
        return bytearray(value.to_bytes(self.length, "little"))

    def unpack(self, data: bytes | bytearray) -> dict[str, int]:
        value = int.from_bytes(data, "little")
        out: dict[str, int] = {}
        for name, start, length, signed in self.fields:
            raw = (value >> start) & ((1 << length) - 1)
            if signed and raw >> (length - 1):
                raw -= 1 << length
            out[name] = raw
        return out


@dataclass(slots=True)
class RxResult:
    """What the receive path made of one frame."""

    status: RxStatus
    name: str | None = None
    values: dict[str, float] | None = None
    lost: int = 0
    counter: int | None = None
    detail: str = ""
    timestamp_s: float = math.nan
    """When the bus received the frame [s] (python-can ``Message.timestamp``; NaN from :meth:`FrameCodec.decode`)."""


def _attribute(message: object, name: str) -> object | None:
    attributes = getattr(getattr(message, "dbc", None), "attributes", {}) or {}
    attr = attributes.get(name)
    return None if attr is None else attr.value


def _signal_spec(signal: Signal) -> SignalSpec:
    length = int(signal.length)
    if signal.is_signed:
        raw_min, raw_max = -(1 << (length - 1)), (1 << (length - 1)) - 1
    else:
        raw_min, raw_max = 0, (1 << length) - 1
    choices: Mapping[int, object] = signal.choices or {}
    sna_raw = next((int(raw) for raw, label in choices.items() if str(label) == "SNA"), None)
    scale, offset = float(signal.scale), float(signal.offset)
    return SignalSpec(
        name=signal.name,
        scale=scale,
        offset=offset,
        minimum=float(signal.minimum) if signal.minimum is not None else raw_min * scale + offset,
        maximum=float(signal.maximum) if signal.maximum is not None else raw_max * scale + offset,
        unit=signal.unit or "",
        raw_min=raw_min,
        raw_max=raw_max,
        sna_raw=sna_raw,
    )


def message_specs(database: Database) -> dict[str, MessageSpec]:
    """Compile every message of ``database`` into a :class:`MessageSpec`, by name."""
    specs: dict[str, MessageSpec] = {}
    for message in database.messages:
        data_id = _attribute(message, "E2EDataID")
        crc_name = f"{message.name}_CRC"
        counter_name = f"{message.name}_Counter"
        names = {s.name for s in message.signals}
        if data_id is not None and not {crc_name, counter_name} <= names:
            raise ValueError(f"message {message.name} has E2EDataID but no {crc_name}/{counter_name} signals")
        cycle_ms = message.cycle_time
        delay_ms = _attribute(message, "GenMsgStartDelayTime")
        specs[message.name] = MessageSpec(
            name=message.name,
            frame_id=message.frame_id,
            is_extended_id=bool(message.is_extended_frame),
            length=message.length,
            senders=tuple(message.senders),
            cycle_time_s=cycle_ms * 1e-3 if cycle_ms else None,
            start_delay_s=float(delay_ms) * 1e-3 if isinstance(delay_ms, (int, float)) else 0.0,
            send_type=str(message.send_type or "Cyclic"),
            data_id=int(data_id) if isinstance(data_id, int) else None,
            crc_signal=crc_name if data_id is not None else None,
            counter_signal=counter_name if data_id is not None else None,
            signals=tuple(_signal_spec(s) for s in message.signals if s.name not in (crc_name, counter_name)),
            is_fd=bool(message.is_fd),
        )
    return specs


class MessageEncoder:
    """One message's transmit path, compiled: SI values as a sequence in, E2E-protected payload out.

    Made by :meth:`FrameCodec.encoder`. The values come in a fixed order (the DBC's signal
    order, :attr:`MessageSpec.signals`, unless another ``order`` was given) instead of a
    dict, and one fused loop per frame quantises, range-checks and packs them with
    constants precomputed per signal. The bytes are exactly those of
    :meth:`FrameCodec.encode` for the same values: the same quantisation
    (``round((value - offset) / scale)``), NaN as SNA, the same clipping and the same
    :class:`EncodeRangeError` (a value outside its range goes through
    :meth:`SignalSpec.to_raw` itself), and the codec's own alive counter, so frames of one
    message made by both paths interleave in one counter sequence. A message without a
    compiled :class:`BitLayout` is encoded by :meth:`FrameCodec.encode`.

    With several bad values and ``clip=False``, the error names the first one in this
    encoder's order.
    """

    __slots__ = (
        "_codec",
        "_counter_mask",
        "_counter_start",
        "_counters",
        "_fields",
        "_layout",
        "_message_cls",
        "_n",
        "_signals",
        "clip",
        "names",
        "spec",
    )

    def __init__(self, codec: FrameCodec, name: str, *, clip: bool = True, order: Sequence[str] | None = None) -> None:
        spec = codec.spec(name)
        self.spec = spec
        self.clip = clip
        self._signals = spec.in_order(order)
        self.names: tuple[str, ...] = tuple(sig.name for sig in self._signals)
        """Signal of each value, in the order :meth:`encode` takes them."""
        self._codec = codec
        self._n = len(self.names)
        self._counters = codec._tx_counter
        self._message_cls: Any = None
        layout = codec._layouts[name]
        self._layout = layout
        self._fields: tuple[tuple[float, float, float, float, int, int, int, int, int], ...] = ()
        self._counter_mask = self._counter_start = 0
        if layout is None:
            return
        bits = {field[0]: (field[1], field[2]) for field in layout.fields}
        fields = []
        for index, sig in enumerate(self._signals):
            start, length = bits[sig.name]
            half_step = 0.5 * sig.resolution  # the tolerance of SignalSpec.to_raw, the same float
            fields.append(
                (
                    sig.minimum - half_step,
                    sig.maximum + half_step,
                    sig.offset,
                    sig.scale,
                    sig.raw_min,
                    sig.raw_max,
                    (1 << length) - 1,
                    start,
                    index,
                )
            )
        self._fields = tuple(fields)
        if spec.counter_signal is not None:
            start, length = bits[spec.counter_signal]
            self._counter_mask, self._counter_start = (1 << length) - 1, start

    def _length_error(self, values: Sequence[float]) -> EncodeRangeError:
        return EncodeRangeError(
            f"message {self.spec.name}: {len(values)} values given for its {self._n} signals ({', '.join(self.names)})"
        )

    def frame(self, values: Sequence[float]) -> bytearray:
        """The E2E-protected payload of ``values`` (one per signal, in :attr:`names` order), a new bytearray.

        Raises
        ------
        EncodeRangeError
            Not one value per signal, a NaN for a signal without SNA, or a value out of
            range (unless ``clip``).
        """
        if len(values) != self._n:
            raise self._length_error(values)
        layout = self._layout
        if layout is None:
            return bytearray(
                self._codec.encode(self.spec.name, dict(zip(self.names, values, strict=True)), clip=self.clip)
            )
        word = 0
        for value, (lo, hi, offset, scale, raw_min, raw_max, mask, start, index) in zip(
            map(float, values), self._fields, strict=True
        ):
            if lo <= value <= hi:  # in range (False for NaN)
                raw = round((value - offset) / scale)
                if raw < raw_min:
                    raw = raw_min
                elif raw > raw_max:
                    raw = raw_max
            else:  # NaN, or out of range: SignalSpec.to_raw decides (SNA, clip or raise)
                raw = self._signals[index].to_raw(value, clip=self.clip)
            word |= (raw & mask) << start
        spec = self.spec
        data_id = spec.data_id
        if data_id is None:
            return bytearray(word.to_bytes(layout.length, "little"))
        counters, name = self._counters, spec.name
        counter = counters[name]
        counters[name] = (counter + 1) % e2e.COUNTER_MODULUS
        word |= (counter & self._counter_mask) << self._counter_start  # the CRC field packs as 0
        frame = bytearray(word.to_bytes(layout.length, "little"))
        e2e.protect(frame, data_id, counter)
        return frame

    def encode(self, values: Sequence[float]) -> bytes:
        """:meth:`frame` as bytes: exactly :meth:`FrameCodec.encode` of the same values."""
        return bytes(self.frame(values))

    def message(self, values: Sequence[float]) -> can.Message:
        """:meth:`frame` in a python-can :class:`can.Message` with the DBC's identifier."""
        cls = self._message_cls
        if cls is None:
            import can  # the codec itself works without python-can

            cls = self._message_cls = can.Message
        spec = self.spec
        message: can.Message = cls(
            arbitration_id=spec.frame_id, is_extended_id=spec.is_extended_id, data=self.frame(values)
        )
        if spec.is_fd:  # the DBC's frame format: CAN FD with bit-rate switching
            message.is_fd = message.bitrate_switch = True
        return message


class FrameCodec:
    """Encode and decode the rig's frames (one instance per node).

    The transmit side keeps one alive counter per message; the receive side keeps one
    :class:`~hil.wire.e2e.CounterChecker` per message and counts every classification in
    :attr:`counts`.

    Parameters
    ----------
    database : cantools Database, str or Path, optional
        Default: the rig's DBC.
    max_delta_counter : int
        Largest accepted alive-counter jump (see :class:`~hil.wire.e2e.CounterChecker`).
    compiled : bool
        Pack with the compiled :class:`BitLayout` (default) instead of cantools' encoder.
    """

    def __init__(
        self,
        database: Database | str | Path | None = None,
        *,
        max_delta_counter: int = e2e.DEFAULT_MAX_DELTA_COUNTER,
        compiled: bool = True,
    ) -> None:
        self.database = database if isinstance(database, Database) else load_database(database)
        self.specs = message_specs(self.database)
        self._cantools = {m.name: m for m in self.database.messages}
        # compiled=False packs every frame with cantools (the benchmark's reference).
        self._layouts = {m.name: BitLayout.of(m) if compiled else None for m in self.database.messages}
        self._by_id: dict[int, MessageSpec] = {spec.frame_id: spec for spec in self.specs.values()}
        self._tx_counter: dict[str, int] = dict.fromkeys(self.specs, 0)
        self._rx_checker = {name: e2e.CounterChecker(max_delta_counter) for name in self.specs}
        self.max_delta_counter = max_delta_counter
        """Largest accepted alive-counter jump of every receiver of this codec."""
        self.counts: dict[RxStatus, int] = dict.fromkeys(RxStatus, 0)

    # ------------------------------------------------------------------ lookup
    def spec(self, name: str) -> MessageSpec:
        """The :class:`MessageSpec` of message ``name``."""
        try:
            return self.specs[name]
        except KeyError:
            raise UnknownMessageError(
                f"unknown message {name!r}; the DBC defines: {', '.join(sorted(self.specs))}"
            ) from None

    def spec_by_id(self, frame_id: int) -> MessageSpec | None:
        return self._by_id.get(frame_id)

    # ------------------------------------------------------------------ transmit
    def encode(self, name: str, values: Mapping[str, float], *, clip: bool = False) -> bytes:
        """Pack SI ``values`` into the payload of message ``name``, E2E-protected.

        Every application signal of the message must be given (CRC and counter are filled
        here). NaN encodes as the signal's SNA value.

        Raises
        ------
        UnknownMessageError
            ``name`` is not in the DBC.
        EncodeRangeError
            A value is missing, unknown or out of range (unless ``clip``).
        """
        spec = self.spec(name)
        raw: dict[str, int] = {}
        for signal in spec.signals:
            try:
                value = values[signal.name]
            except KeyError:
                raise EncodeRangeError(f"message {name}: no value given for signal {signal.name}") from None
            raw[signal.name] = signal.to_raw(float(value), clip=clip)
        if len(values) != len(spec.signals):
            extra = sorted(set(values) - set(raw))
            raise EncodeRangeError(f"message {name} has no signal(s) {', '.join(extra)}")
        counter = 0
        if spec.protected:
            assert spec.crc_signal is not None and spec.counter_signal is not None
            counter = self._tx_counter[name]
            self._tx_counter[name] = (counter + 1) % e2e.COUNTER_MODULUS
            raw[spec.crc_signal] = 0
            raw[spec.counter_signal] = counter
        layout = self._layouts[name]
        if layout is not None:
            frame = layout.pack(raw)
        else:
            frame = bytearray(self._cantools[name].encode(raw, scaling=False, padding=False, strict=False))
        if spec.protected:
            assert spec.data_id is not None
            e2e.protect(frame, spec.data_id, counter)
        return bytes(frame)

    def encode_message(self, name: str, values: Mapping[str, float], *, clip: bool = False) -> can.Message:
        """:meth:`encode` wrapped in a python-can :class:`can.Message` with the DBC's identifier."""
        import can  # the codec itself works without python-can

        spec = self.spec(name)
        return can.Message(
            arbitration_id=spec.frame_id,
            is_extended_id=spec.is_extended_id,
            data=self.encode(name, values, clip=clip),
            is_fd=spec.is_fd,
            bitrate_switch=spec.is_fd,
        )

    def encoder(self, name: str, *, clip: bool = True, order: Sequence[str] | None = None) -> MessageEncoder:
        """A compiled encoder of message ``name`` (see :class:`MessageEncoder`), sharing this codec's counters.

        Parameters
        ----------
        name : str
            Message name.
        clip : bool
            Clip out-of-range values (default) instead of raising :class:`EncodeRangeError`.
        order : sequence of str, optional
            Signal names in the order the values will come (each application signal once);
            default the DBC's order, ``spec(name).signals``.

        Raises
        ------
        UnknownMessageError
            ``name`` is not in the DBC.
        ValueError
            ``order`` is not the message's signals.
        """
        return MessageEncoder(self, name, clip=clip, order=order)

    def quantize(self, name: str, values: Mapping[str, float]) -> dict[str, float]:
        """The values a receiver would decode after ``values`` crossed the wire (clipped, not E2E'd)."""
        spec = self.spec(name)
        return {s.name: s.quantize(float(values[s.name])) for s in spec.signals if s.name in values}

    # ------------------------------------------------------------------ receive
    def reset_receiver(self, name: str | None = None) -> None:
        """Forget alive counters (all messages, or one): the next frame is 'initial'."""
        for key, checker in self._rx_checker.items():
            if name is None or key == name:
                checker.reset()

    def decode(
        self,
        arbitration_id: int,
        data: bytes | bytearray,
        *,
        is_extended_id: bool = False,
        is_remote_frame: bool = False,
        is_error_frame: bool = False,
    ) -> RxResult:
        """Classify and, when valid, decode one frame. Never raises."""
        try:
            result = self._classify(arbitration_id, data, is_extended_id, is_remote_frame, is_error_frame)
        except Exception as exc:  # last line of defence: a receive loop must never see an exception
            result = RxResult(RxStatus.DECODE_ERROR, detail=f"{type(exc).__name__}: {exc}")
        self.counts[result.status] += 1
        return result

    def decode_message(self, message: can.Message) -> RxResult:
        """:meth:`decode` for a python-can :class:`can.Message`, with its receive time. Never raises."""
        result = self.decode(
            message.arbitration_id,
            message.data,
            is_extended_id=message.is_extended_id,
            is_remote_frame=message.is_remote_frame,
            is_error_frame=message.is_error_frame,
        )
        result.timestamp_s = message.timestamp
        return result

    def _classify(
        self,
        arbitration_id: int,
        data: bytes | bytearray,
        is_extended_id: bool,
        is_remote_frame: bool,
        is_error_frame: bool,
    ) -> RxResult:
        if is_error_frame or is_remote_frame:
            return RxResult(RxStatus.NOT_DATA, detail="error frame" if is_error_frame else "remote frame")
        spec = self._by_id.get(arbitration_id)
        if spec is None:
            return RxResult(RxStatus.UNKNOWN_ID, detail=f"id 0x{arbitration_id:X}")
        if spec.is_extended_id != bool(is_extended_id):
            kind = "extended" if is_extended_id else "standard"
            return RxResult(RxStatus.ID_TYPE_MISMATCH, spec.name, detail=f"{kind} id 0x{arbitration_id:X}")
        if len(data) != spec.length:
            return RxResult(RxStatus.BAD_LENGTH, spec.name, detail=f"{len(data)} bytes, DBC says {spec.length}")
        counter: int | None = None
        lost = 0
        status = RxStatus.OK
        if spec.protected:
            assert spec.data_id is not None
            if not e2e.crc_ok(data, spec.data_id):
                return RxResult(RxStatus.BAD_CRC, spec.name)
            counter = data[1] & 0x0F
        try:
            layout = self._layouts[spec.name]
            decoded = (
                layout.unpack(data)
                if layout is not None
                else self._cantools[spec.name].decode(bytes(data), decode_choices=False, scaling=False)
            )
            if not isinstance(decoded, dict):
                return RxResult(RxStatus.DECODE_ERROR, spec.name, detail="multiplexed/container frame")
            raw = cast("dict[str, int]", decoded)
        except Exception as exc:  # a receive loop must never see an exception
            return RxResult(RxStatus.DECODE_ERROR, spec.name, detail=str(exc))
        if counter is not None:
            seq, lost = self._rx_checker[spec.name].check(counter)
            if seq is e2e.SequenceStatus.REPEATED:
                return RxResult(RxStatus.REPEATED, spec.name, counter=counter)
            if seq is e2e.SequenceStatus.WRONG_SEQUENCE:
                return RxResult(RxStatus.WRONG_SEQUENCE, spec.name, lost=lost, counter=counter)
            if seq is e2e.SequenceStatus.SKIPPED:
                status = RxStatus.SKIPPED
        values = {s.name: s.to_si(int(raw[s.name])) for s in spec.signals}
        return RxResult(status, spec.name, values, lost, counter)
