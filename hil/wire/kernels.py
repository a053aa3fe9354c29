"""Compiled frame packing and unpacking with E2E Profile 1, one message at a time.

The same work as :class:`~hil.wire.codec.MessageEncoder` (transmit) and
:meth:`~hil.wire.codec.FrameCodec.decode` (receive, from the length check on), as two
numba kernels over arrays: a message's layout is a few small arrays made once from the
DBC, the values are a float64 array, the payload a uint8 buffer. The codec stays the
readable specification; the tests hold these kernels to it (and to cantools) bit for bit.

* :func:`pack_frame`: SI values -> payload. Quantisation ``round((value - offset) / scale)``
  (half to even, as Python's ``round``), NaN -> the signal's SNA raw value, out-of-range
  values clipped (or reported), raw values clamped to the field, then the alive counter
  and the Profile 1 CRC.
* :func:`unpack_frame`: payload -> SI values and a status: bad length, bad CRC (or counter
  15), then the alive-counter check (repeated, wrong sequence, skipped, ok), then the
  signals, SNA -> NaN.
* :class:`FrameKernel`: one message's layout and counter state, with ``pack`` and
  ``unpack`` for Python callers; a compiled tick may call the two kernels directly with
  :attr:`FrameKernel.int_layout`, :attr:`FrameKernel.float_layout` and
  :attr:`FrameKernel.state`.
* :class:`KernelReceiver`: a node's whole receive side (dispatch by identifier, the
  identifier checks, counts), classifying every frame as :meth:`FrameCodec.decode` does.

The Profile 1 CRC here is written from docs/protocol.md: CRC-8, polynomial 0x1D, start
value 0x00, no final XOR, over the data ID's low byte, its high byte, then bytes 1..n-1.

Only what the rig's DBC uses is compiled: little-endian, non-multiplexed messages of at
most 64 bytes (CAN FD; up to 8 bytes in one 64-bit word, longer ones in one word per 8
bytes), with the Profile 1 header (CRC in byte 0, counter in bits 8..11) when they
carry an ``E2EDataID``. Anything else is refused with a :class:`ValueError` when the
:class:`FrameKernel` is made, so the node keeps the codec for it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from hil import jit
from hil.wire import e2e
from hil.wire.codec import EncodeRangeError, FrameCodec, MessageSpec, RxStatus

if TYPE_CHECKING:
    import can

# Columns of the integer layout, one row per application signal.
I_START, I_LENGTH, I_SIGNED, I_HAS_SNA, I_SNA_RAW, I_RAW_MIN, I_RAW_MAX = range(7)
# Columns of the float layout, one row per application signal [SI units of the signal].
F_SCALE, F_OFFSET, F_MINIMUM, F_MAXIMUM, F_LOW, F_HIGH = range(6)
"""``F_LOW`` / ``F_HIGH``: the range accepted without clipping, half a raw step beyond min / max."""
# Entries of the state array: the message's constants, then the counters.
S_LENGTH, S_DATA_ID, S_MAX_DELTA, S_CLIP, S_TX_COUNTER, S_RX_LAST, S_RX_COUNTER, S_RX_LOST = range(8)
"""``S_DATA_ID`` is -1 for an unprotected message; ``S_RX_LAST`` / ``S_RX_COUNTER`` are -1 when unknown."""
STATE_SIZE = 8

RX_STATUSES: tuple[RxStatus, ...] = tuple(RxStatus)
"""The :class:`RxStatus` of each status code :func:`unpack_frame` returns (its index here)."""
OK = RX_STATUSES.index(RxStatus.OK)
SKIPPED = RX_STATUSES.index(RxStatus.SKIPPED)
REPEATED = RX_STATUSES.index(RxStatus.REPEATED)
WRONG_SEQUENCE = RX_STATUSES.index(RxStatus.WRONG_SEQUENCE)
BAD_CRC = RX_STATUSES.index(RxStatus.BAD_CRC)
BAD_LENGTH = RX_STATUSES.index(RxStatus.BAD_LENGTH)

PACK_OK = -1
"""What :func:`pack_frame` returns for a frame written; ``i >= 0`` names the first bad value."""
PACK_BAD_VALUES_LENGTH = -2
PACK_BAD_OUT_LENGTH = -3
UNPACK_BAD_OUT_LENGTH = -1

COUNTER_MODULUS = e2e.COUNTER_MODULUS
_COUNTER_INVALID = 15
MAX_LENGTH = 64
"""Longest payload compiled [bytes]: a CAN FD frame's."""
WORD_LENGTH = 8
"""Payloads up to this long [bytes] (every classic frame) are packed in one 64-bit word; longer ones in one
word per 8 bytes."""


