"""Render ``docs/protocol.md`` from the DBC, so the document cannot drift from the wire."""

from __future__ import annotations

from hil.wire.busload import DEFAULT_DATA_BITRATE, format_comparison, frames_per_tick, load_table, total_load
from hil.wire.codec import FrameCodec

INTRO = """\
# Wire protocol

*Generated from `dbc/rudder_hil.dbc` by `hil dbc doc -o docs/protocol.md`; a test fails when
this file is out of date. Do not edit by hand: edit the DBC.*

One classic CAN bus at 1 Mbit/s (or a CAN FD bus, with `--fd` on both nodes: see the CAN FD
layout below) carries the 1 kHz control loop between two nodes:
**CTRL** (the controller, `hil controller`) and **ACT** (the actuator electronics of the
three EHA channels and the rudder RVDT: the real hardware, or `plant-emulator`).
All identifiers are standard (11-bit). All signals are little-endian (Intel); values are SI
(A, N, m, Pa, rad, rad/s) after the DBC's scale and offset.

## Why the frames are grouped by quantity

At 1 Mbit/s an 8-byte frame takes up to 135 bit times with worst-case stuffing, so a
1 kHz tick has room for at most three full frames and one short one inside the 50% load
budget. Per-channel frames would cost about 63% before the rudder sensor is even sent.
So every-tick data is packed by quantity: one frame for the three current commands, one
for the three forces, one for the three piston positions. Slower quantities (rudder
angle and rate, pressures, spool positions and status) run at 250 Hz and 100 Hz, phased so
that they do not pile onto the same tick. A channel whose electronics fall silent sends
the *SNA* raw value (the most negative) in its slot of the grouped frames.

## The CAN FD layout (`--fd` on both nodes)

The DBC holds a second frame layout for a CAN FD bus (1 Mbit/s arbitration, 2 Mbit/s data
phase with bit-rate switching). Its messages carry `VFrameFormat` = `StandardCAN_FD`
(cantools: `Message.is_fd`) and carry the signals of the classic messages they replace, with the
same names, ranges and scalings, except the piston positions: `FbForcePositionFd` carries them at
0.1 um (20 bits over +/- 50 mm, SNA -524288) where `FbPosition` has 1 um (17 bits), in the same
16 bytes (its last field ends at bit 124), so the FD layout's worst-case load is unchanged (a 20-byte
frame would take 152.5 us instead of 130, 24 bytes 172.5 us). One 1 um step is 400 N of attachment
force at the rig's 4e8 N/m, which a law that synchronises the measured positions feeds on
(docs/results.md section 1b); `hil sim --wire --fd` quantises as this layout does:

| CAN FD message | replaces (classic) | bytes | cycle |
|---|---|---|---|
| `CmdCurrentFd` 0x102 | `CmdCurrent` 0x100 | 8 | 1 ms |
| `FbForcePositionFd` 0x112 | `FbForce` 0x110 and `FbPosition` 0x111 | 16 | 1 ms |

A CAN FD message replaces every classic message whose application signals it carries, and
only those (`hil.wire.schedule.layout_messages`); every other message stays a classic frame
on the FD bus. Only quantities sampled on the same ticks share a frame: forces and positions
are every-tick samples, so they travel together; the rudder (250 Hz, phase 1), pressures
(250 Hz, phase 3) and spool status (100 Hz, phase 2) keep their own rates and phases, because
the sample schedule is what `hil sim` models (a lockstep run over either layout equals it, with
that layout's quantisation, to the bit). One frame for all feedback (32 bytes, every tick) would
send the slow quantities 4 to 10 times as often, change what the controller sees when, and cost about as much bus time
(212.5 us a tick against 130 + 0.25 x 115 + 0.25 x 125 + 0.1 x 135 = 203.5 us). `CmdMode` stays
classic and separate: it is sent at once on a change and every 10 ms, not every tick, and costs
0.85%. The heartbeats (100 ms) and the lockstep frames (`SimStep` / `SimAck`, not on a real rig)
carry no every-tick data. Frames per tick and load of both layouts: the bus-load table below.

E2E on the longer frames is the same Profile 1 scheme (next section): CRC in byte 0 over the
data ID's low byte, its high byte, then **every other byte of the frame, 1..n-1** (bytes 1..15
of the 16-byte `FbForcePositionFd`), alive counter in bits 0-3 of byte 1, with a data ID of its
own per message (`CmdCurrentFd` 0x0A11, `FbForcePositionFd` 0x0B11: a frame of one message
never passes the check of another). A node receives either layout's frames.

## End-to-end protection (AUTOSAR E2E Profile 1 style)

Every frame with an `E2EDataID` carries:

| byte / bits | content |
|---|---|
| byte 0 | CRC-8, polynomial 0x1D (the SAE J1850 polynomial, not reflected), **start value 0x00, no final \
XOR**, over the data ID's low byte, then its high byte, then bytes 1..n-1 |
| byte 1, bits 0-3 | alive counter 0..14, +1 per frame, wraps 14 -> 0 (15 is invalid) |

This is the CRC of AUTOSAR E2E Profile 1 (data ID mode `DATAID_BOTH`) as the `autosar-e2e`
package computes it, **not** plain CRC-8/SAE-J1850 (start 0xFF, final XOR 0xFF): Profile 1
chains the J1850 routine with start value 0xFF (a register start of 0x00) and XORs its result
with 0xFF again. Check values over the ASCII bytes `123456789`: 0x37 for the wire's CRC-8
(the catalogue's CRC-8/GSM-A parameters), 0x4B for plain SAE J1850. A C version:

```c
uint8_t p01_crc(const uint8_t *frame, size_t n, uint16_t data_id)
{
    uint8_t crc = 0x00;                                   /* start value 0x00 */
    const uint8_t head[2] = {(uint8_t)(data_id & 0xFF), (uint8_t)(data_id >> 8)};
    for (size_t i = 0; i < 2 + n - 1; i++) {              /* data ID low, high, then bytes 1..n-1 */
        crc ^= i < 2 ? head[i] : frame[i - 1];
        for (int b = 0; b < 8; b++)
            crc = (crc & 0x80) ? (uint8_t)((crc << 1) ^ 0x1D) : (uint8_t)(crc << 1);
    }
    return crc;                                           /* no final XOR: byte 0 of the frame */
}
```

`tests/c_client/driver.c` is a C client written from this page: it decodes and encodes the
frames with the C source `cantools generate_c_source --use-round dbc/rudder_hil.dbc` makes
(`--use-round`: quantise by rounding, as the rig does; cantools' default truncates) and checks
E2E with the CRC above; a host test compiles it and holds it to the Python codec.

The receiver classifies every frame: `ok`, `skipped` (counter jumped by 2..3: data used,
losses counted), `repeated` (same counter: rejected), `wrong_sequence` (jump > 3:
rejected, resynchronise), `bad_crc`, `bad_length`, `unknown_id`, `id_type_mismatch`
(standard vs extended), `not_data` (remote/error frames), `decode_error`. No frame can
raise out of a receive loop.

## Lockstep simulation frames

`SimStep` / `SimAck` exist only when the emulator runs in lockstep mode: the controller
sends its commands for tick k, then `SimStep(k)`; the emulator integrates one control
period, sends the feedback frames due at tick k+1, then `SimAck(k+1)`. They are not part of
the real-rig schedule and are not E2E-protected (the tick number is their sequence check).
"""


