"""Random and mutated CAN frames: what a fuzzer puts on the rig's bus.

:class:`FrameMutator` makes one frame at a time from a seeded :class:`random.Random` and a
pool of valid frames (the latest genuine frame of each identifier, fed in by the caller
from the live bus, so counters and values are current). Each frame is a
:class:`FuzzFrame` (a :class:`can.Message` that carries the name of its mutation), one of
:data:`MUTATIONS`:

random          any identifier (standard or extended, a DBC one or not), length 0..64
                (above 8 as CAN FD), random bytes, now and then the remote or error flag
bit_flip        a valid frame with 1-3 bits flipped (the CRC must catch them)
masquerade      a valid frame, payload rewritten, counter next / repeated / far off, CRC
                recomputed over its own data ID: a consistent frame with foreign values
wrong_data_id   a valid frame whose CRC is recomputed over another message's data ID
id_swap         a valid frame's bytes on another DBC identifier
length          a valid frame cut or padded to a random length 0..64
id_type         a valid frame with the standard/extended flag flipped
remote          a valid frame with the remote flag set
error           a valid frame with the error flag set
fd              a valid frame with the CAN FD flag (and bit-rate switch) set
replay          an exact copy of a valid frame (same counter)

No frame ever leaves the process: the caller sends them on an in-process bus.
"""

from __future__ import annotations

import random
from collections.abc import Mapping
from typing import Any

import can

from hil.wire.codec import FrameCodec, MessageSpec
from hil.wire.e2e import COUNTER_MODULUS, protect

MUTATIONS: tuple[str, ...] = (
    "random",
    "bit_flip",
    "masquerade",
    "wrong_data_id",
    "id_swap",
    "length",
    "id_type",
    "remote",
    "error",
    "fd",
    "replay",
)
"""Every kind of frame :class:`FrameMutator` makes, in report order."""

_WEIGHTS: dict[str, float] = {
    "random": 0.25,
    "bit_flip": 0.15,
    "masquerade": 0.15,
    "wrong_data_id": 0.05,
    "id_swap": 0.08,
    "length": 0.08,
    "id_type": 0.05,
    "remote": 0.04,
    "error": 0.04,
    "fd": 0.05,
    "replay": 0.06,
}

FD_LENGTHS = (12, 16, 20, 24, 32, 48, 64)
"""CAN FD data lengths above 8 bytes."""


class FuzzFrame(can.Message):
    """A :class:`can.Message` made by the fuzzer; ``mutation`` names how (one of :data:`MUTATIONS`)."""

    __slots__ = ("mutation",)

    def __init__(self, mutation: str, **kwargs: Any) -> None:
        super().__init__(check=False, **kwargs)  # the fuzzer makes frames python-can would refuse
        self.mutation = mutation


