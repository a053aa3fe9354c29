"""The controller as a CAN node: feedback frames in, law, current commands out, at a fixed rate.

One tick body (:meth:`ControllerNode.tick`) on the skeleton's pluggable clock
(:mod:`hil.rig.node`). Realtime runs on the wall clock; lockstep advances one tick per
``SimAck`` of the emulator, so a run is deterministic whatever the host's speed: the
controller sends its commands for tick k and ``SimStep(k)``; the emulator integrates one
period and answers with the feedback of tick k+1 and ``SimAck(k+1)``.

The node never dies on a frame: every frame goes through the codec's classifying
receive path; bad or late feedback is counted and handled by the health monitor.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import can
import numpy as np
from numba.core import types
from numba.extending import intrinsic
from numba.np.numpy_support import carray
from numpy.typing import NDArray

from hil import jit
from hil.control.kernels import SW_HEALTHY, law_step
from hil.control.laws import ControlLaw, LawInputs
from hil.params import N_CHANNELS, RigParameters
from hil.rig.clock import TickTiming, phased_deadline
from hil.rig.frames import (
    FB_ANGLE,
    FB_RATE,
    MODE_ACTIVE,
    MODE_DAMPING,
    NODE_DEGRADED,
    NODE_RUN,
    NODE_STOPPING,
    Feedback,
    RxPath,
    data_frame,
    drain,
    heartbeat_values,
    kernel_message,
    mode_values,
    receive_frames,
    rows_block,
)
from hil.rig.node import (
    LockstepLeader,
    LockstepTimeoutError,
    NodeClock,
    NodeSummary,
    RealtimeClock,
    RigNode,
    StartupTimeoutError,
)
from hil.runtime.health import (
    ChannelHealthMonitor,
    HealthEvent,
    HealthSettings,
    HealthState,
    ReferenceHealthMonitor,
    health_update,
)
from hil.wire.codec import FrameCodec, RxStatus
from hil.wire.kernels import OK, PACK_OK, FrameKernel, pack_frame
from hil.wire.loopback import LoopbackIO

if TYPE_CHECKING:
    from hil.telemetry.buffer import TickBuffer
    from hil.telemetry.events import EventQueue
    from hil.telemetry.schema import TelemetrySchema

Reference = Callable[[float], float]

__all__ = ["ControllerConfig", "ControllerNode", "ControllerSummary", "LockstepTimeoutError", "StartupTimeoutError"]


@dataclass(frozen=True)
class ControllerConfig:
    """How the controller node runs.

    Attributes
    ----------
    control_period_s : float
        Loop period [s].
    lockstep : bool
        Advance on the emulator's ``SimAck`` instead of the wall clock.
    duration_s : float, optional
        Stop after this much (simulated) time; None runs until stopped.
    startup_timeout_s : float
        How long to wait for the actuators' first feedback (realtime) or the emulator's
        reset acknowledgement (lockstep) [s].
    lockstep_timeout_s : float
        Longest wait for one ``SimAck`` [s] before the run stops with a clear error.
    stop_after_all_failed_s : float, optional
        End the run when every channel has been failed this long [s].
    scenario_id : int
        Sent in ``SimStep`` so both nodes can check they play the same scenario.
    spin_s : float
        Spin before each deadline [s] (0 in threads that share a process).
    feedback_phase_s : float, optional
        Realtime on its own clock: tick this long after the actuators' every-tick feedback arrives (the
        deadlines are phased on the first complete feedback's receive time), so a command follows its
        feedback by this phase plus the tick's compute (docs/architecture.md, "Timing"); None: deadlines
        from the start, unphased.
    health : HealthSettings
        Channel health thresholds.
    """

    control_period_s: float = 1e-3
    lockstep: bool = False
    duration_s: float | None = None
    startup_timeout_s: float = 10.0
    lockstep_timeout_s: float = 2.0
    stop_after_all_failed_s: float | None = 0.5
    scenario_id: int = 0
    spin_s: float = 200e-6
    feedback_phase_s: float | None = 150e-6
    max_rx_per_tick: int = 64
    health: HealthSettings = field(default_factory=HealthSettings)


#: Most frames read (and dropped) before tick 0; a bus that never runs dry is caught by the tick's budget.
STALE_FLUSH_LIMIT = 100_000


@jit.kernel
def controller_step(
    tick: int,
    sent_tick: int,
    theta_ref_rad: float,
    fb_scalars: Any,
    fb_samples: Any,
    fb_status: Any,
    health_ints: Any,
    health_floats: Any,
    law_samples: Any,
    law_switches: Any,
    law_state: Any,
    law_design: Any,
    law_tick_rows: Any,
    law_out_rows: Any,
    tx_int_layout: Any,
    tx_float_layout: Any,
    tx_state: Any,
    payload: Any,
) -> tuple[int, int, int]:
    """The controller's compute in one compiled call: :func:`~hil.runtime.health.health_update` (noting the
    command sent at ``sent_tick``, filling the law's samples and healthy mask), then
    :func:`~hil.control.kernels.law_step`, then :func:`~hil.wire.kernels.pack_frame` of the current command
    into ``payload``: the three kernels the composed tick calls one by one (:meth:`ControllerNode._compute`),
    on the same arrays. Returns (events written, active channels, pack code).
    """
    healthy = law_switches[SW_HEALTHY : SW_HEALTHY + N_CHANNELS]
    current = law_out_rows[0]  # the last tick's command until the law writes this tick's
    n_events = health_update(
        tick,
        sent_tick,
        fb_scalars,
        fb_samples,
        fb_status,
        health_ints,
        health_floats,
        law_samples,
        current,
        healthy,
    )
    n_active = law_step(
        theta_ref_rad,
        fb_scalars[FB_RATE],
        law_samples,
        law_switches,
        law_state,
        law_design,
        law_tick_rows,
        law_out_rows,
    )
    code = pack_frame(tx_int_layout, tx_float_layout, tx_state, current, payload)
    return n_events, n_active, code


StepArrays = tuple[Any, Any, Any, Any, Any, Any, Any, Any, Any, Any, Any, Any, Any, Any]
"""The 14 arrays of :func:`controller_step` between its scalars and its payload (``fb_scalars`` to ``tx_state``)."""


@jit.kernel
def controller_tick(
    tick: int,
    sent_tick: int,
    theta_ref_rad: float,
    n_frames: int,
    records: Any,
    rx_out: Any,
    rx_tables: tuple[Any, Any, Any, Any],
    step_arrays: StepArrays,
    payload: Any,
) -> tuple[int, int, int, int, int, float, float]:
    """The controller's whole compiled tick in one call: the tick's frames (``n_frames`` records, read by
    :meth:`~hil.rig.frames.RxPath.collect`; ``n_frames < 0``: none read here, the feedback kept as the lockstep
    clock stored it) classified, counted and stored by :func:`~hil.rig.frames.receive_frames` into the cleared
    feedback arrays, then :func:`controller_step`: what the composed tick does with
    :meth:`~hil.rig.frames.RxPath.drain_feedback` and :func:`controller_step`, on the same arrays.

    ``rx_tables`` is the receive path's ``rx_tables``; ``step_arrays`` the arrays :func:`controller_step` takes
    after its three scalars, up to ``payload`` (the feedback's ``scalars``, ``samples`` and ``status`` first).

    Returns (events written, active channels, pack code, frames not ``OK``, frames listed for
    :meth:`~hil.rig.frames.Feedback.accept`, rudder angle [rad], rudder rate [rad/s]).
    """
    fb_scalars, fb_samples, fb_status = step_arrays[0], step_arrays[1], step_arrays[2]
    not_ok = 0
    listed = 0
    if n_frames >= 0:
        fb_samples[:] = np.nan
        fb_scalars[:] = np.nan
        _, listed = receive_frames(records, n_frames, *rx_tables, rx_out, fb_samples, fb_status, fb_scalars)
        not_ok = n_frames - rx_out[OK]
    n_events, n_active, code = controller_step(tick, sent_tick, theta_ref_rad, *step_arrays, payload)
    return n_events, n_active, code, not_ok, listed, fb_scalars[FB_ANGLE], fb_scalars[FB_RATE]


TICK_ARRAYS: tuple[tuple[str, type[np.generic], int], ...] = (
    ("rx_ints", np.int64, 1),
    ("rx_int_layouts", np.int64, 2),
    ("rx_float_layouts", np.float64, 2),
    ("rx_values", np.float64, 1),
    ("fb_scalars", np.float64, 1),
    ("fb_samples", np.float64, 2),
    ("fb_status", np.bool_, 2),
    ("health_ints", np.int64, 1),
    ("health_floats", np.float64, 1),
    ("law_samples", np.float64, 2),
    ("law_switches", np.bool_, 1),
    ("law_state", np.float64, 1),
    ("law_design", np.float64, 1),
    ("law_tick_rows", np.float64, 2),
    ("law_out_rows", np.float64, 2),
    ("tx_int_layout", np.int64, 2),
    ("tx_float_layout", np.float64, 2),
    ("tx_state", np.int64, 1),
)
"""The arrays :func:`controller_tick` takes after ``rx_out``, in its order: name, dtype, dimensions (the entries
of an :func:`array_table`)."""


def _pointer_typing(typingctx: Any, address: Any, dtype: Any) -> Any:
    """A pointer to ``dtype`` items at ``address`` (int64), for :func:`numba.carray` (a numba intrinsic: the
    integer's bits as the pointer, nothing else)."""
    cpointer: Any = types.CPointer
    pointer = cpointer(dtype.dtype)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.inttoptr(args[0], context.get_value_type(pointer))

    return pointer(address, dtype), codegen


_pointer: Any = intrinsic(_pointer_typing)


@jit.kernel
def _vector(table: Any, k: int, dtype: Any) -> Any:
    """Entry ``k`` of ``table`` (:func:`array_table`) as a 1-d array of ``dtype``."""
    return carray(_pointer(table[3 * k], dtype), (table[3 * k + 1],))


@jit.kernel
def _matrix(table: Any, k: int, dtype: Any) -> Any:
    """Entry ``k`` of ``table`` (:func:`array_table`) as a C-contiguous 2-d array of ``dtype``."""
    return carray(_pointer(table[3 * k], dtype), (table[3 * k + 1], table[3 * k + 2]))


def array_table(arrays: tuple[np.ndarray, ...]) -> NDArray[np.int64]:
    """The address and shape of each of ``arrays`` (one :data:`TICK_ARRAYS` entry each), three int64 an array,
    for :func:`controller_tick_at`.

    The caller keeps ``arrays`` alive as long as it uses the table (the node holds them with it).

    Raises
    ------
    ValueError
        An array is not of its entry's dtype and dimensions, not C-contiguous or not writeable: it cannot be
        viewed by address.
    """
    if len(arrays) != len(TICK_ARRAYS):
        raise ValueError(f"{len(arrays)} arrays for the {len(TICK_ARRAYS)} of controller_tick")
    table = np.zeros(3 * len(arrays), dtype=np.int64)
    for k, (array, (name, dtype, ndim)) in enumerate(zip(arrays, TICK_ARRAYS, strict=True)):
        if array.dtype != dtype or array.ndim != ndim or not array.flags.c_contiguous or not array.flags.writeable:
            raise ValueError(
                f"{name}: {array.dtype} {array.shape} (C-contiguous {array.flags.c_contiguous}, writeable "
                f"{array.flags.writeable}); controller_tick views a writeable C-contiguous {np.dtype(dtype)} "
                f"array of {ndim} dimension(s)"
            )
        table[3 * k : 3 * k + 3] = (array.ctypes.data, array.shape[0], array.shape[1] if ndim == 2 else 1)
    return table


@jit.kernel
def controller_tick_at(
    tick: int, sent_tick: int, theta_ref_rad: float, n_frames: int, records: Any, rx_out: Any, table: Any, payload: Any
) -> tuple[int, int, int, int, int, float, float]:
    """:func:`controller_tick` over the arrays of ``table`` (:func:`array_table` of :data:`TICK_ARRAYS`),
    viewed in place by address.

    A compiled call's cost grows with the arrays it takes (each is checked, then wrapped and released: about
    600 instructions an array, measured with callgrind); this call takes three.
    """
    rx_tables = (
        _vector(table, 0, np.int64),
        _matrix(table, 1, np.int64),
        _matrix(table, 2, np.float64),
        _vector(table, 3, np.float64),
    )
    step_arrays = (
        _vector(table, 4, np.float64),
        _matrix(table, 5, np.float64),
        _matrix(table, 6, np.bool_),
        _vector(table, 7, np.int64),
        _vector(table, 8, np.float64),
        _matrix(table, 9, np.float64),
        _vector(table, 10, np.bool_),
        _vector(table, 11, np.float64),
        _vector(table, 12, np.float64),
        _matrix(table, 13, np.float64),
        _matrix(table, 14, np.float64),
        _matrix(table, 15, np.int64),
        _matrix(table, 16, np.float64),
        _vector(table, 17, np.int64),
    )
    return controller_tick(tick, sent_tick, theta_ref_rad, n_frames, records, rx_out, rx_tables, step_arrays, payload)


_SCHEDULED = ("CmdMode", "HeartbeatCtrl")
"""The controller's messages sent on the schedule's ticks (the current command goes every tick)."""

#: Health events the printed summary lists (all of them are in the summary JSON).
MAX_EVENTS_LISTED = 20


@dataclass
class ControllerSummary(NodeSummary):
    """End-of-run report."""

    health_events: list[HealthEvent] = field(default_factory=list)
    lockstep_retries: int = 0
    telemetry_dropped: int = 0
    stale_at_start: int = 0
    """Frames queued before the loop started (read and dropped: tick 0 must see fresh feedback)."""
    kinematic_checks_skipped: int = 0
    """Ticks whose position and force frames (or, with fewer than two channels to compare, angle frame) came
    from different periods (not judged for plausibility)."""
    load_checks_skipped: int = 0
    """Ticks whose force and pressure frames came from different periods (not judged for plausibility)."""
    angle_disagreements: int = 0
    """Ticks whose rudder angle disagreed with every channel alike (a frame of another sample, or the RVDT)."""

    def format(self) -> str:
        lines = [f"controller stopped after {self.ticks} ticks: {self.stop_reason}", self.timing.format()]
        rejected = {k: v for k, v in self.frames.items() if k not in ("ok", "skipped") and v}
        lines.append(
            f"  frames: ok {self.frames.get('ok', 0)}, skipped {self.frames.get('skipped', 0)}, "
            f"rejected {sum(rejected.values())} {rejected if rejected else ''}".rstrip()
        )
        # A stalled host makes channels flap OK <-> SUSPECT (feedback missing for a tick): count those,
        # list the rest, so a failure is never hidden behind them.
        listed = [
            e for e in self.health_events if e.new is HealthState.FAILED or HealthState.SUSPECT not in (e.old, e.new)
        ]
        flaps = len(self.health_events) - len(listed)
        lines.append(
            f"  health events: {len(self.health_events)}" + (f" ({flaps} OK/SUSPECT flaps not listed)" if flaps else "")
        )
        lines += [f"    {e.format()}" for e in listed[:MAX_EVENTS_LISTED]]
        if len(listed) > MAX_EVENTS_LISTED:
            lines.append(f"    ... {len(listed) - MAX_EVENTS_LISTED} more")
        if self.lockstep_retries:
            lines.append(f"  lockstep retries: {self.lockstep_retries}")
        if self.stale_at_start:
            lines.append(f"  stale frames read before tick 0 (queued during start-up): {self.stale_at_start}")
        if self.kinematic_checks_skipped:
            lines.append(
                f"  position/angle checks skipped (frames of different periods): "
                f"{self.kinematic_checks_skipped} of {self.ticks} ticks"
            )
        if self.load_checks_skipped:
            lines.append(
                f"  force/pressure checks skipped (frames of different periods): "
                f"{self.load_checks_skipped} of {self.ticks} ticks"
            )
        if self.angle_disagreements:
            lines.append(
                f"  rudder angle off every channel alike (a frame of another sample, or the RVDT): "
                f"{self.angle_disagreements} of {self.ticks} ticks"
            )
        if self.rx_budget_exhausted:
            lines.append(f"  ticks with more frames than the receive budget (flooded bus): {self.rx_budget_exhausted}")
        return "\n".join(lines)


class ControllerNode(RigNode[ControllerConfig, ControllerSummary]):
    """One controller on one bus.

    Parameters
    ----------
    bus : can.BusABC
        Opened by :func:`hil.wire.bus.open_bus`.
    law : ControlLaw
        From :func:`hil.control.registry.make_law`.
    params : RigParameters
        For the health monitor's plausibility checks.
    reference : callable
        ``theta_ref_rad = reference(t_s)``.
    config : ControllerConfig
    telemetry : TickBuffer, optional
        Per-tick rows (schema :func:`hil.telemetry.controller_schema`).
    events : EventQueue, optional
        Health events and mode changes.
    log : callable
        Where progress lines go (never called inside a tick).
    """

    name = "controller"

    def __init__(
        self,
        bus: can.BusABC,
        law: ControlLaw,
        params: RigParameters,
        reference: Reference,
        config: ControllerConfig | None = None,
        *,
        telemetry: TickBuffer | None = None,
        events: EventQueue | None = None,
        codec: FrameCodec | None = None,
        log: Callable[[str], None] = print,
    ) -> None:
        config = config or ControllerConfig()
        super().__init__(bus, config, ControllerSummary(), sender="CTRL", codec=codec, log=log)
        self._current_kernel = self.tx.kernel(self.tx.current_command)  # the tick's one every-period frame
        self.law = law
        self.params = params
        self.reference = reference
        self.monitor: ChannelHealthMonitor | ReferenceHealthMonitor = ChannelHealthMonitor(
            params, config.health, config.control_period_s
        )
        self.feedback = Feedback()
        # The law's own inputs, filled in place: its step then takes them as they are (no copy into its buffers).
        self.inputs: LawInputs = law.inputs
        self.monitor.share_healthy(self.inputs.healthy)
        self._law_samples = rows_block(
            self.inputs.force_N, self.inputs.position_m, self.inputs.pressure_Pa, self.inputs.spool_m
        )
        if not np.shares_memory(self._law_samples, self.inputs.force_N):
            raise ValueError(f"law {law.name!r}: its input samples are not rows of one (4, 3) buffer")
        self.telemetry = telemetry
        self.events = events
        self._modes = np.full(N_CHANNELS, MODE_ACTIVE, dtype=np.int64)
        self._modes_for = [True] * N_CHANNELS  # the healthy mask the modes were made for
        self._sent_tick = -1  # the tick of the last current command sent (-1: none yet)
        self._fused: tuple[Any, ...] | None = None  # controller_step's arrays (prepare)
        self._step_kernel: Callable[..., tuple[int, int, int]] = controller_step
        self._post_fused_events: Callable[[int, int], None] = lambda tick, n: None
        self._payload_length = 0
        # The whole compiled tick in one call (prepare): controller_tick's entry point for the node's argument
        # types, and its arrays after the records; None: the composed receive, then controller_step.
        self._tick_step: Callable[..., tuple[int, int, int, int, int, float, float]] | None = None
        self._tick_arrays: tuple[Any, ...] = ()
        self._tick_keep: tuple[Any, ...] = ()
        self._poll: Callable[[], can.Message | None] = self.io.poll
        self._rx_queue: deque[can.Message] | None = None
        self._law_outputs = law.outputs
        self._current_format: tuple[int, bool, bool] = (0, False, False)
        self._ok_counts = self.codec.counts
        self._due_flags = self.tx.due_flags(_SCHEDULED)
        self._events_seen = 0
        self._row: np.ndarray | None = None
        if telemetry is not None:
            self._bind_telemetry_row(telemetry.schema)
        self._all_failed_limit: int | None = None
        self._all_failed_for = 0
        self._feedback_seen_s = math.nan  # bus clock: the last force feedback before tick 0

    def use_fd(self, fd: bool = True) -> None:
        super().use_fd(fd)
        self._current_kernel = self.tx.kernel(self.tx.current_command)  # CmdCurrentFd in the FD layout
        self._due_flags = self.tx.due_flags(_SCHEDULED)

    # ------------------------------------------------------------------ control
    def readmit(self, channel: int) -> None:
        self.monitor.readmit(channel)

    def _compute(self, tick: int, t_s: float) -> can.Message | None:
        """Health, law and the current command's frame; returns the frame when it is packed here.

        Fused (the rig's own monitor, law and transmit kernel): one compiled call,
        :func:`controller_step`. Composed (any other monitor, law or transmit path, e.g. the readable
        references of ``tools/callgrind_tick.py``): the monitor's call (which also fills the law's samples
        and its healthy mask, shared with the monitor), then the law's; the frame is packed when it is sent.
        """
        fb, inp = self.feedback, self.inputs
        theta_ref = inp.theta_ref_rad = self.reference(t_s)
        scalars = fb.scalars.tolist()
        inp.rudder_angle_rad, inp.rudder_rate_rad_s = scalars[FB_ANGLE], scalars[FB_RATE]
        fused = self._fused
        if fused is None:
            # The last tick's command is noted in the same call (the law has not overwritten it yet).
            self.monitor.update_for_law(tick, fb, self._law_samples, self._sent_tick, self.law.outputs.current_A)
            self.law.step(inp)
            return None
        payload = bytearray(self._payload_length)
        n_events, self.law.outputs.n_active, code = self._step_kernel(
            tick, self._sent_tick, theta_ref, fb.scalars, fb.samples, fb.status, *fused, payload
        )
        if n_events:
            self._post_fused_events(tick, n_events)
        if code != PACK_OK:
            self._current_kernel.pack(self.law.outputs.current_A, payload)  # raises the codec's error for it
        return self._current_frame(payload)

    def _current_frame(self, payload: bytearray) -> can.Message:
        """The current command's frame around ``payload``, in the DBC's frame format (:func:`data_frame`)."""
        spec = self._current_kernel.spec
        return data_frame(spec.frame_id, spec.is_extended_id, spec.is_fd, payload)

    def _fuse(self) -> tuple[Any, ...] | None:
        """The arrays of :func:`controller_step` when the tick's parts are the compiled ones it fuses
        (else None: the composed tick)."""
        law, monitor, kernel = self.law, self.monitor, self._current_kernel
        if not (
            type(law) is ControlLaw
            and "step" not in vars(law)
            and type(monitor) is ChannelHealthMonitor
            and type(kernel) is FrameKernel
            and self.inputs is law.inputs
        ):
            return None
        self._payload_length = kernel.spec.length
        self._post_fused_events = monitor.post_events
        return (
            *monitor.kernel_state(),
            self._law_samples,
            *law.kernel_buffers,  # what ControlLaw.step's fast path hands law_step after the samples
            kernel.int_layout,
            kernel.float_layout,
            kernel.state,
        )

    def _one_call_tick(self) -> Callable[..., tuple[int, int, int, int, int, float, float]] | None:
        """:func:`controller_tick_at` for this node's arrays (:attr:`_tick_table`) when the tick is fused and reads
        through a plain :class:`~hil.rig.frames.RxPath` (else None: a receive path that watches each frame
        keeps its own).

        The entry point numba compiled (or loaded) for exactly these argument types: the arguments are of the
        same types every tick, so the dispatcher's per-argument type check is done once here. Under
        ``NUMBA_DISABLE_JIT``, :func:`controller_tick` on the arrays themselves.
        """
        rx = self.rx
        if self._fused is None or not isinstance(rx, RxPath) or rx._watched:
            return None
        rx.reserve(self.config.max_rx_per_tick)
        self._poll = self.io.poll  # the I/O of the run (a bus logger wraps it)
        # On the in-process bus the tick reads the queue itself (no poll call a frame).
        self._rx_queue = self.io.queue if type(self.io) is LoopbackIO else None
        self._law_outputs = self.law.outputs  # as bound now (the telemetry row's views)
        spec = self._current_kernel.spec
        self._current_format = (spec.frame_id, spec.is_extended_id, spec.is_fd)
        fb = self.feedback
        arrays = (*rx.rx_tables, fb.scalars, fb.samples, fb.status, *self._fused)
        kernel: Any = controller_tick_at
        if not hasattr(kernel, "compile"):  # NUMBA_DISABLE_JIT: no addresses, the arrays themselves
            self._tick_arrays = (rx.rx_tables, (fb.scalars, fb.samples, fb.status, *self._fused))
            plain: Callable[..., tuple[int, int, int, int, int, float, float]] = controller_tick
            return plain
        try:
            table = array_table(arrays)
        except ValueError:
            return None  # an array it cannot view in place (say, a law's strided buffer): the composed call
        self._tick_arrays = (table,)
        self._tick_keep = arrays  # the table's arrays live as long as the table
        import numba

        args = (0, 0, 0.0, 0, rx.records, rx.rx_out, table, bytearray(self._payload_length))
        typeof: Any = numba.typeof
        entry: Callable[..., tuple[int, int, int, int, int, float, float]] = kernel.compile(
            tuple(typeof(a) for a in args)
        )
        return entry

    def _send_commands(self, tick: int, current: can.Message | None) -> list[bool]:
        """The tick's commands (``current``: the current command's frame, if packed already); returns the
        healthy mask they were made for, as a list."""
        if current is None:
            current = kernel_message(self._current_kernel, self.law.outputs.current_A)
        try:  # RigNode._send, written out: it is the tick's every-period send
            self.io.send(current)
        except can.CanError as exc:
            self._send_failed(exc)
        self._sent_tick = tick  # noted by the monitor at the next tick (update_for_law)
        # Three channels: Python lists, not np.where + np.array_equal (2.3 us a tick, measured).
        healthy: list[bool] = self.inputs.healthy.tolist()
        flags = self._due_flags
        mode_due, heartbeat_due = flags[tick % len(flags)] if flags else self.tx.due_flags_of(tick, _SCHEDULED)
        if healthy != self._modes_for:  # the modes follow the mask: a new mask, new modes
            self._modes_for = healthy
            self._modes[:] = [MODE_ACTIVE if ok else MODE_DAMPING for ok in healthy]
            mode_due = True
        if mode_due:
            self._send(self.tx.message("CmdMode", mode_values(self._modes)))
        if heartbeat_due:
            state = NODE_RUN if all(healthy) else NODE_DEGRADED
            self._send(self.tx.message("HeartbeatCtrl", heartbeat_values("Ctrl", state, 0, self.codec)))
        return healthy

    def _post_events(self, tick: int, t_s: float) -> None:
        events = self.monitor.events
        if self._events_seen < len(events) and self._row is not None:
            np.copyto(self._health_view, self.monitor.states)  # states change only with an event
        while self._events_seen < len(events):
            event = events[self._events_seen]
            self._events_seen += 1
            if self.events is not None:
                from hil.telemetry.events import EventLevel

                level = EventLevel.ERROR if event.new is HealthState.FAILED else EventLevel.INFO
                self.events.post(tick, t_s, event.format(), level)

    # ------------------------------------------------------------------ telemetry
    def _bind_telemetry_row(self, schema: TelemetrySchema) -> None:
        """One row the tick works in: the feedback samples and the law's outputs are views of it.

        So handing a tick to telemetry is a few scalar stores and one copy into the shared ring,
        not a gather of ~100 values; norms and spreads are derived by the publisher
        (:class:`hil.telemetry.schema.ControllerDerivation`).
        """
        from hil.telemetry.schema import FEEDBACK_SERIES, FRAME_CAUSES, LAW_OUTPUT_SERIES, TICK_SERIES

        row = np.full(schema.n_fields, np.nan)
        samples = row[schema.contiguous(FEEDBACK_SERIES)].reshape(4, N_CHANNELS)
        self.feedback = Feedback(force_N=samples[0], position_m=samples[1], pressure_Pa=samples[2], spool_m=samples[3])
        law_rows = row[schema.input_slice("law_rows")]
        self.law.bind_output_buffers(
            law_rows.reshape(self.law.tick_rows.shape),
            row[schema.contiguous(LAW_OUTPUT_SERIES)].reshape(-1, N_CHANNELS),
        )
        row[schema.input_slice("state_scale")] = self.law.design.for_n(N_CHANNELS).model.state_scale
        self._row = row
        self._health_view = row[schema.contiguous([f"health_{n}" for n in range(1, N_CHANNELS + 1)])]
        self._health_view[:] = self.monitor.states
        self._tick_pack = schema.packer(TICK_SERIES, row)  # the tick's own values, one store
        if len(self.codec.counts) != len(FRAME_CAUSES) or any(
            st.value != cause for st, cause in zip(self.codec.counts, FRAME_CAUSES, strict=True)
        ):
            raise ValueError("the codec's counts are not in FRAME_CAUSES order: the telemetry row would mislabel them")

    def _push_telemetry(self, tick: int, t_s: float, lateness_s: float, compute_s: float, io_s: float) -> float:
        """Hand the tick to telemetry; returns when the push began (perf_counter s), so the caller
        can time the push without a histogram update inside the measured span."""
        row = self._row
        if row is None or self.telemetry is None:
            return math.nan
        self._tick_pack(
            self.inputs.theta_ref_rad,
            self.inputs.rudder_angle_rad,  # the feedback's, this tick
            lateness_s,
            compute_s,
            io_s,
            self.summary.timing.overruns,
            *self.codec.counts.values(),
        )
        t0 = time.perf_counter()
        self.telemetry.push(tick, t_s, row)
        return t0

    # ------------------------------------------------------------------ the run
    def make_clock(self) -> NodeClock:
        cfg = self.config
        if cfg.lockstep:
            return LockstepLeader(
                self, self.feedback, scenario_id=cfg.scenario_id, startup_timeout_s=cfg.startup_timeout_s
            )
        return RealtimeClock(
            cfg.control_period_s,
            spin_s=cfg.spin_s,
            start_up=self._wait_for_feedback,
            first_deadline=None if cfg.feedback_phase_s is None else self._phased_first_deadline,
        )

    def _phased_first_deadline(self) -> float | None:
        """Tick 0's deadline: ``feedback_phase_s`` after the last force feedback's arrival, on the actuators'
        period grid (None without one: now)."""
        received = self._feedback_seen_s
        phase = self.config.feedback_phase_s
        if received != received or phase is None:
            return None
        now = time.perf_counter()
        arrived = received - (time.time() - now)  # bus clock (wall) -> perf_counter
        return phased_deadline(arrived, phase, self.config.control_period_s, now)

    def prepare(self) -> None:
        """Tick 0 next: supervision starts, run length and the all-failed limit from the config; the
        tick fused when its parts are the compiled ones."""
        self.monitor.start(0)
        self._fused = self._fuse()
        self._tick_step = self._one_call_tick()
        self._total = self._ticks_total()
        self._skipped_past_end = 0
        # Lockstep plays a scenario to its end, as `hil sim` does (their results are compared); only a
        # realtime rig whose every channel has failed is lost.
        self._all_failed_limit = None if self.config.lockstep else self._all_failed_ticks()
        self._all_failed_for = 0

    def start_realtime(self) -> None:
        """Prepare the realtime tick (tick 0 next), for a runner that brings its own clock
        (:func:`hil.runtime.together.run_together`)."""
        self._reads_frames, self._hand_over = True, None
        self.prepare()

    def _all_failed_ticks(self) -> int | None:
        s = self.config.stop_after_all_failed_s
        return None if s is None else max(1, round(s / self.config.control_period_s))

    def _wait_for_feedback(self) -> None:
        """Realtime start: wait until every channel's every-tick feedback has arrived once."""
        deadline = time.monotonic() + self.config.startup_timeout_s
        seen = np.zeros(N_CHANNELS, dtype=bool)
        while not seen.all():
            msg = self.bus.recv(0.05)
            frame = None if msg is None else self.rx.take(msg)
            if msg is not None and frame is not None:
                self.feedback.accept(frame, msg.timestamp)
                seen |= np.isfinite(self.feedback.force_N) & np.isfinite(self.feedback.position_m)
            if time.monotonic() > deadline:
                missing = [i + 1 for i in range(N_CHANNELS) if not seen[i]]
                raise StartupTimeoutError(
                    f"no feedback from channel(s) {missing} within {self.config.startup_timeout_s:g} s: "
                    "is the plant emulator (or the actuator electronics) running on this bus?"
                )
            if self._stop:
                return
        # What queued up while this process started (seconds on a slow host, while the actuators kept
        # sending) is stale: read it all now, so tick 0 sees this period's feedback and not a backlog
        # that mixes old samples with new ones. Decoded, so the E2E counters stay in step.
        self.summary.stale_at_start = drain(self.io.poll, self.rx, self.feedback.accept, STALE_FLUSH_LIMIT)
        self._feedback_seen_s = self.feedback.force_time_s  # the actuators' send time, to phase on

    def tick(self, tt: TickTiming) -> bool:
        """The controller's one tick: feedback in, health, law, commands out, telemetry.

        Realtime, the tick reads its frames; lockstep, the clock has read them up to ``SimAck(k)``
        and takes the period over (``SimStep(k)``) once the commands are sent. Returns False when
        the run should end.
        """
        perf = time.perf_counter
        tick = tt.tick
        total = self._total
        if total is not None and tick >= total:
            return self._run_length_reached(tt)
        t_s = tick * self.config.control_period_s
        t0 = perf()
        step = self._tick_step
        if step is not None:  # one compiled call: the frames, health, law, the command frame
            rx, fb, inp, outputs = self.rx, self.feedback, self.inputs, self._law_outputs
            if self._reads_frames:
                fb.actuator_heartbeat = fb.sim_ack_tick = fb.sim_ack_values = None  # the rest: in the call
                budget = self.config.max_rx_per_tick
                n_frames = rx.collect(self._poll, budget, self._rx_queue)
                if n_frames == budget:
                    self.summary.rx_budget_exhausted += 1
            else:
                n_frames = -1  # the lockstep clock stored the tick's frames
            t1 = perf()
            theta_ref = inp.theta_ref_rad = self.reference(t_s)
            payload = bytearray(self._payload_length)
            n_events, outputs.n_active, code, not_ok, listed, inp.rudder_angle_rad, inp.rudder_rate_rad_s = step(
                tick, self._sent_tick, theta_ref, n_frames, rx.records, rx.rx_out, *self._tick_arrays, payload
            )
            if n_events:
                self._post_fused_events(tick, n_events)
            if code != PACK_OK:
                self._current_kernel.pack(outputs.current_A, payload)  # raises the codec's error for it
            current: can.Message | None = data_frame(*self._current_format, payload)
            t2 = perf()
            # The receive's Python share (I/O, as it was in the drain): counts before the sends (the heartbeat
            # carries them), then what only Python stores (channel modes, heartbeats, SimAck).
            if not_ok:
                rx.take_counts()
            elif n_frames > 0:
                self._ok_counts[RxStatus.OK] += n_frames
            if listed:
                rx.accept_listed(listed, fb.accept)
        else:
            if self._reads_frames:
                self.feedback.clear()
                # What a flood leaves over waits for the next tick; the health monitor sees any loss.
                budget = self.config.max_rx_per_tick
                if self.rx.drain_feedback(self.io.poll, self.feedback, budget) == budget:
                    self.summary.rx_budget_exhausted += 1
            t1 = perf()
            current = self._compute(tick, t_s)
            t2 = perf()
        healthy = self._send_commands(tick, current)
        hand_over = self._hand_over
        if hand_over is not None:
            hand_over(tick)
        t3 = perf()
        io_s = (t1 - t0) + (t3 - t2) + tt.waited_s
        if self._events_seen < len(self.monitor.events):
            self._post_events(tick, t_s)
        push_start = self._push_telemetry(tick, t_s, tt.lateness_s, t2 - t1, io_s)
        t4 = perf()
        s = self.summary
        s.timing.add_tick(tt.lateness_s, io_s, t2 - t1, t4 - t3, t4 - push_start)
        s.ticks = s.timing.ticks
        if True in healthy:
            self._all_failed_for = 0
            return True
        self._all_failed_for += 1
        limit = self._all_failed_limit
        if limit is not None and self._all_failed_for >= limit:
            s.stop_reason = f"every channel failed for {self.config.stop_after_all_failed_s:g} s (actuators lost?)"
            return False
        return True

    realtime_tick = tick
    """The tick, for a runner that brings its own realtime clock."""

    def finish(self) -> None:
        """Leave the actuators in damping, then complete the summary.

        Damping is commanded first, in its own send: a failed heartbeat must never leave the
        actuators active. Both failures are counted (``tx_error``).
        """
        self._send(self.tx.message("CmdMode", mode_values([MODE_DAMPING] * N_CHANNELS)))
        self._send(self.tx.message("HeartbeatCtrl", heartbeat_values("Ctrl", NODE_STOPPING, 0, self.codec)))
        super().finish()
        s = self.summary
        s.health_events = list(self.monitor.events)
        s.kinematic_checks_skipped = self.monitor.kinematic_checks_skipped
        s.angle_disagreements = self.monitor.angle_disagreements
        s.load_checks_skipped = self.monitor.load_checks_skipped
        if isinstance(self.clock, LockstepLeader):
            s.lockstep_retries = self.clock.retries


@jit.register_warm_up(__name__)
def _warm_up() -> None:
    """Compile (or load) :func:`controller_step` (the composed tick's) and :func:`controller_tick_at` (the one-call
    tick's) for the argument types a node passes, without running them on arrays that are not a node's (they
    index them by the layouts of their owners)."""
    import numba

    f64, i64 = np.float64, np.int64
    step_args = (
        np.zeros(6),
        np.zeros((4, N_CHANNELS)),
        np.zeros((3, N_CHANNELS), dtype=bool),
        np.zeros(4, dtype=i64),
        np.zeros(4, dtype=f64),
        np.zeros((4, N_CHANNELS)),
        np.zeros(4, dtype=bool),
        np.zeros(4),
        np.zeros(4),
        np.zeros((2, 2)),
        np.zeros((2, 2)),
        np.zeros((1, 7), dtype=i64),
        np.zeros((1, 6)),
        np.zeros(8, dtype=i64),
        bytearray(8),
    )
    typeof: Any = numba.typeof
    step: Any = controller_step  # numba dispatchers: compile() types without a call
    if not hasattr(step, "compile"):  # NUMBA_DISABLE_JIT (debugging): plain Python, nothing to compile
        return
    step.compile(tuple(typeof(a) for a in (0, 0, 0.0, *step_args)))
    # controller_tick itself is compiled into controller_tick_at (a node calls it alone only without numba).
    by_address: Any = controller_tick_at
    table = np.zeros(3 * len(TICK_ARRAYS), dtype=i64)
    records, rx_out = np.zeros(96, dtype=np.uint8), np.zeros(12, dtype=i64)
    by_address.compile(tuple(typeof(a) for a in (0, 0, 0.0, 0, records, rx_out, table, bytearray(8))))