def _message_section(codec: FrameCodec, name: str) -> list[str]:
    spec = codec.spec(name)
    cantools_msg = codec.database.get_message_by_name(name)
    period = f"{spec.cycle_time_s * 1e3:g} ms" if spec.cycle_time_s else "event"
    lines = [
        f"### 0x{spec.frame_id:03X} {name}",
        "",
        f"{cantools_msg.comment or ''}".strip(),
        "",
        f"- sender: {', '.join(spec.senders)}; {'CAN FD, ' if spec.is_fd else ''}length {spec.length} bytes; "
        f"cycle {period}"
        + (f" (phase {spec.start_delay_s * 1e3:g} ms)" if spec.start_delay_s else "")
        + f"; send type {spec.send_type}",
        f"- E2E data ID: 0x{spec.data_id:04X}" if spec.data_id is not None else "- no E2E protection",
        "",
        "| signal | start bit | bits | signed | scale | offset | min | max | unit | SNA raw |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for signal in cantools_msg.signals:
        sna = next((str(raw) for raw, label in (signal.choices or {}).items() if str(label) == "SNA"), "")
        lines.append(
            f"| {signal.name} | {signal.start} | {signal.length} | {'yes' if signal.is_signed else 'no'} | "
            f"{signal.scale:g} | {signal.offset:g} | {signal.minimum:g} | {signal.maximum:g} | "
            f"{signal.unit or ''} | {sna} |"
        )
    lines.append("")
    return lines


def render(codec: FrameCodec | None = None) -> str:
    """The whole protocol document as markdown."""
    codec = codec or FrameCodec()
    rows = load_table(codec)
    fd_rows = load_table(codec, fd=True, data_bitrate=DEFAULT_DATA_BITRATE)
    lines = [INTRO, "## Bus load (worst case, 1 kHz schedule)", ""]
    lines.append(
        f"Classic layout, 1 Mbit/s: **{100 * total_load(rows):.2f}%** (design rule: at most 50%); CAN FD "
        f"layout, 1 Mbit/s arbitration, {DEFAULT_DATA_BITRATE // 1_000_000} Mbit/s data: "
        f"**{100 * total_load(fd_rows):.2f}%**. Per message its bytes, worst-case time on the wire [us] and "
        "load in each layout (`-`: not sent in that layout). Reproduce with `hil dbc load --markdown`."
    )
    lines += ["", format_comparison(rows, fd_rows, control_period_s=1e-3, markdown=True), ""]
    slow = {fd: total_load(load_table(codec, bitrate=500_000, fd=fd)) for fd in (False, True)}
    lines.append(
        f"The CAN FD layout sends {frames_per_tick(fd_rows, 1e-3):.2f} frames a tick instead of "
        f"{frames_per_tick(rows, 1e-3):.2f}, and fits a 500 kbit/s arbitration rate ({100 * slow[True]:.2f}%) "
        f"where the classic layout does not ({100 * slow[False]:.2f}%: `hil dbc load -b 500000`)."
    )
    lines.append("")
    lines += ["## Messages", ""]
    for spec in sorted(codec.specs.values(), key=lambda s: s.frame_id):
        lines += _message_section(codec, spec.name)
    return "\n".join(lines).rstrip() + "\n"
