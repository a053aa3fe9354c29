"""One peer of the vcan smoke test, run as its own OS process.

``python socketcan_peer.py echo CHANNEL N``  echo N request frames back, then print a JSON summary.
``python socketcan_peer.py send CHANNEL N``  open the bus, print a ready line, wait for a line on stdin
                                             (the echo peer is bound by then), send N counter frames one
                                             at a time, wait for each echo, then print a JSON summary.

Both peers print ``{"ready": true, "pid": ...}`` once their socket is bound, so the
test can start them together (Python starts slowly in the software-emulated VM) and
release the sender only when the echo side can no longer miss a frame.

Frames (classic CAN, standard IDs): bytes 0-3 the counter (big-endian), bytes 4-7 the
sender's PID, so the echo side can show the frames came from another process.
"""

from __future__ import annotations

import json
import os
import sys
import time

import can

REQUEST_ID = 0x321
ECHO_ID = 0x322
#: Longest wait for one frame once the exchange runs [s]; generous: the VM is slow.
FRAME_TIMEOUT_S = 10.0
#: Longest wait for the first frame or the go line [s]: covers the other peer's start-up.
START_TIMEOUT_S = 180.0


def _bus(channel: str, can_id: int) -> can.BusABC:
    return can.Bus(
        interface="socketcan",
        channel=channel,
        can_filters=[{"can_id": can_id, "can_mask": 0x7FF, "extended": False}],
    )


def echo(channel: str, count: int) -> dict[str, object]:
    received: list[int] = []
    sender_pids: set[int] = set()
    with _bus(channel, REQUEST_ID) as bus:
        print(json.dumps({"ready": True, "pid": os.getpid()}), flush=True)
        while len(received) < count:
            message = bus.recv(timeout=FRAME_TIMEOUT_S if received else START_TIMEOUT_S)
            if message is None:
                break
            received.append(int.from_bytes(message.data[:4], "big"))
            sender_pids.add(int.from_bytes(message.data[4:8], "big"))
            bus.send(can.Message(arbitration_id=ECHO_ID, data=message.data, is_extended_id=False))
    return {"pid": os.getpid(), "received": received, "sender_pids": sorted(sender_pids)}


def send(channel: str, count: int) -> dict[str, object]:
    echoed: list[int] = []
    round_trips_s: list[float] = []
    pid_bytes = os.getpid().to_bytes(4, "big")
    with _bus(channel, ECHO_ID) as bus:
        print(json.dumps({"ready": True, "pid": os.getpid()}), flush=True)
        if not sys.stdin.readline():
            return {"pid": os.getpid(), "echoed": [], "round_trips_s": [], "error": "no go line on stdin"}
        for counter in range(count):
            started = time.perf_counter()
            bus.send(
                can.Message(
                    arbitration_id=REQUEST_ID, data=counter.to_bytes(4, "big") + pid_bytes, is_extended_id=False
                )
            )
            reply = bus.recv(timeout=FRAME_TIMEOUT_S)
            if reply is None:
                break
            round_trips_s.append(time.perf_counter() - started)
            echoed.append(int.from_bytes(reply.data[:4], "big"))
    return {"pid": os.getpid(), "echoed": echoed, "round_trips_s": round_trips_s}


def main(argv: list[str]) -> int:
    mode, channel, count = argv[0], argv[1], int(argv[2])
    summary = echo(channel, count) if mode == "echo" else send(channel, count)
    print(json.dumps(summary), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
