"""The plant emulator as a CAN node: it plays the actuator electronics of the three EHAs.

At the deadline of tick k it takes the valid command frames received in period k-1 (checked,
E2E, through the codec), integrates that period with each current command applied from the
plant substep after its receive time (as a servo amplifier applies a command when the frame
arrives), writes the period's truth row, supervises period k (fail-safe, modes), samples the
sensors at t_k and sends the feedback frames the DBC schedules for that tick. So the command
computed from the feedback of t_k acts on the plant a few hundred microseconds after t_k (the
*command latency*, measured per command and reported), not one whole period later. One tick
body (:meth:`EmulatorNode.tick`) on the skeleton's pluggable clock (:mod:`hil.rig.node`):

* **realtime**: its own fixed-rate clock, holding the last valid command, like hardware.
  Real actuator electronics never stall, an emulator on a loaded host does: the ticks an
  overrun skipped are *replayed* (as many as half the stall's time allows), each closing its
  period with the commands whose receive times fall in it, its fail-safe supervision and its
  truth row, but without sensor frames (they would arrive late). So a stall of the emulator
  costs the controller feedback, as a bus drop-out would, and never feeds the plant a command
  held far longer than it was valid;
* **lockstep**: one period per ``SimStep(k)`` from the controller, answered by the
  feedback of tick k+1 and ``SimAck(k+1)``; the command latency is a fixed number of
  substeps (``command_latency_substeps``, the semantics of ``hil sim``: docs/model.md), so a
  lockstep run is deterministic and equals ``hil sim`` bit for bit. A step that does not come
  within the timeout is reported (log line and heartbeat fault code), never a silent hang.

Fail-safe: when no valid current command has arrived for ``failsafe_ticks`` periods
(default 3) every channel goes to damping (valve centred, bypass open) for the next period
and says so in ``FbForce.FailSafeN`` and ``FbSpoolStatus.CmdTimeoutN``; it leaves fail-safe
only on valid commands again, at the next period boundary. Modes also change at period boundaries.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import can
import numpy as np

from hil import jit
from hil.arrays import FloatArray
from hil.params import N_CHANNELS
from hil.rig.clock import LatencyHistogram, TickTiming
from hil.rig.frames import (
    CURRENT_COMMANDS,
    FEEDBACK_ORDER,
    MODE_ACTIVE,
    MODE_DAMPING,
    MODE_OFF,
    NODE_DEGRADED,
    NODE_RUN,
    Commands,
    RxPath,
    data_frame,
    heartbeat_values,
    kernel_message,
)
from hil.rig.node import LockstepFollower, NodeClock, NodeSummary, RealtimeClock, RigNode
from hil.wire.codec import FrameCodec
from hil.wire.kernels import (
    OK,
    PACK_OK,
    RX_STATUSES,
    S_LENGTH,
    SKIPPED,
    STATE_SIZE,
    FrameKernel,
    pack_frame,
    unpack_frame,
)
from plant_emulator.kernels import (
    CTX_FAIL_SAFE,
    CTX_LEVER,
    CTX_MODE,
    CTX_ROW_STATE,
    CTX_SILENT,
    CTX_SIZE,
    CTX_STIFFNESS,
    CTX_SUPPLY_LOW_PA,
    FB_FORCE,
    FB_FORCE_POSITION_FD,
    FB_POSITION,
    FB_PRESSURE,
    FB_RUDDER,
    FB_SPOOL_STATUS,
    OUT_FEEDBACK,
    OUT_FORCE,
    OUT_SIZE,
    OUT_STATE,
    WORK_CTX,
    WORK_OUT,
    WORK_ROW,
    WORK_SCRATCH,
)
from plant_emulator.model import N_STATES, ChannelMode, Plant
from plant_emulator.sensors import SensorModel, true_values
from plant_emulator.truth import TruthWriter

if TYPE_CHECKING:
    from hil.telemetry.buffer import TickBuffer
    from hil.telemetry.events import EventQueue
    from hil.telemetry.schema import TelemetrySchema

FAULT_NONE, FAULT_LOCKSTEP_TIMEOUT, FAULT_COMMAND_TIMEOUT = 0, 1, 2
"""Heartbeat fault codes of the emulator."""

_MODE_OF_RAW = {MODE_ACTIVE: ChannelMode.ACTIVE, MODE_DAMPING: ChannelMode.DAMPING, MODE_OFF: ChannelMode.OFF}
_RAW_OF_MODE = {v: k for k, v in _MODE_OF_RAW.items()}
_ALL_DAMPING = [MODE_DAMPING] * N_CHANNELS


_FEEDBACK_AT = {
    "FbForce": FB_FORCE,
    "FbPosition": FB_POSITION,
    "FbRudder": FB_RUDDER,
    "FbPressure": FB_PRESSURE,
    "FbSpoolStatus": FB_SPOOL_STATUS,
    "FbForcePositionFd": FB_FORCE_POSITION_FD,
}
"""Where each feedback frame's values start in the sample's feedback block (``plant_emulator.kernels.FB_*``)."""

# One feedback message's entries in the transmit directory (the first rows of tx_ints, TX_ROW a message).
TX_LAYOUT, TX_N, TX_FLOATS, TX_STATE, TX_VALUES, TX_PAYLOAD = range(6)
"""Offsets of its int layout (7 a value) and kernel state in ``tx_ints``, its number of values, the offset of its
float layout (6 a value) in ``tx_floats``, of its values in the sample's feedback block and of its payload."""
TX_ROW = 6


@jit.kernel
def pack_feedback(tx_ints: Any, tx_floats: Any, feedback: Any, due: Any, payload: Any) -> int:
    """:func:`~hil.wire.kernels.pack_frame` of each message of ``due`` (indices into the directory of ``tx_ints``,
    layout ``TX_*``), in that order, from its values in ``feedback`` into its bytes of ``payload``: the frames of a
    tick in one compiled call instead of one per frame (each call's dispatch costs about 1 us here).

    Returns
    -------
    int
        :data:`~hil.wire.kernels.PACK_OK`, or the position in ``due`` of the first message refused (a value
        it cannot encode): that message and those after it are not packed, their counters unchanged.
    """
    for k in range(due.shape[0]):
        row = due[k] * TX_ROW
        n = tx_ints[row + TX_N]
        layout, floats, state = tx_ints[row + TX_LAYOUT], tx_ints[row + TX_FLOATS], tx_ints[row + TX_STATE]
        values, start = tx_ints[row + TX_VALUES], tx_ints[row + TX_PAYLOAD]
        code = pack_frame(
            tx_ints[layout : layout + 7 * n].reshape(n, 7),
            tx_floats[floats : floats + 6 * n].reshape(n, 6),
            tx_ints[state : state + STATE_SIZE],
            feedback[values : values + n],
            payload[start : start + tx_ints[state + S_LENGTH]],
        )
        if code != PACK_OK:
            return k
    return PACK_OK


