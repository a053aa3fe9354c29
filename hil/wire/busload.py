"""Worst-case CAN bus load of the rig's schedule, computed from the DBC.

Frame lengths follow Linux ``include/linux/can/length.h`` (worst-case dynamic bit
stuffing): a classic frame with an 11-bit identifier and ``n`` data bytes takes
``stuff(19 + 8n + 16) + 9 + 3`` bits, where ``stuff(b) = b + (b - 1) // 4``.
"""

from __future__ import annotations

from dataclasses import dataclass

from hil.wire.codec import FrameCodec
from hil.wire.schedule import Schedule

CLASSIC_HEADER_SFF_BITS = 19  # SOF, 11-bit ID, RTR, IDE, r0, DLC
CLASSIC_HEADER_EFF_BITS = 39
FD_HEADER_SFF_BITS = 22  # SOF, ID, RRS, IDE, FDF, res, BRS, ESI, DLC
FD_HEADER_EFF_BITS = 41
CLASSIC_CRC_FIELD_BITS = 16  # CRC-15 + delimiter
FD_CRC17_FIELD_BITS = 28  # stuff count 4 + CRC-17 + delimiter + 6 fixed stuff bits
FD_CRC21_FIELD_BITS = 33  # stuff count 4 + CRC-21 + delimiter + 7 fixed stuff bits
FOOTER_BITS = 9  # ACK slot, ACK delimiter, EOF
INTERMISSION_BITS = 3
FD_ARBITRATION_SFF_BITS = 17  # SOF..BRS: sent at the nominal (arbitration) bitrate
FD_ARBITRATION_EFF_BITS = 36

FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def stuffed(bits: int) -> int:
    """Worst-case number of bits after dynamic bit stuffing of ``bits`` bits."""
    return bits + (bits - 1) // 4


def fd_padded_length(n_bytes: int) -> int:
    """Smallest CAN FD payload length (DLC step) holding ``n_bytes``."""
    for length in FD_LENGTHS:
        if length >= n_bytes:
            return length
    raise ValueError(f"CAN FD frames carry at most 64 bytes, got {n_bytes}")


def classic_frame_bits(n_bytes: int, *, extended: bool = False) -> int:
    """Worst-case length on the wire of a classic CAN data frame [bits]."""
    if not 0 <= n_bytes <= 8:
        raise ValueError(f"classic CAN frames carry 0..8 bytes, got {n_bytes}")
    header = CLASSIC_HEADER_EFF_BITS if extended else CLASSIC_HEADER_SFF_BITS
    return stuffed(header + 8 * n_bytes + CLASSIC_CRC_FIELD_BITS) + FOOTER_BITS + INTERMISSION_BITS


def fd_frame_bits(n_bytes: int, *, extended: bool = False) -> tuple[int, int]:
    """Worst-case CAN FD frame length split into (nominal-rate bits, data-rate bits).

    The data phase (from ESI to the CRC delimiter) runs at the data bitrate when bit-rate
    switching is on; the CRC field has fixed stuff bits only.
    """
    n = fd_padded_length(n_bytes)
    header = FD_HEADER_EFF_BITS if extended else FD_HEADER_SFF_BITS
    crc = FD_CRC17_FIELD_BITS if n <= 16 else FD_CRC21_FIELD_BITS
    total = stuffed(header + 8 * n) + crc + FOOTER_BITS + INTERMISSION_BITS
    arbitration = stuffed(FD_ARBITRATION_EFF_BITS if extended else FD_ARBITRATION_SFF_BITS)
    nominal = arbitration + FOOTER_BITS + INTERMISSION_BITS
    return nominal, total - nominal


@dataclass(frozen=True, slots=True)
class LoadRow:
    """Bus load of one cyclic message."""

    name: str
    frame_id: int
    sender: str
    length: int
    period_s: float
    frames_per_s: float
    bits: int
    time_per_frame_s: float
    load: float
    """Fraction of the bus time (0..1)."""


def load_table(
    codec: FrameCodec | None = None,
    *,
    bitrate: int = 1_000_000,
    control_period_s: float = 1e-3,
    fd: bool = False,
    data_bitrate: int | None = None,
    lockstep: bool = False,
) -> list[LoadRow]:
    """Worst-case load of every cyclic message at ``bitrate`` [bit/s].

    With ``lockstep`` the lockstep-only simulation frames are added once per tick.
    """
    if bitrate <= 0:
        raise ValueError(f"bitrate must be > 0, got {bitrate}")
    codec = codec or FrameCodec()
    schedule = Schedule(codec, control_period_s)
    rows: list[LoadRow] = []
    periods = {e.name: e.period_ticks * control_period_s for e in schedule.entries}
    if lockstep:
        for spec in codec.specs.values():
            if spec.send_type == "LockstepOnly":
                periods[spec.name] = control_period_s
    for name, period in periods.items():
        spec = codec.spec(name)
        if fd:
            nominal, data = fd_frame_bits(spec.length, extended=spec.is_extended_id)
            bits = nominal + data
            seconds = nominal / bitrate + data / (data_bitrate or bitrate)
        else:
            bits = classic_frame_bits(spec.length, extended=spec.is_extended_id)
            seconds = bits / bitrate
        rate = 1.0 / period
        rows.append(
            LoadRow(
                name,
                spec.frame_id,
                spec.senders[0] if spec.senders else "",
                spec.length,
                period,
                rate,
                bits,
                seconds,
                seconds * rate,
            )
        )
    rows.sort(key=lambda r: r.frame_id)
    return rows


def total_load(rows: list[LoadRow]) -> float:
    """Sum of the rows' loads (fraction of bus time)."""
    return sum(r.load for r in rows)


def format_table(rows: list[LoadRow], *, bitrate: int, markdown: bool = False) -> str:
    """The load table as aligned text or markdown."""
    head = ("message", "id", "sender", "bytes", "period ms", "frames/s", "bits", "load %")
    body = [
        (
            r.name,
            f"0x{r.frame_id:03X}",
            r.sender,
            str(r.length),
            f"{r.period_s * 1e3:g}",
            f"{r.frames_per_s:.0f}",
            str(r.bits),
            f"{100 * r.load:.3f}",
        )
        for r in rows
    ]
    total = ("total", "", "", "", "", f"{sum(r.frames_per_s for r in rows):.0f}", "", f"{100 * total_load(rows):.3f}")
    if markdown:
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        lines += ["| " + " | ".join(row) + " |" for row in [*body, total]]
        return "\n".join(lines)
    widths = [max(len(row[i]) for row in [head, *body, total]) for i in range(len(head))]
    fmt = "  ".join(f"{{:<{w}}}" if i < 3 else f"{{:>{w}}}" for i, w in enumerate(widths))
    out = [fmt.format(*head)] + [fmt.format(*row) for row in body] + [fmt.format(*total)]
    out.append(f"(worst-case bit stuffing, {bitrate} bit/s)")
    return "\n".join(out)