def _crc_table() -> npt.NDArray[np.uint8]:
    """CRC-8 of every byte value, polynomial 0x1D, most significant bit first (one step of the byte loop)."""
    table = np.zeros(256, dtype=np.uint8)
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table[byte] = crc
    return table


CRC_TABLE = _crc_table()


@jit.kernel
def p01_crc(data: Any, length: int, data_id: int) -> int:
    """Profile 1 CRC of ``data[:length]`` for ``data_id``: start 0x00, no final XOR, ID low, high, bytes 1..n-1."""
    crc = np.int64(CRC_TABLE[data_id & 0xFF])  # the start value 0x00 XOR the first byte is the byte itself
    crc = np.int64(CRC_TABLE[crc ^ ((data_id >> 8) & 0xFF)])
    for index in range(1, length):
        crc = np.int64(CRC_TABLE[crc ^ np.int64(data[index])])
    return int(crc)


@jit.kernel
def _quantised(int_layout: Any, float_layout: Any, i: int, value: float, clip: bool) -> tuple[bool, np.int64]:
    """``(ok, raw)``: the raw value of signal ``i`` for ``value`` [SI]; ok False when it cannot be encoded
    (NaN without an SNA value, or out of range when not clipping)."""
    scale = float_layout[i, F_SCALE]
    offset = float_layout[i, F_OFFSET]
    if float_layout[i, F_LOW] <= value <= float_layout[i, F_HIGH]:  # False for NaN
        raw = np.int64(round((value - offset) / scale))
    elif np.isnan(value):
        if int_layout[i, I_HAS_SNA] == 0:
            return False, np.int64(0)
        return True, np.int64(int_layout[i, I_SNA_RAW])  # the SNA value is a raw value already
    else:
        if not clip:
            return False, np.int64(0)
        value = min(max(value, float_layout[i, F_MINIMUM]), float_layout[i, F_MAXIMUM])
        raw = np.int64(round((value - offset) / scale))
    return True, min(max(raw, int_layout[i, I_RAW_MIN]), int_layout[i, I_RAW_MAX])


@jit.kernel
def pack_frame(int_layout: Any, float_layout: Any, state: Any, values: Any, out: Any) -> int:
    """Quantise ``values`` [SI] into ``out`` (the payload), with the alive counter and the CRC.

    Parameters
    ----------
    int_layout, float_layout : ndarray
        The message's layout (see :class:`FrameKernel`), one row per value.
    state : ndarray of int64
        The message's constants and counters; the transmit counter advances by one per frame written.
    values : ndarray of float64
        One SI value per signal, NaN for *signal not available*.
    out : writable uint8 buffer
        At least ``state[S_LENGTH]`` bytes; only those are written.

    Returns
    -------
    int
        :data:`PACK_OK`; the index of the first value that cannot be encoded (NaN without an SNA
        value, or out of range when not clipping); :data:`PACK_BAD_VALUES_LENGTH` or
        :data:`PACK_BAD_OUT_LENGTH`. Nothing is written and the counter stays unless :data:`PACK_OK`.
    """
    n = int_layout.shape[0]
    if values.shape[0] != n:
        return PACK_BAD_VALUES_LENGTH
    length = state[S_LENGTH]
    if len(out) < length:
        return PACK_BAD_OUT_LENGTH
    if length > WORD_LENGTH:
        return _pack_wide(int_layout, float_layout, state, values, out)
    clip = state[S_CLIP] != 0
    word = np.int64(0)
    # The quantisation of _quantised, written out: a call per signal made this loop 2-4x slower (measured).
    for i in range(n):
        value = values[i]
        scale = float_layout[i, F_SCALE]
        offset = float_layout[i, F_OFFSET]
        if float_layout[i, F_LOW] <= value <= float_layout[i, F_HIGH]:  # False for NaN
            raw = np.int64(round((value - offset) / scale))
        elif np.isnan(value):
            if int_layout[i, I_HAS_SNA] == 0:
                return i
            raw = int_layout[i, I_SNA_RAW]
        else:
            if not clip:
                return i
            value = min(max(value, float_layout[i, F_MINIMUM]), float_layout[i, F_MAXIMUM])
            raw = np.int64(round((value - offset) / scale))
        if not np.isnan(values[i]):  # the SNA value is a raw value already
            raw = min(max(raw, int_layout[i, I_RAW_MIN]), int_layout[i, I_RAW_MAX])
        mask = (np.int64(1) << int_layout[i, I_LENGTH]) - 1
        word |= (raw & mask) << int_layout[i, I_START]
    data_id = state[S_DATA_ID]
    if data_id >= 0:
        counter = state[S_TX_COUNTER]
        state[S_TX_COUNTER] = (counter + 1) % COUNTER_MODULUS
        word |= counter << 8  # the counter's bits 8..11; the CRC's byte 0 packs as 0
    for index in range(length):
        out[index] = (word >> (8 * index)) & 0xFF
    if data_id >= 0:
        out[0] = p01_crc(out, length, data_id)
    return PACK_OK