_TxFrame = tuple[int, int, int, bool, bool, FrameKernel, FloatArray]
"""One feedback frame of a tick, for :meth:`EmulatorNode._send_feedback`: its payload's offset in the node's
payload buffer and its length [bytes], identifier, extended and CAN FD flags, and its kernel and values (for the
codec's error when a value is refused)."""
_TxTick = tuple[np.ndarray, tuple[_TxFrame, ...], bool]
"""One tick of the schedule's cycle: the directory indices of its feedback frames (:func:`pack_feedback`'s
``due``), the frames, and whether the heartbeat is due."""


def _restack_feedback(
    feedback_tx: dict[str, tuple[FrameKernel, FloatArray]],
) -> tuple[np.ndarray, FloatArray, bytearray]:
    """The feedback kernels' layouts and states moved into one int and one float array (layout ``TX_*``, a
    directory row per message in ``feedback_tx``'s order, then the arrays), and a payload buffer for all of them.

    Each kernel's ``int_layout``, ``float_layout`` and ``state`` then view the new arrays (the same values), so
    its counter advances whichever path packs it. The values' offsets are the sample's (:data:`_FEEDBACK_AT`).
    """
    kernels = [kernel for kernel, _ in feedback_tx.values()]
    n_values = [len(kernel.names) for kernel in kernels]
    tx_ints = np.zeros(TX_ROW * len(kernels) + sum(7 * n + STATE_SIZE for n in n_values), dtype=np.int64)
    tx_floats = np.zeros(sum(6 * n for n in n_values))
    at_int, at_float, at_payload = TX_ROW * len(kernels), 0, 0
    for index, (name, kernel, n) in enumerate(zip(feedback_tx, kernels, n_values, strict=True)):
        row = tx_ints[index * TX_ROW : (index + 1) * TX_ROW]
        row[TX_N], row[TX_VALUES], row[TX_PAYLOAD] = n, _FEEDBACK_AT[name], at_payload
        row[TX_LAYOUT], row[TX_STATE] = at_int, at_int + 7 * n
        row[TX_FLOATS] = at_float
        tx_ints[at_int : at_int + 7 * n] = kernel.int_layout.reshape(-1)
        tx_ints[at_int + 7 * n : at_int + 7 * n + STATE_SIZE] = kernel.state
        tx_floats[at_float : at_float + 6 * n] = kernel.float_layout.reshape(-1)
        kernel.int_layout = tx_ints[at_int : at_int + 7 * n].reshape(n, 7)
        kernel.state = tx_ints[at_int + 7 * n : at_int + 7 * n + STATE_SIZE]
        kernel.float_layout = tx_floats[at_float : at_float + 6 * n].reshape(n, 6)
        at_int += 7 * n + STATE_SIZE
        at_float += 6 * n
        at_payload += kernel.spec.length
    return tx_ints, tx_floats, bytearray(at_payload)


@dataclass(frozen=True)
class EmulatorConfig:
    """How the emulator node runs.

    Attributes
    ----------
    control_period_s : float
        Period of the actuator electronics [s].
    lockstep : bool
        Advance on ``SimStep`` frames instead of the wall clock.
    duration_s : float, optional
        Stop after this much simulated time.
    failsafe_ticks : int
        Periods without a valid command before fail-safe damping.
    lockstep_timeout_s : float
        Report a missing ``SimStep`` after this long (and again every period of it).
    idle_exit_s : float, optional
        Lockstep: leave when no ``SimStep`` came for this long (None: wait forever).
    supply_low_Pa : float
        ``SupplyLowN`` is set below this supply pressure.
    spin_s : float
        Spin before each deadline [s].
    max_rx_per_tick : int
        Frames read per tick at most (a flooded bus must not stall the loop).
    max_replay_ticks : int
        Periods an overrun skipped that are replayed with their commands at most; the rest (a process
        stopped for seconds, or a host too slow to replay in time) passes in one step with the held
        command, counted.
    replay_time_fraction : float
        The replay may take this fraction of the stall's wall time (below 1, so that it converges).
    command_latency_substeps : int
        Lockstep: plant substeps from a sample to the command computed from it being applied (period k
        holds the previous command over its first ones), as ``hil sim`` models it. Realtime applies each
        command at the substep after its arrival instead, and measures the latency.
    """

    control_period_s: float = 1e-3
    lockstep: bool = False
    duration_s: float | None = None
    failsafe_ticks: int = 3
    lockstep_timeout_s: float = 1.0
    idle_exit_s: float | None = None
    supply_low_Pa: float = 5e6
    spin_s: float = 200e-6
    max_rx_per_tick: int = 64
    max_replay_ticks: int = 1000
    replay_time_fraction: float = 0.5
    command_latency_substeps: int = 0

    def __post_init__(self) -> None:
        if not 0 < self.replay_time_fraction < 1:
            raise ValueError(f"replay_time_fraction must be in (0, 1), got {self.replay_time_fraction}")
        if self.max_replay_ticks < 0:
            raise ValueError(f"max_replay_ticks must be >= 0, got {self.max_replay_ticks}")
        if isinstance(self.command_latency_substeps, bool) or self.command_latency_substeps < 0:
            raise ValueError(f"command_latency_substeps must be >= 0, got {self.command_latency_substeps!r}")


