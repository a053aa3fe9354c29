"""End-to-end protection: AUTOSAR E2E Profile 1, as the maintained ``autosar-e2e`` package computes it.

Layout on every protected frame (declared in the DBC, checked by the codec):

* byte 0: the Profile 1 CRC, :func:`p01_crc`. It is a CRC-8 with the SAE J1850 polynomial
  0x1D (not reflected) but an effective **start value 0x00 and no final XOR**, computed
  over the 16-bit data ID, low byte first, then high byte (``E2E_P01_DATAID_BOTH``), then
  bytes 1..n-1 of the frame (byte 0, the CRC itself, is left out). That is not plain
  CRC-8/SAE-J1850 (start 0xFF, final XOR 0xFF, :func:`crc8_sae_j1850`): Profile 1 chains
  ``Crc_CalculateCRC8`` calls with start value 0xFF, which the library turns into a
  register start of 0x00, and XORs the result with 0xFF once more, which undoes the final
  XOR. On ``b"123456789"`` the wire's CRC-8 (:func:`crc8_p01`) gives 0x37, plain J1850 0x4B.
* byte 1, bits 0-3: the alive counter, 0..14 (15 is invalid in Profile 1).

The CRC arithmetic comes from ``autosar-e2e`` (a C extension); this module adds the
receiver's counter state machine.
"""

from __future__ import annotations

import enum

import e2e.crc
import e2e.p01

COUNTER_MODULUS = 15
"""Profile 1 alive counter counts 0..14 and wraps; 15 never appears on a valid frame."""

DEFAULT_MAX_DELTA_COUNTER = 3
"""Largest counter jump still accepted as fresh data (so at most 2 frames lost in a row)."""


def crc8_sae_j1850(data: bytes) -> int:
    """Plain CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xor-out 0xFF); check value of b"123456789" is 0x4B.

    Not the CRC on the wire: that is :func:`crc8_p01` (start 0x00, no final XOR), see the module text.
    """
    return int(e2e.crc.calculate_crc8(bytes(data)))


def crc8_p01(data: bytes) -> int:
    """The CRC-8 of E2E Profile 1: poly 0x1D, start 0x00, no final XOR; check value of b"123456789" is 0x37.

    Computed the way Profile 1 calls the library: a chained call (``first_call=False``)
    with start value 0xFF starts the register at 0x00, and XOR-ing the result with 0xFF
    undoes the library's final XOR.
    """
    return int(e2e.crc.calculate_crc8(bytes(data), start_value=0xFF, first_call=False)) ^ 0xFF


def p01_crc(frame: bytes | bytearray, data_id: int) -> int:
    """The byte-0 CRC that Profile 1 (``DATAID_BOTH``) gives ``frame`` for ``data_id`` (byte 0 ignored).

    :func:`crc8_p01` over the data ID's low byte, its high byte, then ``frame[1:]``.
    """
    return crc8_p01(bytes((data_id & 0xFF, (data_id >> 8) & 0xFF)) + bytes(frame[1:]))


def protect(frame: bytearray, data_id: int, counter: int) -> None:
    """Write ``counter`` into the low nibble of byte 1, then the CRC into byte 0 (in place)."""
    if not 0 <= counter < COUNTER_MODULUS:
        raise ValueError(f"E2E P01 counter must be in 0..{COUNTER_MODULUS - 1}, got {counter}")
    frame[1] = (frame[1] & 0xF0) | counter
    e2e.p01.e2e_p01_protect(frame, data_id, increment_counter=False)


def crc_ok(frame: bytes | bytearray, data_id: int) -> bool:
    """True when byte 0 holds the right CRC for ``data_id`` (False for a counter of 15 too)."""
    if len(frame) < 2:
        return False
    # the C extension wants a writable buffer even to check
    return bool(e2e.p01.e2e_p01_check(bytearray(frame), data_id))


class SequenceStatus(enum.Enum):
    """Result of the receiver's alive-counter check (the Profile 1 check state machine)."""

    INITIAL = "initial"
    """First valid frame since start or resynchronisation: data accepted."""
    OK = "ok"
    """Counter advanced by exactly one."""
    REPEATED = "repeated"
    """Same counter as the last accepted frame: stale data, rejected."""
    SKIPPED = "skipped"
    """Counter advanced by 2..max_delta: data accepted, some frames were lost."""
    WRONG_SEQUENCE = "wrong_sequence"
    """Counter jumped further than max_delta: rejected, the next frame resynchronises."""


class CounterChecker:
    """Alive-counter supervision for one message on the receive side.

    Parameters
    ----------
    max_delta : int
        Largest accepted counter increment (1 means no loss tolerated).
    """

    __slots__ = ("_last", "max_delta")

    def __init__(self, max_delta: int = DEFAULT_MAX_DELTA_COUNTER) -> None:
        if not 1 <= max_delta < COUNTER_MODULUS:
            raise ValueError(f"max_delta must be in 1..{COUNTER_MODULUS - 1}, got {max_delta}")
        self.max_delta = max_delta
        self._last: int | None = None

    def reset(self) -> None:
        """Forget the last counter: the next frame is INITIAL."""
        self._last = None

    def check(self, counter: int) -> tuple[SequenceStatus, int]:
        """Classify ``counter`` and update the state.

        Returns
        -------
        status : SequenceStatus
        lost : int
            Number of frames missing between the last accepted frame and this one.
        """
        last = self._last
        if last is None:
            self._last = counter
            return SequenceStatus.INITIAL, 0
        delta = (counter - last) % COUNTER_MODULUS
        if delta == 0:
            return SequenceStatus.REPEATED, 0
        if delta == 1:
            self._last = counter
            return SequenceStatus.OK, 0
        if delta <= self.max_delta:
            self._last = counter
            return SequenceStatus.SKIPPED, delta - 1
        # Too far: do not trust this frame, resynchronise on the next one.
        self._last = None
        return SequenceStatus.WRONG_SEQUENCE, delta - 1