@jit.kernel
def _pack_wide(int_layout: Any, float_layout: Any, state: Any, values: Any, out: Any) -> int:
    """:func:`pack_frame` of a payload longer than 8 bytes (CAN FD): the fields in one 64-bit word per 8 bytes,
    a field that crosses a word boundary split between the two."""
    n = int_layout.shape[0]
    length = state[S_LENGTH]
    clip = state[S_CLIP] != 0
    words = np.zeros((length + 7) // 8, dtype=np.int64)
    for i in range(n):
        ok, raw = _quantised(int_layout, float_layout, i, values[i], clip)
        if not ok:
            return i
        bits = int_layout[i, I_LENGTH]
        field = raw & ((np.int64(1) << bits) - 1)
        start = int_layout[i, I_START]
        w, shift = start >> 6, start & 63
        words[w] |= field << shift  # bits beyond the word's 64 drop out: they go to the next word
        if shift + bits > 64:
            words[w + 1] |= field >> (64 - shift)
    data_id = state[S_DATA_ID]
    if data_id >= 0:
        counter = state[S_TX_COUNTER]
        state[S_TX_COUNTER] = (counter + 1) % COUNTER_MODULUS
        words[0] |= counter << 8  # the counter's bits 8..11; the CRC's byte 0 packs as 0
    for index in range(length):
        out[index] = (words[index >> 3] >> (8 * (index & 7))) & 0xFF
    if data_id >= 0:
        out[0] = p01_crc(out, length, data_id)
    return PACK_OK


@jit.kernel
def unpack_frame(int_layout: Any, float_layout: Any, state: Any, data: Any, out: Any) -> int:
    """Classify the payload ``data`` and, when it is accepted, write its SI values into ``out``.

    Parameters
    ----------
    int_layout, float_layout, state : ndarray
        As for :func:`pack_frame`. Here the receive counter state in ``state`` is updated as
        :class:`~hil.wire.e2e.CounterChecker` does, and ``state[S_RX_COUNTER]`` and
        ``state[S_RX_LOST]`` tell the frame's counter and the frames lost before it.
    data : uint8 buffer
        The payload as received (bytes, bytearray or ndarray).
    out : ndarray of float64
        One SI value per signal, NaN for SNA; written only for ``OK`` and ``SKIPPED``.

    Returns
    -------
    int
        A status code, the index of its :class:`RxStatus` in :data:`RX_STATUSES`, or
        :data:`UNPACK_BAD_OUT_LENGTH` (nothing read).
    """
    n = int_layout.shape[0]
    if out.shape[0] < n:
        return UNPACK_BAD_OUT_LENGTH
    state[S_RX_COUNTER] = -1
    state[S_RX_LOST] = 0
    length = state[S_LENGTH]
    if len(data) != length:
        return BAD_LENGTH
    status = OK
    data_id = state[S_DATA_ID]
    if data_id >= 0:
        counter = np.int64(data[1]) & 0x0F
        if counter == _COUNTER_INVALID or p01_crc(data, length, data_id) != np.int64(data[0]):
            return BAD_CRC
        state[S_RX_COUNTER] = counter
        last = state[S_RX_LAST]
        if last >= 0:
            delta = (counter - last) % COUNTER_MODULUS
            if delta == 0:
                return REPEATED
            if delta > state[S_MAX_DELTA]:
                state[S_RX_LAST] = -1  # too far: resynchronise on the next frame
                state[S_RX_LOST] = delta - 1
                return WRONG_SEQUENCE
            if delta > 1:
                status = SKIPPED
                state[S_RX_LOST] = delta - 1
        state[S_RX_LAST] = counter
    if length > WORD_LENGTH:
        _unpack_wide(int_layout, float_layout, length, data, out)
        return status
    word = np.int64(0)
    for index in range(length):
        word |= np.int64(data[index]) << (8 * index)
    for i in range(n):  # _store written out, as in pack_frame
        bits = int_layout[i, I_LENGTH]
        raw = (word >> int_layout[i, I_START]) & ((np.int64(1) << bits) - 1)
        if int_layout[i, I_SIGNED] != 0 and (raw >> (bits - 1)) != 0:
            raw -= np.int64(1) << bits
        if int_layout[i, I_HAS_SNA] != 0 and raw == int_layout[i, I_SNA_RAW]:
            out[i] = np.nan
        else:
            out[i] = raw * float_layout[i, F_SCALE] + float_layout[i, F_OFFSET]
    return status


@jit.kernel
def _store(int_layout: Any, float_layout: Any, i: int, raw: int, out: Any) -> None:
    """``out[i]``: signal ``i``'s SI value of the field ``raw`` (its bits, unsigned), NaN for SNA."""
    bits = int_layout[i, I_LENGTH]
    if int_layout[i, I_SIGNED] != 0 and (raw >> (bits - 1)) != 0:
        raw -= np.int64(1) << bits
    if int_layout[i, I_HAS_SNA] != 0 and raw == int_layout[i, I_SNA_RAW]:
        out[i] = np.nan
    else:
        out[i] = raw * float_layout[i, F_SCALE] + float_layout[i, F_OFFSET]


@jit.kernel
def _unpack_wide(int_layout: Any, float_layout: Any, length: int, data: Any, out: Any) -> None:
    """The signals of a payload longer than 8 bytes (CAN FD), one 64-bit word per 8 bytes (see :func:`_pack_wide`)."""
    words = np.zeros((length + 7) // 8, dtype=np.int64)
    for index in range(length):
        words[index >> 3] |= np.int64(data[index]) << (8 * (index & 7))
    for i in range(int_layout.shape[0]):
        bits = int_layout[i, I_LENGTH]
        start = int_layout[i, I_START]
        w, shift = start >> 6, start & 63
        low = 64 - shift  # bits of the field in word w (or more)
        if bits <= low:
            raw = (words[w] >> shift) & ((np.int64(1) << bits) - 1)
        else:
            raw = (words[w] >> shift) & ((np.int64(1) << low) - 1)
            raw |= (words[w + 1] & ((np.int64(1) << (bits - low)) - 1)) << low
        _store(int_layout, float_layout, i, raw, out)


def _layout_error(spec: MessageSpec, why: str) -> ValueError:
    return ValueError(f"message {spec.name}: no compiled frame kernel ({why}); use the codec")


class FrameKernel:
    """One message's compiled transmit and receive path (see the module text).

    Made from a codec (its :class:`~hil.wire.codec.MessageSpec` and cantools' bit layout);
    the kernel keeps its own alive counters, so it must be the message's only transmit
    path (frames made by the codec for the same message would not continue its sequence)
    and its only receive path.

    Parameters
    ----------
    codec : FrameCodec
        Source of the message's layout.
    name : str
        Message name.
    clip : bool
        Clip out-of-range values (default, as :meth:`FrameCodec.encoder`) instead of raising.
    order : sequence of str, optional
        Signal names in the order of the values (each application signal once); default the
        DBC's order, ``codec.spec(name).signals``.
    max_delta_counter : int, optional
        Largest accepted alive-counter jump; default the codec's.

    Raises
    ------
    UnknownMessageError
        ``name`` is not in the DBC.
    ValueError
        ``order`` is not the message's signals, or the message cannot be compiled.
    """

    __slots__ = ("_signals", "clip", "float_layout", "int_layout", "names", "spec", "state")

    def __init__(
        self,
        codec: FrameCodec,
        name: str,
        *,
        clip: bool = True,
        order: Sequence[str] | None = None,
        max_delta_counter: int | None = None,
    ) -> None:
        spec = codec.spec(name)
        self.spec = spec
        self.clip = clip
        self._signals = spec.in_order(order)
        self.names: tuple[str, ...] = tuple(sig.name for sig in self._signals)
        """Signal of each value, in the order of ``values`` and ``out_values``."""
        message = codec.database.get_message_by_name(name)
        if message.is_multiplexed():
            raise _layout_error(spec, "multiplexed")
        if spec.length > MAX_LENGTH:
            raise _layout_error(spec, f"{spec.length} bytes, more than {MAX_LENGTH}")
        bits = {}
        for dbc_signal in message.signals:
            if dbc_signal.byte_order != "little_endian":
                raise _layout_error(spec, f"signal {dbc_signal.name} is big-endian")
            bits[dbc_signal.name] = (int(dbc_signal.start), int(dbc_signal.length), bool(dbc_signal.is_signed))
        if spec.protected and (
            bits[str(spec.crc_signal)][:2] != (0, 8) or bits[str(spec.counter_signal)][:2] != (8, 4)
        ):
            raise _layout_error(spec, "its CRC is not byte 0 or its counter not bits 8..11 (E2E Profile 1)")
        self.int_layout = np.zeros((len(self.names), 7), dtype=np.int64)
        """Per value: start bit, bit length, signed, has SNA, SNA raw, raw min, raw max (``I_*`` columns)."""
        self.float_layout = np.zeros((len(self.names), 6), dtype=np.float64)
        """Per value: scale, offset, minimum, maximum, low and high ends of the unclipped range (``F_*``)."""
        for row, sig in enumerate(self._signals):
            start, length, signed = bits[sig.name]
            sna_raw = sig.sna_raw
            self.int_layout[row] = (
                start,
                length,
                int(signed),
                int(sna_raw is not None),
                0 if sna_raw is None else sna_raw,
                sig.raw_min,
                sig.raw_max,
            )
            half_step = 0.5 * sig.resolution  # SignalSpec.to_raw's tolerance, the same float
            self.float_layout[row] = (
                sig.scale,
                sig.offset,
                sig.minimum,
                sig.maximum,
                sig.minimum - half_step,
                sig.maximum + half_step,
            )
        if max_delta_counter is None:
            max_delta_counter = codec.max_delta_counter
        if not 1 <= max_delta_counter < COUNTER_MODULUS:
            raise ValueError(f"max_delta_counter must be in 1..{COUNTER_MODULUS - 1}, got {max_delta_counter}")
        self.state = np.zeros(STATE_SIZE, dtype=np.int64)
        """Constants and counters (``S_*`` entries), updated in place by the kernels."""
        self.state[S_LENGTH] = spec.length
        self.state[S_DATA_ID] = spec.data_id if spec.data_id is not None else -1
        self.state[S_MAX_DELTA] = max_delta_counter
        self.state[S_CLIP] = clip
        self.state[S_RX_LAST] = self.state[S_RX_COUNTER] = -1

    # ------------------------------------------------------------------ transmit
    def pack(self, values: npt.NDArray[np.float64], out_bytes: Any) -> None:
        """Write the E2E-protected payload of ``values`` into ``out_bytes``; the counter advances.

        Parameters
        ----------
        values : ndarray of float64
            One SI value per signal, in :attr:`names` order; NaN encodes as SNA.
        out_bytes : bytearray or uint8 ndarray
            At least ``spec.length`` bytes; the first ``spec.length`` are written.

        Raises
        ------
        EncodeRangeError
            Not one value per signal, a NaN for a signal without SNA, or a value out of range
            (unless ``clip``): the message of :meth:`FrameCodec.encode`. Nothing is written then.
        ValueError
            ``out_bytes`` is shorter than the payload.
        """
        code = pack_frame(self.int_layout, self.float_layout, self.state, values, out_bytes)
        if code != PACK_OK:
            self._raise_for(code, values, out_bytes)

    def frame(self, values: npt.NDArray[np.float64]) -> bytearray:
        """:meth:`pack` into a new bytearray."""
        out = bytearray(self.spec.length)
        self.pack(values, out)
        return out

    def _raise_for(self, code: int, values: npt.NDArray[np.float64], out_bytes: Any) -> None:
        if code == PACK_BAD_VALUES_LENGTH:
            raise EncodeRangeError(
                f"message {self.spec.name}: {len(values)} values given for its "
                f"{len(self.names)} signals ({', '.join(self.names)})"
            )
        if code == PACK_BAD_OUT_LENGTH:
            raise ValueError(
                f"message {self.spec.name}: {len(out_bytes)} bytes given for its {self.spec.length}-byte payload"
            )
        # The codec's own check raises its own error for this value.
        self._signals[code].to_raw(float(values[code]), clip=self.clip)
        raise AssertionError(f"pack_frame refused value {code} ({values[code]!r}) that the codec accepts")

    @property
    def tx_counter(self) -> int:
        """Alive counter of the next frame :meth:`pack` writes (0..14)."""
        return int(self.state[S_TX_COUNTER])

    @tx_counter.setter
    def tx_counter(self, counter: int) -> None:
        if not 0 <= counter < COUNTER_MODULUS:
            raise ValueError(f"E2E P01 counter must be in 0..{COUNTER_MODULUS - 1}, got {counter}")
        self.state[S_TX_COUNTER] = counter

    # ------------------------------------------------------------------ receive
    def unpack(self, data: Any, out_values: npt.NDArray[np.float64]) -> int:
        """Classify the payload ``data`` and write its SI values into ``out_values`` when accepted.

        Returns
        -------
        int
            Status code: ``RX_STATUSES[code]`` is the :class:`RxStatus` that
            :meth:`FrameCodec.decode` gives the same frame (this kernel's counter state
            standing for the codec's). ``out_values`` is written for ``OK`` and ``SKIPPED`` only.

        Raises
        ------
        ValueError
            ``out_values`` has fewer entries than the message has signals.
        """
        code: int = unpack_frame(self.int_layout, self.float_layout, self.state, data, out_values)
        if code == UNPACK_BAD_OUT_LENGTH:
            raise ValueError(
                f"message {self.spec.name}: room for {len(out_values)} values, it has {len(self.names)} signals"
            )
        return code

    def reset_receiver(self) -> None:
        """Forget the last received counter: the next valid frame is 'initial' (accepted)."""
        self.state[S_RX_LAST] = -1

    @property
    def rx_counter(self) -> int | None:
        """Alive counter of the last frame :meth:`unpack` read past its CRC check (None otherwise or unprotected)."""
        counter = int(self.state[S_RX_COUNTER])
        return None if counter < 0 else counter

    @property
    def rx_lost(self) -> int:
        """Frames missing before the last frame :meth:`unpack` classified (skipped or wrong sequence)."""
        return int(self.state[S_RX_LOST])


def frame_kernels(codec: FrameCodec, *, clip: bool = True) -> dict[str, FrameKernel]:
    """A :class:`FrameKernel` for every message of ``codec``'s DBC that can be compiled, by name."""
    kernels: dict[str, FrameKernel] = {}
    for name in codec.specs:
        try:
            kernels[name] = FrameKernel(codec, name, clip=clip)
        except ValueError:
            continue  # left to the codec
    return kernels


UNKNOWN_ID = RX_STATUSES.index(RxStatus.UNKNOWN_ID)
ID_TYPE_MISMATCH = RX_STATUSES.index(RxStatus.ID_TYPE_MISMATCH)
NOT_DATA = RX_STATUSES.index(RxStatus.NOT_DATA)


class KernelReceiver:
    """A node's receive side over the kernels: dispatch by identifier, classify, count.

    The same classification as :meth:`FrameCodec.decode` for every frame (not data,
    unknown identifier, standard/extended mismatch, then :meth:`FrameKernel.unpack`), and the
    same counts, in :data:`RX_STATUSES` order (the order of ``FrameCodec.counts``).

    Parameters
    ----------
    codec : FrameCodec
        Source of the layouts; every message of its DBC must compile (see :class:`FrameKernel`).
    orders : mapping of str to sequence of str, optional
        Signal order of the values of some messages (default the DBC's).
    max_delta_counter : int, optional
        Largest accepted alive-counter jump; default the codec's.

    Raises
    ------
    ValueError
        A message of the DBC cannot be compiled, or an order is not its message's signals.
    """

    __slots__ = ("by_id", "counts", "values")

    def __init__(
        self,
        codec: FrameCodec,
        *,
        orders: Mapping[str, Sequence[str]] | None = None,
        max_delta_counter: int | None = None,
    ) -> None:
        orders = orders or {}
        self.by_id: dict[int, FrameKernel] = {
            spec.frame_id: FrameKernel(codec, name, order=orders.get(name), max_delta_counter=max_delta_counter)
            for name, spec in codec.specs.items()
        }
        """The kernel of each frame identifier."""
        self.values: dict[int, npt.NDArray[np.float64]] = {
            frame_id: np.full(len(kernel.names), np.nan) for frame_id, kernel in self.by_id.items()
        }
        """SI values of the last accepted frame of each identifier, in its kernel's ``names`` order."""
        self.counts = np.zeros(len(RX_STATUSES), dtype=np.int64)
        """Frames classified, by status code (``counts[code]``, :data:`RX_STATUSES` order)."""

    def receive(
        self,
        arbitration_id: int,
        data: Any,
        *,
        is_extended_id: bool = False,
        is_remote_frame: bool = False,
        is_error_frame: bool = False,
    ) -> int:
        """Classify one frame, count it, and for an accepted one write :attr:`values` of its identifier.

        Returns
        -------
        int
            Status code, ``RX_STATUSES[code]`` the :class:`RxStatus`. Never raises for any frame.
        """
        if is_error_frame or is_remote_frame:
            code = NOT_DATA
        else:
            kernel = self.by_id.get(arbitration_id)
            if kernel is None:
                code = UNKNOWN_ID
            elif kernel.spec.is_extended_id != bool(is_extended_id):
                code = ID_TYPE_MISMATCH
            else:
                code = kernel.unpack(data, self.values[arbitration_id])
        self.counts[code] += 1
        return code

    def receive_message(self, message: can.Message) -> int:
        """:meth:`receive` for a python-can :class:`can.Message`."""
        return self.receive(
            message.arbitration_id,
            message.data,
            is_extended_id=message.is_extended_id,
            is_remote_frame=message.is_remote_frame,
            is_error_frame=message.is_error_frame,
        )

    def reset_receiver(self, name: str | None = None) -> None:
        """Forget alive counters (all messages, or message ``name``): the next frame is 'initial'."""
        for kernel in self.by_id.values():
            if name is None or kernel.spec.name == name:
                kernel.reset_receiver()


@jit.register_warm_up(__name__)
def _warm_up() -> None:
    """Compile both kernels for every buffer type the nodes pass (ndarray, bytearray, bytes)."""
    int_layout = np.array([[12, 17, 1, 1, -65536, -65536, 65535]], dtype=np.int64)
    float_layout = np.array([[1e-5, 0.0, -0.5, 0.5, -0.500005, 0.500005]])
    state = np.array([8, 0x0A01, 3, 1, 0, -1, -1, 0], dtype=np.int64)
    values = np.zeros(1)
    for out in (np.zeros(8, dtype=np.uint8), bytearray(8)):
        pack_frame(int_layout, float_layout, state, values, out)
        for data in (out, bytes(out)):
            unpack_frame(int_layout, float_layout, state, data, values)