@dataclass
class EmulatorSummary(NodeSummary):
    """End-of-run report."""

    failsafe_entries: int = 0
    failsafe_exits: int = 0
    lockstep_timeouts: int = 0
    first_failsafe_tick: int | None = None
    last_valid_command_tick: int | None = None
    replayed_ticks: int = 0
    """Periods skipped by an overrun and replayed with the commands of their time (no sensor frames)."""
    held_ticks: int = 0
    """Skipped periods not replayed (beyond ``max_replay_ticks``, which is 0 on one clock with the controller,
    or the replay's time budget): passed in one step with the held command."""
    command_latency: LatencyHistogram = dataclasses.field(default_factory=LatencyHistogram)
    """Per applied current command: the feedback sample it follows (the last one sent before it arrived)
    to its application at the plant [s]. Realtime: measured; lockstep: the fixed latency."""

    def format(self) -> str:
        rejected = {k: v for k, v in self.frames.items() if k not in ("ok", "skipped") and v}
        lines = [
            f"plant emulator stopped after {self.ticks} ticks: {self.stop_reason}",
            self.timing.format(),
            _latency_line(self.command_latency),
            f"  frames: ok {self.frames.get('ok', 0)}, rejected {sum(rejected.values())} "
            f"{rejected if rejected else ''}".rstrip(),
            f"  fail-safe entries {self.failsafe_entries}, exits {self.failsafe_exits}"
            + (
                f" (first at tick {self.first_failsafe_tick}, last valid command at tick "
                f"{self.last_valid_command_tick})"
                if self.first_failsafe_tick is not None
                else ""
            ),
            f"  lockstep timeouts {self.lockstep_timeouts}" if self.lockstep_timeouts else "",
            f"  periods replayed after overruns {self.replayed_ticks} (no sensor frames sent for them)"
            if self.replayed_ticks
            else "",
            f"  periods passed with the held command (not replayed) {self.held_ticks}" if self.held_ticks else "",
        ]
        return "\n".join(line for line in lines if line)  # the counts that are 0 leave no blank line


def _latency_line(h: LatencyHistogram) -> str:
    """The summary's command latency line ("" before any command)."""
    if not h.count:
        return ""
    u = h.summary_us()
    return (
        f"  command latency (feedback sample -> applied at the plant) p50 {u['p50']:.0f} us  p99 {u['p99']:.0f} us  "
        f"max {u['max']:.0f} us  ({h.count} commands)"
    )


