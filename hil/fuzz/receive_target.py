"""Coverage-guided fuzzing of the receive path with atheris (libFuzzer for Python).

Run as ``python -m hil.fuzz.receive_target [libFuzzer flags]`` (``hil fuzz --atheris`` starts
it and reads its output; libFuzzer ends the process itself). Each input is read with a
``FuzzedDataProvider`` as one frame (identifier, flags, length 0..64, bytes; a flag asks
for the E2E CRC to be made right for the identifier's data ID, so inputs reach the counter
and value paths past the CRC) and goes through:

1. the node's receive path, :class:`~hil.rig.frames.RxPath` over the kernels
   (:mod:`hil.wire.kernels`), counted by status;
2. the reference classification, :meth:`~hil.wire.codec.FrameCodec.decode` (cantools), with
   its own counter state: the two must agree on every frame's status and, for an
   accepted frame, on its values (a differential fuzz of kernel against reference);
3. for an accepted frame, the nodes' consumers: the controller's
   :class:`~hil.rig.frames.Feedback` and the emulator's :class:`~hil.rig.frames.Commands`.

Any exception, or a disagreement (``AssertionError``), is a crash: libFuzzer prints it and
exits non-zero. Modules of ``hil`` are instrumented for coverage as they are imported; set
``NUMBA_DISABLE_JIT=1`` (``hil fuzz --atheris`` does) so the kernels run as Python and their
branches count too. Each status reached for the first time is printed as
``status reached: <status> at input <n>``.
"""

from __future__ import annotations

import importlib
import sys
from typing import Any

atheris: Any = importlib.import_module("atheris")  # no type stubs: used through Any

with atheris.instrument_imports(include=["hil"]):
    import can
    import numpy as np

    from hil.fuzz.frames import FuzzFrame
    from hil.fuzz.rig import STATUS_NAMES, TallyingRxPath
    from hil.rig.frames import Commands, Feedback
    from hil.wire.codec import FrameCodec
    from hil.wire.e2e import COUNTER_MODULUS, protect

_codec = FrameCodec()
_rx = TallyingRxPath(FrameCodec())
_reference = FrameCodec()
_feedback = Feedback()
_commands = Commands()
_ids = tuple(spec.frame_id for spec in _codec.specs.values())
_specs = {spec.frame_id: spec for spec in _codec.specs.values()}
_reached: set[str] = set()
_inputs = 0


def frame_of(data: bytes) -> can.Message:
    """The frame an input describes (see the module docstring)."""
    fdp = atheris.FuzzedDataProvider(data)
    choice = fdp.ConsumeIntInRange(0, len(_ids))
    flags = fdp.ConsumeIntInRange(0, 255)
    extended = bool(flags & 1)
    if choice == len(_ids):
        arbitration_id = fdp.ConsumeIntInRange(0, (1 << 29) - 1 if extended else (1 << 11) - 1)
    else:
        arbitration_id = _ids[choice]
    length = fdp.ConsumeIntInRange(0, 64)
    payload = bytearray(fdp.ConsumeBytes(length).ljust(length, b"\0"))
    spec = _specs.get(arbitration_id)
    if flags & 16 and spec is not None and spec.data_id is not None and len(payload) >= 2:
        protect(payload, spec.data_id, (payload[1] & 0x0F) % COUNTER_MODULUS)
    fd = bool(flags & 8) or length > 8
    return FuzzFrame(
        "random",
        arbitration_id=arbitration_id,
        data=bytes(payload),
        dlc=length,
        is_extended_id=extended,
        is_remote_frame=bool(flags & 2),
        is_error_frame=bool(flags & 4),
        is_fd=fd,
        timestamp=float(_inputs) * 1e-3,
    )


def test_one_input(data: bytes) -> None:
    """One input: one frame through the receive path, the reference and the consumers."""
    global _inputs
    _inputs += 1
    msg = frame_of(data)
    before = list(_rx.tally["random"])
    frame = _rx.take(msg)
    after = _rx.tally["random"]
    code = next(i for i in range(len(after)) if after[i] != before[i])
    status = STATUS_NAMES[code]
    ref = _reference.decode_message(msg)
    assert ref.status.value == status, f"kernel {status} != reference {ref.status.value} for {msg}"
    if frame is not None:
        name, values, names = frame
        assert ref.values is not None and ref.name == name
        expected = np.array([ref.values[n] for n in names])
        assert np.array_equal(values, expected, equal_nan=True), f"{name}: {values} != {expected}"
        _feedback.accept(frame, msg.timestamp)  # each consumer ignores the frames that are not its own
        _commands.accept(frame, msg.timestamp)
        _commands.take_fresh()
    if status not in _reached:
        _reached.add(status)
        print(f"status reached: {status} at input {_inputs}", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> None:
    """Start libFuzzer on :func:`test_one_input` (flags as libFuzzer's, e.g. ``-runs=N -seed=S``). Does not return."""
    args = [sys.argv[0], *(sys.argv[1:] if argv is None else argv)]
    atheris.Setup(args, test_one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