class FrameMutator:
    """Seeded maker of :class:`FuzzFrame` s (see the module docstring).

    Parameters
    ----------
    codec : FrameCodec
        The DBC's messages (identifiers, lengths, data IDs).
    seed : int
        Seed of the frame stream: the same seed and the same valid pool give the same frames.
    """

    def __init__(self, codec: FrameCodec, seed: int) -> None:
        self.rng = random.Random(seed)
        self.specs: tuple[MessageSpec, ...] = tuple(codec.specs.values())
        self.by_id: dict[int, MessageSpec] = {s.frame_id: s for s in self.specs}
        self.protected: tuple[MessageSpec, ...] = tuple(s for s in self.specs if s.data_id is not None)
        self._kinds = tuple(_WEIGHTS)
        self._cum = []
        total = 0.0
        for kind in self._kinds:
            total += _WEIGHTS[kind]
            self._cum.append(total)
        self.made = dict.fromkeys(MUTATIONS, 0)
        """Frames made so far, by mutation."""

    # ------------------------------------------------------------------ helpers
    def _random_bytes(self, n: int) -> bytearray:
        return bytearray(self.rng.getrandbits(8) for _ in range(n))

    def _random_length(self) -> int:
        rng = self.rng
        return rng.randint(0, 8) if rng.random() < 0.8 else rng.choice(FD_LENGTHS)

    def _frame(
        self,
        mutation: str,
        arbitration_id: int,
        data: bytes | bytearray,
        *,
        is_extended_id: bool = False,
        is_remote_frame: bool = False,
        is_error_frame: bool = False,
        is_fd: bool | None = None,
    ) -> FuzzFrame:
        self.made[mutation] += 1
        fd = len(data) > 8 if is_fd is None else is_fd
        return FuzzFrame(
            mutation,
            arbitration_id=arbitration_id,
            data=bytes(data),
            dlc=len(data),
            is_extended_id=is_extended_id,
            is_remote_frame=is_remote_frame,
            is_error_frame=is_error_frame,
            is_fd=fd,
            bitrate_switch=fd,
        )

    def _random(self) -> FuzzFrame:
        rng = self.rng
        extended = rng.random() < 0.3
        if rng.random() < 0.5:
            arbitration_id = rng.choice(self.specs).frame_id
        else:
            arbitration_id = rng.getrandbits(29 if extended else 11)
        flag = rng.random()
        return self._frame(
            "random",
            arbitration_id,
            self._random_bytes(self._random_length()),
            is_extended_id=extended,
            is_remote_frame=flag < 0.03,
            is_error_frame=0.03 <= flag < 0.06,
        )

    # ------------------------------------------------------------------ one frame
    def next_frame(self, valid: Mapping[int, can.Message]) -> FuzzFrame:
        """One fuzz frame; the mutations of valid frames draw from ``valid`` (identifier -> latest frame).

        With no valid frame yet every frame is ``random``.
        """
        rng = self.rng
        r = rng.random() * self._cum[-1]
        kind = next(k for k, c in zip(self._kinds, self._cum, strict=True) if r < c)
        if kind == "random" or not valid:
            return self._random()
        base = valid[rng.choice(list(valid))]
        spec = self.by_id.get(base.arbitration_id)
        data = bytearray(base.data)
        ext = bool(base.is_extended_id)
        if kind == "bit_flip":
            for _ in range(rng.randint(1, 3)):
                bit = rng.randrange(8 * max(1, len(data)))
                if data:
                    data[bit // 8] ^= 1 << (bit % 8)
            return self._frame(kind, base.arbitration_id, data, is_extended_id=ext)
        if kind == "masquerade" and spec is not None and spec.data_id is not None and len(data) >= 2:
            for i in range(2, len(data)):
                if rng.random() < 0.5:
                    data[i] = rng.getrandbits(8)
            data[1] = (data[1] & 0x0F) | (rng.getrandbits(4) << 4)  # the byte's high nibble: signal bits
            counter = data[1] & 0x0F
            step = rng.choice((1, 1, 1, 0, 2, 3, 4, 7))  # mostly the next counter: a frame the receiver takes
            protect(data, spec.data_id, (counter + step) % COUNTER_MODULUS)
            return self._frame(kind, base.arbitration_id, data, is_extended_id=ext)
        if kind == "wrong_data_id" and spec is not None and spec.data_id is not None and len(data) >= 2:
            other = rng.choice([s for s in self.protected if s.frame_id != spec.frame_id])
            assert other.data_id is not None
            protect(data, other.data_id, (data[1] & 0x0F) % COUNTER_MODULUS)
            return self._frame(kind, base.arbitration_id, data, is_extended_id=ext)
        if kind == "id_swap":
            other = rng.choice(self.specs)
            return self._frame(kind, other.frame_id, data, is_extended_id=other.is_extended_id)
        if kind == "length":
            n = self._random_length()
            data = (data + self._random_bytes(max(0, n - len(data))))[:n]
            return self._frame(kind, base.arbitration_id, data, is_extended_id=ext)
        if kind == "id_type":
            return self._frame(kind, base.arbitration_id, data, is_extended_id=not ext)
        if kind == "remote":
            return self._frame(kind, base.arbitration_id, b"", is_extended_id=ext, is_remote_frame=True)
        if kind == "error":
            return self._frame(kind, base.arbitration_id, data, is_extended_id=ext, is_error_frame=True)
        if kind == "fd":
            return self._frame(kind, base.arbitration_id, data, is_extended_id=ext, is_fd=True)
        # replay, and the mutations that did not apply to this base (an unprotected message, a short frame)
        return self._frame("replay", base.arbitration_id, data, is_extended_id=ext)
