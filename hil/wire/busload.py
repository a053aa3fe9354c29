"""Worst-case CAN bus load of the rig's schedule, computed from the DBC.

Frame lengths follow Linux ``include/linux/can/length.h`` (worst-case dynamic bit
stuffing): a classic frame with an 11-bit identifier and ``n`` data bytes takes
``stuff(19 + 8n + 16) + 9 + 3`` bits, where ``stuff(b) = b + (b - 1) // 4``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from hil.wire.codec import FrameCodec
from hil.wire.schedule import Schedule

DEFAULT_DATA_BITRATE = 2_000_000
"""CAN FD data-phase bitrate the rig's FD layout is budgeted at [bit/s] (1 Mbit/s arbitration)."""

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
    is_fd: bool = False
    """Sent as a CAN FD frame (``bits`` then counts both phases; ``time_per_frame_s`` each at its rate)."""


def load_table(
    codec: FrameCodec | None = None,
    *,
    bitrate: int = 1_000_000,
    control_period_s: float = 1e-3,
    fd: bool = False,
    data_bitrate: int | None = None,
    lockstep: bool = False,
) -> list[LoadRow]:
    """Worst-case load of every cyclic message of one frame layout at ``bitrate`` [bit/s].

    ``fd``: the CAN FD layout (:func:`hil.wire.schedule.layout_messages`), its FD messages with the data
    phase at ``data_bitrate`` (default :data:`DEFAULT_DATA_BITRATE`), its classic ones at ``bitrate``.
    With ``lockstep`` the lockstep-only simulation frames are added once per tick.
    """
    if bitrate <= 0:
        raise ValueError(f"bitrate must be > 0, got {bitrate}")
    if data_bitrate is not None and data_bitrate <= 0:
        raise ValueError(f"data bitrate must be > 0, got {data_bitrate}")
    codec = codec or FrameCodec()
    schedule = Schedule(codec, control_period_s, fd=fd)
    rows: list[LoadRow] = []
    periods = {e.name: e.period_ticks * control_period_s for e in schedule.entries}
    if lockstep:
        for spec in codec.specs.values():
            if spec.send_type == "LockstepOnly":
                periods[spec.name] = control_period_s
    for name, period in periods.items():
        spec = codec.spec(name)
        if spec.is_fd:
            nominal, data = fd_frame_bits(spec.length, extended=spec.is_extended_id)
            bits = nominal + data
            seconds = nominal / bitrate + data / (data_bitrate or DEFAULT_DATA_BITRATE)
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
                spec.is_fd,
            )
        )
    rows.sort(key=lambda r: r.frame_id)
    return rows


def total_load(rows: list[LoadRow]) -> float:
    """Sum of the rows' loads (fraction of bus time)."""
    return sum(r.load for r in rows)


def frames_per_tick(rows: list[LoadRow], control_period_s: float) -> float:
    """Mean number of frames on the bus per control period."""
    return sum(r.frames_per_s for r in rows) * control_period_s


def _table(head: tuple[str, ...], body: Sequence[tuple[str, ...]], *, markdown: bool, left: int) -> list[str]:
    if markdown:
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        return lines + ["| " + " | ".join(row) + " |" for row in body]
    widths = [max(len(row[i]) for row in [head, *body]) for i in range(len(head))]
    fmt = "  ".join(f"{{:<{w}}}" if i < left else f"{{:>{w}}}" for i, w in enumerate(widths))
    return [fmt.format(*row).rstrip() for row in [head, *body]]


def format_table(rows: list[LoadRow], *, bitrate: int, markdown: bool = False) -> str:
    """The load table of one layout as aligned text or markdown."""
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
    out = _table(head, [*body, total], markdown=markdown, left=3)
    if not markdown:
        out.append(f"(worst-case bit stuffing, {bitrate} bit/s)")
    return "\n".join(out)


def format_comparison(
    classic: list[LoadRow],
    fd: list[LoadRow],
    *,
    control_period_s: float,
    markdown: bool = False,
) -> str:
    """Both layouts side by side: per message its bytes, wire time and load in each (blank: not sent in
    that layout), then the frames per tick and the total load of each."""
    by_name = {r.name: r for r in classic} | {r.name: r for r in fd}
    classic_of = {r.name: r for r in classic}
    fd_of = {r.name: r for r in fd}
    head = (
        "message",
        "id",
        "sender",
        "period ms",
        "classic bytes",
        "classic us",
        "classic load %",
        "FD bytes",
        "FD us",
        "FD load %",
    )

    def cells(row: LoadRow | None) -> tuple[str, str, str]:
        if row is None:
            return ("-", "-", "-")
        kind = " FD" if row.is_fd else ""
        return (f"{row.length}{kind}", f"{row.time_per_frame_s * 1e6:.1f}", f"{100 * row.load:.3f}")

    body = [
        (
            r.name,
            f"0x{r.frame_id:03X}",
            r.sender,
            f"{r.period_s * 1e3:g}",
            *cells(classic_of.get(r.name)),
            *cells(fd_of.get(r.name)),
        )
        for r in sorted(by_name.values(), key=lambda r: r.frame_id)
    ]
    body.append(
        (
            "frames per tick",
            "",
            "",
            "",
            "",
            "",
            f"{frames_per_tick(classic, control_period_s):.2f}",
            "",
            "",
            f"{frames_per_tick(fd, control_period_s):.2f}",
        )
    )
    body.append(
        ("total load %", "", "", "", "", "", f"{100 * total_load(classic):.3f}", "", "", f"{100 * total_load(fd):.3f}")
    )
    return "\n".join(_table(head, body, markdown=markdown, left=3))