class EmulatorNode(RigNode[EmulatorConfig, EmulatorSummary]):
    """Plant + sensors on a bus, answering like the real actuator electronics.

    Parameters
    ----------
    bus : can.BusABC
    plant : Plant
        Its ``faults`` are played (plant faults and silent channels).
    sensors : SensorModel
    config : EmulatorConfig
    truth : TruthWriter, optional
        Full state trajectory, one row per tick.
    telemetry : TickBuffer, optional
        Per-tick rows of :func:`hil.telemetry.plant_schema`.
    events : EventQueue, optional
    """

    name = "plant emulator"

    def __init__(
        self,
        bus: can.BusABC,
        plant: Plant,
        sensors: SensorModel,
        config: EmulatorConfig | None = None,
        *,
        truth: TruthWriter | None = None,
        telemetry: TickBuffer | None = None,
        events: EventQueue | None = None,
        codec: FrameCodec | None = None,
        log: Callable[[str], None] = print,
        replay_clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        super().__init__(bus, config or EmulatorConfig(), EmulatorSummary(), sender="ACT", codec=codec, log=log)
        self.replay_clock = replay_clock
        """What the replay's time budget is measured on [s] (tests give a scripted clock)."""
        self.plant = plant
        self.sensors = sensors
        self.commands = Commands()
        self.truth = truth
        self.telemetry = telemetry
        self.events = events
        self.fail_safe = np.zeros(N_CHANNELS, dtype=bool)
        """Channels in fail-safe damping (all or none); changed through :meth:`_set_fail_safe` only."""
        self._failsafe_on = False
        self._modes_set: list[int] = []  # the raw modes the supervision last set, at the plant's mode_version
        self._modes_set_version = -1
        self.applied_current_A = np.zeros(N_CHANNELS)
        self._last_command_tick = 0
        self._ticks_done = 0
        self._fault_code = FAULT_NONE
        self._next_frame: can.Message | None = None  # read during a replay, due in a later period
        # The tick's sample, written by one compiled call (plant.sample_kernel, layout OUT_* of
        # plant_emulator.kernels): state, forces, readings and the feedback frames' values; what the node
        # decides that the call reads (fail-safe, modes, silent channels, constants) is in _ctx.
        # All in one work array (layout WORK_*), with the telemetry row at its end: one argument of the call.
        n_fields = 0 if telemetry is None else telemetry.schema.n_fields
        self._work = np.zeros(WORK_ROW + n_fields)
        self._out = self._work[WORK_OUT : WORK_OUT + OUT_SIZE]
        self._sample_kernel = plant.sample_kernel
        ctx = self._ctx = self._work[WORK_CTX : WORK_CTX + CTX_SIZE]
        ctx[CTX_ROW_STATE] = WORK_SCRATCH
        ctx[CTX_STIFFNESS : CTX_STIFFNESS + N_CHANNELS] = [c.stiffness for c in plant.params.channels]
        ctx[CTX_LEVER] = plant.params.rudder.lever_arm
        ctx[CTX_SUPPLY_LOW_PA] = self.config.supply_low_Pa
        self._stiffness = ctx[CTX_STIFFNESS : CTX_STIFFNESS + N_CHANNELS].copy()
        self._mode_version = -1  # the plant's mode_version the raw modes in _ctx are of
        self._raw_modes: tuple[int, ...] = ()
        self._silent: frozenset[int] = frozenset()
        # One compiled transmit path per feedback frame and its values (a view of the sample), FEEDBACK_ORDER.
        feedback = self._out[OUT_FEEDBACK:]
        self._feedback_tx: dict[str, tuple[FrameKernel, FloatArray]] = {
            name: (self.tx.kernel(name), feedback[_FEEDBACK_AT[name] : _FEEDBACK_AT[name] + len(order)])
            for name, order in FEEDBACK_ORDER.items()
        }
        # Their layouts and counters in two arrays and their payloads in one buffer, for one compiled call that packs
        # a tick's frames (pack_feedback; the kernels' attributes then view these arrays, as RxPath's do).
        self._feedback = feedback
        self._restacked = {name: kernel for name, (kernel, _) in self._feedback_tx.items()}
        self._tx_ints, self._tx_floats, self._payload = _restack_feedback(self._feedback_tx)
        self._payload_u8 = np.frombuffer(self._payload, dtype=np.uint8)  # the kernel's view of the buffer
        # The frames of each tick of the schedule, bound from _feedback_tx at the first send after a layout
        # change (_bind_tx_plan; a benchmark may swap _feedback_tx's kernels before the run).
        self._tx_plan: tuple[_TxTick, ...] | None = None
        self._tx_plan_entries: object = None  # the schedule entries the plan is of
        self._fused = True  # the realtime tick's one-call step and sample (False: two calls, the plain order)
        self._row: np.ndarray | None = None
        self._state_view = self._work[WORK_SCRATCH : WORK_SCRATCH + N_STATES]  # the telemetry row's raw state
        self._substep_s = plant.substep_s
        self._period_substeps = plant.n_substeps(self.config.control_period_s)
        if self.config.command_latency_substeps >= self._period_substeps:
            raise ValueError(
                f"command_latency_substeps must be below the {self._period_substeps} substeps of a period, "
                f"got {self.config.command_latency_substeps}"
            )
        # The period being closed: segment 0 holds the current held from the last period, then one
        # segment per command, from the substep after its arrival (at most one per frame read).
        n_max = self.config.max_rx_per_tick + 1
        self._segments = np.zeros((n_max, N_CHANNELS))
        self._segment0 = self._segments[0]  # a view, taken once
        self._switch_at = np.zeros(n_max, dtype=np.int64)
        self._n_segments = 1
        self._max_segments = n_max
        self._last_switch_at = 0  # _switch_at[_n_segments - 1] as an int, once _arrive placed a segment (no numpy read)
        # The current a period ended with (truth, telemetry): the segment row itself after a realtime period
        # (nothing writes it before the period's row is recorded; a copy was a view and a numpy assignment, about
        # 2,500 instructions a tick), this array where the node sets it (lockstep, held periods).
        self._own_current = np.zeros(N_CHANNELS)
        self._period_current = self._own_current
        self._segment_rows = tuple(self._segments)  # a view of each row, taken once
        plant.bind_segments(self._segments, self._switch_at, self.config.control_period_s)
        # The sample of the last tick (its period's truth row): state and forces in _out, and these.
        self._has_sample = False
        self._sample_time_s = self._sample_torque_Nm = 0.0
        self._sample_modes: tuple[int, ...] = ()
        self._latency_s = math.nan  # of the last command placed in the period being closed
        # The last two feedback samples sent (bus clock: the sample's tick time, when the frames went).
        self._sent_sample_s = self._sent_before_sample_s = math.nan
        self._sent_at_s = math.inf
        if telemetry is not None:
            self._bind_telemetry_row(telemetry.schema)

    # ------------------------------------------------------------------ per tick
    def _drain(self, received_before_s: float = math.inf, period_start_s: float | None = None) -> None:
        """Take the waiting frames, at most ``max_rx_per_tick`` (a flood waits for the next tick, counted).

        With ``received_before_s`` (bus clock) only those the bus received before it: the first later
        one is kept for the next call (a period must not see its successors' commands). With
        ``period_start_s`` (bus clock) each current command is also placed in the period being closed,
        at the substep after its receive time (:meth:`_arrive`).

        On the node's own :class:`~hil.rig.frames.RxPath` each frame is classified by one compiled call
        with the data :class:`~hil.rig.frames.RxPath` keeps per identifier (its ``_by_id``), as its own
        ``drain`` does, and the accepted frames are counted once per call: the path's ``take`` goes
        through two more call levels and counts each frame in the codec's enum-keyed dict (two
        ``RxStatus.__hash__`` calls, each a Python call, per frame; now two per drain, so the counts are
        exact after every tick). Another receive path (a subclass watching each frame, the readable
        reference) gets every frame through its ``take``.
        """
        if type(self.rx) is not RxPath:
            self._drain_each(received_before_s, period_start_s)
            return
        accept, poll, by_id = self.commands.accept, self.io.poll, self.rx._by_id
        place = period_start_s is not None
        accepted = skipped = 0
        try:
            for _ in range(self.config.max_rx_per_tick):
                msg = self._next_frame
                if msg is None:
                    msg = poll()
                    if msg is None:
                        return
                received_s = msg.timestamp
                if received_s >= received_before_s:
                    self._next_frame = msg
                    return
                self._next_frame = None
                entry = by_id.get(msg.arbitration_id)
                if entry is None or entry[4] != msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
                    frame = self.rx.take(msg)  # a rejection (unknown identifier or type, no data), counted there
                    if frame is not None:
                        accept(frame, received_s)
                    continue
                code = unpack_frame(entry[0], entry[1], entry[2], msg.data, entry[3])
                if code == OK:
                    accepted += 1
                elif code == SKIPPED:
                    skipped += 1
                else:
                    self.codec.counts[RX_STATUSES[code]] += 1
                    continue
                frame = entry[5]
                accept(frame, received_s)
                if place and frame[0] in CURRENT_COMMANDS:
                    self._arrive(received_s, period_start_s, frame[1])  # type: ignore[arg-type]
            self.summary.rx_budget_exhausted += 1
        finally:
            if accepted:
                self.codec.counts[RX_STATUSES[OK]] += accepted
            if skipped:
                self.codec.counts[RX_STATUSES[SKIPPED]] += skipped

    def _drain_each(self, received_before_s: float, period_start_s: float | None) -> None:
        """:meth:`_drain` through the receive path's ``take``, frame by frame (any receive path)."""
        accept, take, poll = self.commands.accept, self.rx.take, self.io.poll
        place = period_start_s is not None
        for _ in range(self.config.max_rx_per_tick):
            msg = self._next_frame if self._next_frame is not None else poll()
            if msg is None:
                return
            if msg.timestamp >= received_before_s:
                self._next_frame = msg
                return
            self._next_frame = None
            frame = take(msg)
            if frame is not None:
                accept(frame, msg.timestamp)
                if place and frame[0] in CURRENT_COMMANDS:
                    self._arrive(msg.timestamp, period_start_s, frame[1])  # type: ignore[arg-type]
        self.summary.rx_budget_exhausted += 1

    def _begin_period(self) -> None:
        """The period being closed starts with the current held from the last one (segment 0)."""
        self._segment0[:] = self.applied_current_A  # a slice assignment: 0.4 us, np.copyto's dispatch 0.9 us here
        self._n_segments = 1

    def _arrive(self, received_s: float, period_start_s: float, current_A: FloatArray) -> None:
        """A valid current command received at ``received_s`` (bus clock) in the period starting at
        ``period_start_s``: applied from the substep after it (the next period's start if that is past
        the period's end), and its latency measured from the last feedback sample sent before it."""
        h, n = self._substep_s, self._period_substeps
        at = min(max(0, math.ceil((received_s - period_start_s) / h - 1e-9)), n)
        if self._failsafe_on:
            return  # fail-safe holds the valves centred for the period: the command only counts as fresh
        sample_s = self._sent_sample_s if received_s >= self._sent_at_s else self._sent_before_sample_s
        if sample_s == sample_s:
            self._latency_s = period_start_s + at * h - sample_s
            self.summary.command_latency.add(self._latency_s)
        if at >= n:
            return  # applied from the next period's start: it is the command held over that one
        i = self._n_segments
        if i >= self._max_segments:
            return  # more commands than the receive budget allows: the latest ones win at the boundary
        if i > 1 and at == self._last_switch_at:
            i -= 1  # two commands in one substep: the later one holds it
        self._segment_rows[i][:] = current_A  # the row's view, not one made by self._segments[i]
        self._switch_at[i] = self._last_switch_at = at
        self._n_segments = i + 1

    def _close_period(self, tick: int, *, last: bool = False, sample: bool = False) -> bool:
        """Tick ``tick``'s work once its frames are in: period ``tick - 1`` integrated with the commands
        placed in it, its truth row, then the supervision of period ``tick``; with ``sample`` also the
        tick's sample, sensors read (:meth:`_sample_now`). False at the run length or when it is the
        ``last`` (the period is integrated, the tick is not run, nothing sampled).

        Where it can, one compiled call integrates the period and takes the sample
        (:meth:`~plant_emulator.model.Plant.step_bound_and_sample`): the period's row is written before
        (it is of the sample taken at its start) and the supervision decides before the call what the
        sample reports, the plant stepping the period on the modes it started with. While a sensor fault
        acts the readings need the true state after the step first: two calls then, in the plain order.
        """
        n = 0
        if tick > 0:
            if self._failsafe_on:  # valves centred over the whole period, whatever arrived in it
                self._segment0[:] = 0.0
                self._n_segments = 1
            n = self._n_segments
            self._period_current = self._segment_rows[n - 1]
        commands = self.commands
        fresh, commands.current_fresh = commands.current_fresh, False  # Commands.take_fresh, inline
        total = self._total
        end = last or (total is not None and tick >= total)  # reached_duration, inline
        sample_t_s = tick * self.config.control_period_s
        noise_row = -1
        if n and sample and self._fused and not end:
            noise_row = self.sensors.quiet_noise_row(sample_t_s)
        if noise_row < 0:
            if n:
                self.plant.step_bound(n)
                self._record(tick - 1)
            if end:
                return False
            self._apply_commands(tick, fresh)
            if sample:
                self._sample_now(sample_t_s, measure=True)
            return True
        self._record(tick - 1)
        plant = self.plant
        sample_time_s = plant.open_bound_step()
        self._apply_commands(tick, fresh)
        if plant.mode_version != self._mode_version:
            self._refresh_modes()
        if self._silent or plant.faults.faults:
            self._refresh_silent(sample_time_s)
        plant.step_bound_and_sample(n, self._work, self.sensors._sensor, sample_t_s, noise_row)
        self._has_sample = True
        self._sample_time_s, self._sample_torque_Nm = sample_time_s, plant._torque
        self._sample_modes = self._raw_modes
        return True

    def _replay_skipped(self, tt: TickTiming) -> bool:
        """The ticks an overrun skipped, as an emulator on time would have run them (see the module
        docstring): each closes its period with the commands received in it (supervision, truth row,
        integration), without sensor frames. False if the run length was reached.

        The replay may take half the stall's length (``replay_time_fraction``): on a host so slow that
        a period costs more than half a period to replay, the rest passes in one step with the held
        command (``held_ticks``): a replay adds at most half the stall it makes up for, and the node gets
        back on time.
        """
        cfg, s, period, perf = self.config, self.summary, self.config.control_period_s, time.perf_counter
        skipped = tt.skipped
        limit = min(skipped, cfg.max_replay_ticks)
        # Bus receive times are wall-clock (python-can: time.time() or the kernel's stamp), deadlines
        # perf_counter: map one onto the other now, which also follows a step of the wall clock.
        bus_minus_perf = time.time() - perf()
        first = tt.deadline_s - skipped * period  # deadline of the first skipped tick
        now = self.replay_clock
        budget_end = now() + cfg.replay_time_fraction * skipped * period
        replayed = 0
        while replayed < limit and now() < budget_end:
            tick = self._ticks_done
            deadline = bus_minus_perf + first + replayed * period
            self._begin_period()
            self._drain(deadline, deadline - period)
            if not self._close_period(tick):
                s.replayed_ticks += replayed
                return False
            self._sample_now(math.nan, measure=False)  # for the period's truth row: no frames sent
            self._ticks_done += 1
            replayed += 1
        s.replayed_ticks += replayed
        total = self._total
        held = skipped - replayed if total is None else min(skipped - replayed, total - self._ticks_done)
        if held > 0:
            # The first held period starts at the last tick run: it closes with its row, on the held
            # command; the others pass in one step and leave no rows (their ticks were not run).
            self._period_current = self._own_current
            np.copyto(self._period_current, self.applied_current_A)
            self.plant.step(self._period_current, period)
            self._record(self._ticks_done - 1)
            if held > 1:
                self.plant.step(self._period_current, period * (held - 1))
            self._ticks_done += held
            s.held_ticks += held
            # Held periods count neither for nor against the command timeout: their commands are not
            # looked at (on one clock with the controller the stall was the host's, and the controller
            # held its command over it too); supervision goes on from the next period's frames.
            self._last_command_tick += held
            self._has_sample = False  # the period before the next tick starts at a tick not run: no row
        return True

    def _event(self, tick: int, text: str, error: bool = False) -> None:
        self.log(f"plant emulator: tick {tick}: {text}")
        if self.events is not None:
            from hil.telemetry.events import EventLevel

            self.events.post(
                tick, tick * self.config.control_period_s, text, EventLevel.ERROR if error else EventLevel.INFO
            )

    def _apply_commands(self, tick: int, fresh: bool) -> None:
        """Fail-safe supervision, then modes and currents for the coming period."""
        s = self.summary
        if fresh:
            self._last_command_tick = tick
            s.last_valid_command_tick = tick
        missing = tick - self._last_command_tick
        in_failsafe = self._failsafe_on
        if not in_failsafe and missing >= self.config.failsafe_ticks:
            self._set_fail_safe(True)
            self._fault_code = FAULT_COMMAND_TIMEOUT
            s.failsafe_entries += 1
            if s.first_failsafe_tick is None:
                s.first_failsafe_tick = tick
            self._event(tick, f"no valid command for {missing} periods: all channels to fail-safe damping", error=True)
        elif in_failsafe and fresh:
            self._set_fail_safe(False)
            self._fault_code = FAULT_NONE
            s.failsafe_exits += 1
            self._event(tick, "valid commands again: leaving fail-safe")
        plant = self.plant
        raw: list[int] = _ALL_DAMPING if self._failsafe_on else self.commands.mode.tolist()
        if raw != self._modes_set or plant.mode_version != self._modes_set_version:  # seldom: modes change
            modes = plant.modes  # read once: set_mode(i) changes channel i only
            for i in range(N_CHANNELS):
                mode = _MODE_OF_RAW.get(int(raw[i]), ChannelMode.DAMPING)
                if modes[i] is not mode:
                    plant.set_mode(i, mode)
            self._modes_set, self._modes_set_version = raw, plant.mode_version
        if self._failsafe_on:
            self.applied_current_A[:] = 0.0
        else:
            self.applied_current_A[:] = self.commands.current_A

    def _set_fail_safe(self, on: bool) -> None:
        """Every channel into fail-safe damping (``on``) or out of it, for the supervision and the feedback."""
        self._failsafe_on = on
        self.fail_safe[:] = on
        self._ctx[CTX_FAIL_SAFE : CTX_FAIL_SAFE + N_CHANNELS] = 1.0 if on else 0.0

    def _refresh_modes(self) -> None:
        """The DBC raw values of the modes the channels run, into the sample's context (after a change)."""
        self._mode_version = self.plant.mode_version
        self._raw_modes = tuple(_RAW_OF_MODE[mode] for mode in self.plant.running_modes)
        self._ctx[CTX_MODE : CTX_MODE + N_CHANNELS] = self._raw_modes

    def _refresh_silent(self, at_s: float | None = None) -> None:
        """The channels the faults silence at ``at_s`` [s] (default now), into the sample's context (only
        while faults are set)."""
        faults = self.plant.faults
        if not faults.faults:
            silent: frozenset[int] = frozenset()
        else:
            silent = faults.silent_channels(self.plant.time_s if at_s is None else at_s)
        if silent != self._silent:
            self._silent = silent
            self._ctx[CTX_SILENT : CTX_SILENT + N_CHANNELS] = [float(i in silent) for i in range(N_CHANNELS)]

    def _true_values(self) -> FloatArray:
        """The sensors' true values now (for the sensor faults that depend on them)."""
        return true_values(self.plant.state_vector(), self._stiffness, float(self._ctx[CTX_LEVER]))

    def _sample_now(self, t_s: float, *, measure: bool) -> None:
        """Sample the plant now (tick k's state, its period's truth row) in one compiled call; with ``measure``
        also read the sensors at ``t_s`` [s] and fill the feedback frames' values."""
        plant, sensors = self.plant, self.sensors
        if plant.mode_version != self._mode_version:
            self._refresh_modes()
        n_faults, noise_row = 0, -1
        if measure:
            if self._silent or plant.faults.faults:
                self._refresh_silent()
            n_faults, noise_row = sensors.prepare_sample(t_s, self._true_values)
        self._sample_kernel(
            plant._buf,
            plant._cur,
            plant._io,
            self._ctx,
            sensors._sensor,
            sensors._fault_ids,
            sensors._fault_value,
            n_faults,
            t_s,
            noise_row,
            self._out,
            self._state_view,
        )
        if sensors.capturing:
            sensors.after_sample()
        self._has_sample = True
        self._sample_time_s, self._sample_torque_Nm = plant.time_s, plant._torque
        self._sample_modes = self._raw_modes

    def _send_feedback(self, tick: int) -> None:
        """Send the feedback frames due at tick ``tick``, from the values the tick's sample wrote."""
        if self._tx_plan_entries is not self.tx.entries:
            self._bind_tx_plan()
        plan = self._tx_plan
        if plan is None:
            self._send_feedback_each(tick)
            return
        due, frames, heartbeat_due = plan[tick % len(plan)]
        payload = self._payload
        refused = PACK_OK
        if frames:
            refused = pack_feedback(self._tx_ints, self._tx_floats, self._feedback, due, self._payload_u8)
            if refused != PACK_OK:
                frames = frames[:refused]  # those before the refused one go out, as they would frame by frame
        send = self.io.send
        for start, length, frame_id, extended, fd, _, _ in frames:
            msg = data_frame(frame_id, extended, fd, payload[start : start + length])  # a new bytearray each
            try:
                send(msg)
            except can.CanError as exc:  # counted, as RigNode._send counts it
                self._send_failed(exc)
        if refused != PACK_OK:
            _, length, _, _, _, kernel, values = plan[tick % len(plan)][1][refused]
            kernel.pack(values, bytearray(length))  # raises the codec's error for the refused value
        if heartbeat_due:
            self._send_heartbeat()

    def _bind_tx_plan(self) -> tuple[_TxTick, ...] | None:
        """The feedback frames of each tick of the schedule's cycle, bound for :meth:`_send_feedback` (None: the
        schedule is too long to tabulate or a frame's transmit path is not one of the node's compiled kernels, and
        every tick looks its frames up by name). Bound again when the layout changes (:meth:`~RigNode.use_fd`).

        A tick then packs its frames in one compiled call (:func:`pack_feedback`) and fills their Messages from
        what is bound here, instead of a name lookup, :func:`~hil.rig.frames.kernel_message`'s attribute walk
        and a compiled call per frame.
        """
        tx = self.tx
        entries = tx.entries
        self._tx_plan, self._tx_plan_entries = None, entries
        cycle = math.lcm(*(e.period_ticks for e in entries))
        if cycle > tx.MAX_DUE_TABLE:
            return None
        due_table = [tx.due(k) for k in range(cycle)]
        if any("HeartbeatAct" in due[:-1] for due in due_table):
            return None  # the plan sends the heartbeat after the tick's feedback frames, as the schedule orders them
        bound: dict[str, tuple[int, _TxFrame]] = {}
        for index, (name, (kernel, values)) in enumerate(self._feedback_tx.items()):
            if kernel is not self._restacked.get(name):
                return None  # another transmit path (the readable encoder of a benchmark): frame by frame
            spec = kernel.spec
            start = int(self._tx_ints[index * TX_ROW + TX_PAYLOAD])
            bound[name] = (index, (start, spec.length, spec.frame_id, spec.is_extended_id, spec.is_fd, kernel, values))
        plan = []
        for due in due_table:
            names = [n for n in due if n in bound]
            plan.append(
                (
                    np.array([bound[n][0] for n in names], dtype=np.int64),
                    tuple(bound[n][1] for n in names),
                    "HeartbeatAct" in due,
                )
            )
        self._tx_plan = tuple(plan)
        return self._tx_plan

    def _send_feedback_each(self, tick: int) -> None:
        """:meth:`_send_feedback` by name, frame by frame (any transmit path, any schedule)."""
        feedback_tx, send = self._feedback_tx, self._send
        for name in self.tx.due(tick):
            entry = feedback_tx.get(name)
            if entry is not None:
                send(kernel_message(entry[0], entry[1]))
            elif name == "HeartbeatAct":
                self._send_heartbeat()

    def _send_heartbeat(self) -> None:
        """The actuators' heartbeat: node state, fault code and the receive path's rejection counts."""
        node_state = NODE_DEGRADED if (self._failsafe_on or self._fault_code) else NODE_RUN
        self._send(self.tx.message("HeartbeatAct", heartbeat_values("Act", node_state, self._fault_code, self.codec)))

    def _sample_and_send(self, tick: int, sample_s: float = math.nan) -> None:
        """Read the sensors at t_k and send the feedback frames due at tick k.

        ``sample_s``: the tick's time on the bus clock, from which the latency of the commands that
        arrive after these frames is measured (NaN in lockstep, whose latency is fixed).
        """
        self._sample_now(tick * self.config.control_period_s, measure=True)
        self._send_feedback(tick)
        self._sent_before_sample_s = self._sent_sample_s
        self._sent_sample_s, self._sent_at_s = sample_s, time.time()

    def _record(self, tick: int) -> None:
        """Truth row and telemetry of period ``tick`` once it is integrated: the state sampled at its start,
        the current it ended with, modes and fail-safe of the period, the command latency seen in it."""
        if not self._has_sample:
            return
        modes = self._sample_modes
        if self.truth is not None:
            self.truth.write_sample(
                tick,
                self._sample_time_s,
                self._out[OUT_STATE : OUT_FORCE + N_CHANNELS],
                self._period_current,
                modes,
                self.fail_safe,
                self._sample_torque_Nm,
                tick - self._last_command_tick,
            )
        if self.telemetry is not None and self._row is not None:
            c1, c2, c3 = self._period_current.tolist()
            m1, m2, m3 = modes
            self._tick_pack(c1, c2, c3, m1, m2, m3, len(self.plant.faults.faults), self._latency_s)
            self.telemetry.push(tick, tick * self.config.control_period_s, self._row)
        self._latency_s = math.nan

    def _bind_telemetry_row(self, schema: TelemetrySchema) -> None:
        """The row holds the raw state and the tick's scalars; the publisher derives forces and the rest
        (:class:`hil.telemetry.schema.PlantDerivation`), so a tick stores 22 numbers in two calls."""
        from hil.telemetry.schema import PLANT_TICK_SERIES

        row = self._work[WORK_ROW : WORK_ROW + schema.n_fields]
        row.fill(np.nan)
        row[schema.input_slice("stiffness")] = [c.stiffness for c in self.plant.params.channels]
        row[schema.input_slice("lever")] = self.plant.params.rudder.lever_arm
        self._row = row
        state = schema.input_slice("state")
        self._state_view = row[state]  # the sample writes the state here
        self._ctx[CTX_ROW_STATE] = WORK_ROW + state.start
        if state.stop - state.start != N_STATES or (state.step or 1) != 1:
            raise ValueError(f"the telemetry row's state is {state}, not {N_STATES} contiguous columns")
        self._tick_pack = schema.packer(PLANT_TICK_SERIES, row)

    # ------------------------------------------------------------------ the run
    def make_clock(self) -> NodeClock:
        cfg = self.config
        if cfg.lockstep:
            return LockstepFollower(
                self,
                commands=lambda: self.commands,
                reset=self._lockstep_reset,
                on_timeout=self._lockstep_timeout,
                idle_exit_s=cfg.idle_exit_s,
            )
        return RealtimeClock(cfg.control_period_s, spin_s=cfg.spin_s)

    def prepare(self) -> None:
        """Tick 0 next; like the hardware, in damping until the first valid command arrives."""
        cfg = self.config
        self._total = self._ticks_total()
        self._skipped_past_end = 0
        self._ticks_done = 0
        self._set_fail_safe(True)
        self._ctx[CTX_SUPPLY_LOW_PA] = cfg.supply_low_Pa
        self.applied_current_A[:] = 0.0
        self._last_command_tick = -cfg.failsafe_ticks
        self._has_sample = False
        self._sent_sample_s = self._sent_before_sample_s = math.nan
        self._sent_at_s = math.inf
        self._warm_mode_changes()

    def _warm_mode_changes(self) -> None:
        """Put the channels in fail-safe damping now, having passed once through the modes its exit visits.

        Tick 0's supervision would set damping and the first valid commands set active again, one channel at
        a time; every combination of modes the plant has not seen costs it a matrix exponential (tick 0 took
        21 ms on a loaded 2-core host, 0.4 ms on a calm one), so the first commands missed their periods and
        the first periods of a run passed with the held fail-safe command. Before the clock starts it costs
        nothing; lockstep resets the plant to active afterwards.
        """
        for mode in (ChannelMode.DAMPING, ChannelMode.ACTIVE, ChannelMode.DAMPING):
            for i in range(N_CHANNELS):
                self.plant.set_mode(i, mode)

    def start_realtime(self, *, replay_overruns: bool = True) -> None:
        """Prepare the realtime tick, for a runner that brings its own clock.

        ``replay_overruns=False`` passes the periods an overrun skipped on the held command instead of
        replaying them: for a runner whose one clock also stalled the controller (``hil.runtime.together``).
        """
        if not replay_overruns:
            self.config = dataclasses.replace(self.config, max_replay_ticks=0)
        self._reads_frames, self._hand_over = True, None
        # The runner's realtime_tick is the realtime body itself (tick() would only dispatch to it).
        self.__dict__["realtime_tick"] = self._realtime_tick
        self.prepare()

    def _lockstep_reset(self) -> None:
        """A lockstep reset: plant, commands and supervision to tick 0, then tick 0's feedback."""
        self.plant.reset()
        self._set_fail_safe(False)
        self.applied_current_A[:] = 0.0
        self.commands = Commands()
        self._last_command_tick = 0
        self._ticks_done = 0
        self._sample_and_send(0)

    def _lockstep_timeout(self, waited_s: float) -> None:
        """No SimStep for ``waited_s``: say so in the log and on the bus (a heartbeat with the fault code)."""
        self.summary.lockstep_timeouts += 1
        self._fault_code = FAULT_LOCKSTEP_TIMEOUT
        self.log(
            f"plant emulator: lockstep: no SimStep for {waited_s:g} s at tick {self.summary.ticks} "
            "(controller stopped or not started?)"
        )
        heartbeat = heartbeat_values("Act", NODE_DEGRADED, self._fault_code, self.codec)
        self._send(self.tx.message("HeartbeatAct", heartbeat))

    def tick(self, tt: TickTiming) -> bool:
        """One tick of the actuator electronics. Returns False when the run should end.

        Realtime, at the deadline of tick k the tick reads the frames received in period k-1 (since
        the deadline before), integrates that period with each current command applied from the
        substep after its receive time (as actuator electronics do), writes the period's truth row,
        supervises (fail-safe, modes) for period k, and samples and sends the sensors at t_k; ticks
        an overrun skipped are replayed first. Lockstep, the clock has read the frames up to
        ``SimStep(k)``: the tick supervises period k, integrates it with the previous command over
        its first ``command_latency_substeps`` substeps and the new one after, and answers with the
        feedback of tick k+1, then ``SimAck(k+1)`` (the clock's hand-over).
        """
        s, perf = self.summary, time.perf_counter
        hand_over = self._hand_over
        if hand_over is None:
            return self._realtime_tick(tt)
        if self.reached_duration(self._ticks_done):
            s.ticks = self._ticks_done
            return self._run_length_reached(tt)
        tick = self._ticks_done
        t1 = perf()
        self._lockstep_period(tick)
        self._sample_and_send(tick + 1)  # CAN keeps the order: the feedback, then SimAck(k+1)
        hand_over(tick)
        t2 = perf()
        self._ticks_done += 1
        self._account(tt.lateness_s, tt.waited_s, t2 - t1)
        s.ticks = self._ticks_done
        return True

    def _realtime_tick(self, tt: TickTiming) -> bool:
        """The realtime tick (see :meth:`tick`): read period k-1's frames (I/O), close it and sample (one
        compiled call), send the feedback (one compiled call packs the tick's frames), count the tick.

        It runs 1000 times a second in the interpreter, so its helpers take what they need from what was
        bound once (segment row views, the receive path's per-identifier entries, the transmit plan) instead
        of looking it up per tick: 46 Python-level calls a tick (cProfile) became 24, and callgrind counts
        about a fifth fewer instructions. Each such shortcut says what it replaces and what it saved.
        """
        s, perf = self.summary, time.perf_counter
        if tt.skipped and not self._replay_skipped(tt):
            s.ticks = self._ticks_done
            return self._run_length_reached(tt)
        tick = self._ticks_done
        period = self.config.control_period_s
        t0 = perf()
        bus_minus_perf = time.time() - t0
        deadline = bus_minus_perf + tt.deadline_s  # tick k's deadline on the bus clock
        self._segment0[:] = self.applied_current_A  # _begin_period, inline
        self._n_segments = 1
        if self._reads_frames:
            self._drain(deadline, deadline - period if tick > 0 else None)
        t1 = perf()
        if not self._close_period(tick, sample=True):
            s.ticks = self._ticks_done
            return self._run_length_reached(tt)
        self._send_feedback(tick)
        self._sent_before_sample_s = self._sent_sample_s
        self._sent_sample_s, self._sent_at_s = deadline, time.time()
        t2 = perf()
        self._ticks_done += 1
        # LoopTiming.add_tick writes the three histogram adds out (NaN: the emulator hands no telemetry over).
        s.timing.add_tick(tt.lateness_s, (t1 - t0) + tt.waited_s, t2 - t1, math.nan, math.nan)
        s.ticks = self._ticks_done
        return True

    def close_at(self, tt: TickTiming) -> None:
        """The run ends at ``tt``'s deadline (for a runner that brings its own clock and stops there): the
        period since the last tick closes with the commands received in it and its truth row; nothing is
        sampled or sent, and the tick is not counted."""
        tick = self._ticks_done
        deadline = time.time() - time.perf_counter() + tt.deadline_s
        self._begin_period()
        self._drain(deadline, deadline - self.config.control_period_s if tick > 0 else None)
        self._close_period(tick, last=True)

    def _lockstep_period(self, tick: int) -> None:
        """Lockstep period ``tick``: supervision with the commands that came before ``SimStep(tick)``, then
        the period with the fixed command latency (the semantics of ``hil sim``), its truth row."""
        previous = self._segments[0]
        np.copyto(previous, self.applied_current_A)
        fresh = self.commands.take_fresh()
        self._apply_commands(tick, fresh)
        latency = self.config.command_latency_substeps
        self._period_current = self._own_current
        np.copyto(self._period_current, self.applied_current_A)
        if latency == 0 or self._failsafe_on:  # one segment: plant.step's bits
            np.copyto(previous, self._period_current)
            self._switch_at[0] = 0
            self.plant.step_bound(1)
        else:
            np.copyto(self._segments[1], self._period_current)
            self._switch_at[0], self._switch_at[1] = 0, latency
            self.plant.step_bound(2)
        if fresh and not self._failsafe_on:
            self._latency_s = latency * self._substep_s
            self.summary.command_latency.add(self._latency_s)
        self._record(tick)

    realtime_tick = tick
    """The tick, for a runner that brings its own realtime clock."""

    def finish(self) -> None:
        """Complete the summary and close the truth file."""
        super().finish()
        if self.truth is not None:
            self.truth.close()


@jit.register_warm_up(__name__)
def _warm_up() -> None:
    """Compile (or load) :func:`pack_feedback` for the arrays a node passes (a tick with no frame due packs
    nothing): the feedback block is a view into the node's work array, the payload a view of a bytearray."""
    work = np.zeros(WORK_ROW)
    feedback = work[WORK_OUT : WORK_OUT + OUT_SIZE][OUT_FEEDBACK:]
    payload = np.frombuffer(bytearray(8), dtype=np.uint8)
    pack_feedback(np.zeros(TX_ROW, dtype=np.int64), np.zeros(6), feedback, np.zeros(0, dtype=np.int64), payload)
