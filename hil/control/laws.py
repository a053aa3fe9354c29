"""Control-law objects: one class, features selected by the law's name.

Every law runs the same per-channel machinery (observer, modal controller with
feed-forward, reference model (8), current limit) and adds, depending on its
name (see :mod:`hil.control.registry`):

* ``sync``: the paper's adaptive synchronisation term ``z_n`` of (24), exact ``eta_n``;
* ``force_eq``: force equalisation, PI on ``F_n - mean(F)`` over healthy channels,
  with conditional-integration anti-windup at the current limit.

The runtime and :mod:`hil.sim` call ``step(inputs)`` once per control tick, with
the measurements sampled at that tick (NaN = not received this tick), and apply
the returned currents over the next period. ``step()`` is one call of the compiled
kernel :func:`hil.control.kernels.law_step` over the law's preallocated arrays (state,
design stacked per number of active channels and per healthy pattern, output buffers).
``step_reference()`` is the same tick in readable numpy and floats (the forms of
:mod:`hil.control.sync_law`, inlined, for three channels): the specification the tests
hold the kernel to. Both read and write the same state, so they can be mixed tick by tick.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hil.arrays import BoolArray, FloatArray
from hil.control.design import ChannelDesign, ControllerDesign
from hil.control.kernels import (
    CONST_H,
    CONST_KI,
    CONST_KP,
    CONST_LEVER,
    CONST_LIMIT,
    CONST_PERIOD,
    CONST_PHI,
    CONST_PREFILTER,
    DESIGN_SIZE,
    N_SAMPLES,
    N_STATE,
    N_SWITCHES,
    ST_COMMAND,
    ST_INTEGRAL,
    SW_EXPLICIT,
    SW_FORCE_EQ,
    SW_HEALTHY,
    SW_INTEGRATING,
    SW_PROBE,
    SW_SATURATED,
    SW_STARTED,
    SW_SYNC,
    SW_WAS,
    design_views,
    law_step,
    law_step_from,
)
from hil.control.model import IDX_P, IDX_SPOOL, IDX_THETA, IDX_THETA_DOT, IDX_X, N_STATES
from hil.params import N_CHANNELS


def _nan3() -> FloatArray:
    return np.full(N_CHANNELS, np.nan)


@dataclass
class LawInputs:
    """Measurements for one tick (SI; NaN = not received this tick). Mutate in place.

    Attributes
    ----------
    theta_ref_rad : float
        Commanded rudder angle [rad].
    force_N, position_m, pressure_Pa, spool_m : ndarray (3,)
        Per-channel force [N], piston position [m], load pressure [Pa], spool [m].
    rudder_angle_rad, rudder_rate_rad_s : float
        Rudder angle [rad] and rate [rad/s].
    healthy : ndarray (3,) of bool
        Channels the law may command; the others get 0 A and leave the means.
    """

    theta_ref_rad: float = 0.0
    force_N: FloatArray = field(default_factory=_nan3)
    position_m: FloatArray = field(default_factory=_nan3)
    rudder_angle_rad: float = float("nan")
    rudder_rate_rad_s: float = float("nan")
    pressure_Pa: FloatArray = field(default_factory=_nan3)
    spool_m: FloatArray = field(default_factory=_nan3)
    healthy: BoolArray = field(default_factory=lambda: np.ones(N_CHANNELS, dtype=bool))


@dataclass
class LawOutputs:
    """Law outputs for one tick, preallocated and overwritten every ``step()``.

    Attributes
    ----------
    current_A : ndarray (3,)
        Saturated servo current commands [A].
    current_unsaturated_A : ndarray (3,)
        Before the current limit [A].
    x_hat : ndarray (3, 6)
        Observer estimates ``x_hat(k|k)`` (state order of :mod:`hil.control.model`).
    x_ref : ndarray (6,)
        Reference-model state ``x_M(k)``.
    control_error : ndarray (3, 6)
        ``e_n = x_hat_n - x_M``.
    sync_error : ndarray (3, 6)
        ``Delta e_n = x_hat_n - mean_healthy(x_hat)``.
    sliding_error : ndarray (3, 6)
        ``E_n = e_n + k_s Delta e_n``.
    sigma : ndarray (3,)
        Normalised switching variable ``B_m^T P E_n``.
    switching_A : ndarray (3,)
        ``-h s_n`` [A].
    z_A : ndarray (3,)
        Adaptive term ``z_n`` [A] (0 when the law has no sync term).
    force_eq_A : ndarray (3,)
        Force-equalisation term [A].
    saturated : ndarray (3,) of bool
        Current limit active.
    n_active : int
        Healthy channels this tick.
    """

    current_A: FloatArray = field(default_factory=lambda: np.zeros(N_CHANNELS))
    current_unsaturated_A: FloatArray = field(default_factory=lambda: np.zeros(N_CHANNELS))
    x_hat: FloatArray = field(default_factory=lambda: np.zeros((N_CHANNELS, N_STATES)))
    x_ref: FloatArray = field(default_factory=lambda: np.zeros(N_STATES))
    control_error: FloatArray = field(default_factory=lambda: np.zeros((N_CHANNELS, N_STATES)))
    sync_error: FloatArray = field(default_factory=lambda: np.zeros((N_CHANNELS, N_STATES)))
    sliding_error: FloatArray = field(default_factory=lambda: np.zeros((N_CHANNELS, N_STATES)))
    sigma: FloatArray = field(default_factory=lambda: np.zeros(N_CHANNELS))
    switching_A: FloatArray = field(default_factory=lambda: np.zeros(N_CHANNELS))
    z_A: FloatArray = field(default_factory=lambda: np.zeros(N_CHANNELS))
    force_eq_A: FloatArray = field(default_factory=lambda: np.zeros(N_CHANNELS))
    saturated: BoolArray = field(default_factory=lambda: np.zeros(N_CHANNELS, dtype=bool))
    n_active: int = N_CHANNELS


class ControlLaw:
    """A control law on a :class:`ControllerDesign`.

    Parameters
    ----------
    design : ControllerDesign
        Precomputed design.
    name : str
        Registry name (for reports).
    sync : bool
        Add the paper's synchronisation term (24).
    force_eq : bool
        Add PI force equalisation.

    Notes
    -----
    State (explicit numpy arrays): observer predictions ``x_hat(k|k-1)`` (3, 6), the
    reference-model state (6,), the force integrals (3,) [N s], the channels healthy last
    tick and the "started" flag (4,) bool, the prefiltered command (1,) [rad]. A channel that is not
    healthy is commanded 0 A and re-initialised from its measurements every tick, so
    its re-admission is bumpless (estimate = measurement, integral = 0).
    """

    def __init__(self, design: ControllerDesign, name: str, *, sync: bool, force_eq: bool) -> None:
        self.design = design
        self.name = name
        self.sync = sync
        self.force_eq = force_eq
        # Force integrals are a state only when they act (ki > 0).
        self._integrating = force_eq and design.settings.ki_force > 0.0
        self.settings = design.settings
        self.period_s = design.period_s
        self.current_limit_A = design.settings.current_limit_A
        self.h_A = design.h_A
        # The kernel's few flat buffers (each array a compiled call receives costs a type check);
        # the named arrays below are views into them. Switches: see hil.control.kernels.
        self._switches = np.zeros(N_SWITCHES, dtype=bool)
        self._samples = np.full((N_SAMPLES, N_CHANNELS), np.nan)
        self._state = np.zeros(N_STATE)
        self.inputs = LawInputs(
            force_N=self._samples[0],
            position_m=self._samples[1],
            pressure_Pa=self._samples[2],
            spool_m=self._samples[3],
            healthy=self._switches[SW_HEALTHY : SW_HEALTHY + N_CHANNELS],
        )
        self.inputs.healthy[:] = True
        self._input_views = (
            self.inputs.force_N,
            self.inputs.position_m,
            self.inputs.pressure_Pa,
            self.inputs.spool_m,
            self.inputs.healthy,
        )
        self.outputs = LawOutputs(saturated=self._switches[SW_SATURATED : SW_SATURATED + N_CHANNELS])
        self.linear_probe = False
        self._stiffness = np.array([c.stiffness for c in design.params.channels])
        self._area = np.array([c.area for c in design.params.channels])
        self._lever = design.params.rudder.lever_arm
        self._stiffness_list: list[float] = self._stiffness.tolist()
        # Buffers are grouped by the products the tick does on them; the named arrays are views.
        # State rows: x_hat(k|k-1) (3) and x_M(k) (1), written by one predict product.
        self._state_rows = self._state[: (N_CHANNELS + 1) * N_STATES].reshape(N_CHANNELS + 1, N_STATES)
        self._x_pred = self._state_rows[:N_CHANNELS]
        self._x_ref = self._state_rows[N_CHANNELS]
        # Tick rows: x_hat(k|k) (3), x_M(k) (1), e (3), Delta e (3), E (3). [e; Delta e] is one
        # product of the first four rows; one product of all rows gives every dot of the tick.
        # The (3,) float outputs are rows of one buffer, written with one flat assignment.
        self._bind(np.zeros((4 * N_CHANNELS + 1, N_STATES)), np.zeros((6, N_CHANNELS)))
        self._zeros9 = [0.0] * (3 * N_CHANNELS)
        # [x_hat(k|k), u(k)] per channel and [x_M(k), u_M(k)]: the rows of the predict product.
        self._predict_rows = np.zeros((N_CHANNELS + 1, N_STATES + 1))
        self._dot_rows = np.zeros((4 * N_CHANNELS + 1, 4))
        self._innov = np.zeros((N_CHANNELS, 2))
        self._innov_flat = self._innov.reshape(-1)
        self._force_integral = self._state[ST_INTEGRAL : ST_INTEGRAL + N_CHANNELS]
        # [healthy last tick (3), started]; the prefiltered command [rad]: views, so the kernel updates them.
        self._flags = self._switches[SW_WAS : SW_STARTED + 1]
        self._command = self._state[ST_COMMAND : ST_COMMAND + 1]
        tau = design.settings.reference_tau_s
        self._prefilter_gain = 1.0 - float(np.exp(-self.period_s / tau)) if tau > 0.0 else 1.0
        self._matrices = {n: self._tick_matrices(cd) for n, cd in design.by_n_active.items()}
        self._boundary_layer = design.settings.boundary_layer
        self._explicit = design.settings.reading == "explicit"
        self._kp_force = design.settings.kp_force
        self._ki_force = design.settings.ki_force
        # Per pattern of healthy channels: weights 1/N_active (array and floats), the 0/1 mask,
        # and the map [x_hat; x_M] -> [e; Delta e] = [[I, -1], [I - 1 w^T, 0]].
        self._patterns: dict[tuple[bool, ...], tuple[FloatArray, list[float], list[float], FloatArray]] = {}
        for bits in range(1, 2**N_CHANNELS):
            pattern = tuple(bool(bits >> n & 1) for n in range(N_CHANNELS))
            mask = np.array(pattern, dtype=float)
            weights = mask * (1.0 / float(mask.sum()))
            errors = np.zeros((2 * N_CHANNELS, N_CHANNELS + 1))
            errors[:N_CHANNELS, :N_CHANNELS] = np.eye(N_CHANNELS)
            errors[:N_CHANNELS, N_CHANNELS] = -1.0
            errors[N_CHANNELS:, :N_CHANNELS] = np.eye(N_CHANNELS) - np.outer(np.ones(N_CHANNELS), weights)
            self._patterns[pattern] = (weights, weights.tolist(), mask.tolist(), errors)
        self._stack_for_kernel()
        self.reset()

    def _stack_for_kernel(self) -> None:
        """The design as the kernel's flat buffer: stacked by n_active (index 0 unused) and by pattern."""
        self._design = np.zeros(DESIGN_SIZE)
        blocks = design_views(self._design)
        for n, (M_T, columns, predict, sync_k_T, feedforward, switch_share) in self._matrices.items():
            blocks["observer_gain_T"][n] = M_T
            blocks["columns"][n] = columns
            blocks["predict"][n] = predict
            blocks["sync_k_T"][n] = sync_k_T
            blocks["per_n"][n] = (feedforward, switch_share)
        for pattern, (weights, _, mask, errors) in self._patterns.items():
            index = sum(1 << n for n, on in enumerate(pattern) if on)
            blocks["weights"][index] = weights
            blocks["masks"][index] = mask
            blocks["errors"][index] = errors
        blocks["stiffness"][:] = self._stiffness
        blocks["area"][:] = self._area
        consts = {
            CONST_LEVER: self._lever,
            CONST_PREFILTER: self._prefilter_gain,
            CONST_H: self.h_A,
            CONST_PHI: self._boundary_layer,
            CONST_KP: self._kp_force,
            CONST_KI: self._ki_force,
            CONST_LIMIT: self.current_limit_A,
            CONST_PERIOD: self.period_s,
        }
        for index, value in consts.items():
            blocks["consts"][index] = value
        self._switches[SW_SYNC] = self.sync
        self._switches[SW_FORCE_EQ] = self.force_eq
        self._switches[SW_INTEGRATING] = self._integrating
        self._switches[SW_EXPLICIT] = self._explicit

    @property
    def linear_probe(self) -> bool:
        """True while :func:`hil.control.check.closed_loop_blocks` probes the linear part."""
        return bool(self._switches[SW_PROBE])

    @linear_probe.setter
    def linear_probe(self, value: bool) -> None:
        self._switches[SW_PROBE] = value

    def _bind(self, tick_rows: FloatArray, out_rows: FloatArray) -> None:
        n, out = N_CHANNELS, self.outputs
        self._tick_rows = tick_rows
        out.x_hat = tick_rows[0:n]
        out.x_ref = tick_rows[n]
        self._errors = tick_rows[n + 1 : 3 * n + 1]
        out.control_error = tick_rows[n + 1 : 2 * n + 1]
        out.sync_error = tick_rows[2 * n + 1 : 3 * n + 1]
        out.sliding_error = tick_rows[3 * n + 1 :]
        self._out_rows = out_rows
        self._out_flat = out_rows.reshape(-1)
        out.current_A = out_rows[0]
        out.current_unsaturated_A = out_rows[1]
        out.sigma = out_rows[2]
        out.switching_A = out_rows[3]
        out.z_A = out_rows[4]
        out.force_eq_A = out_rows[5]

    @property
    def kernel_buffers(self) -> tuple[BoolArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """The law's own arrays that :func:`~hil.control.kernels.law_step` takes after its samples, in its
        order: ``(switches, state, design, tick_rows, out_rows)``.

        For a caller that runs the law's tick inside a compiled call of its own (the controller node's
        fused tick). The arrays are the law's state, not copies; the rows are replaced by
        :meth:`bind_output_buffers`, so ask again after binding.
        """
        return (self._switches, self._state, self._design, self._tick_rows, self._out_rows)

    @property
    def tick_rows(self) -> FloatArray:
        """This tick's rows ``[x_hat (3); x_M; e (3); Delta e (3); E (3)]``, shape (13, 6) (a view)."""
        return self._tick_rows

    def bind_output_buffers(self, tick_rows: FloatArray, out_rows: FloatArray) -> None:
        """Write the outputs into caller-owned memory from now on (e.g. a telemetry row).

        The tick then needs no gathering copy: the row already holds what the law computed.

        Parameters
        ----------
        tick_rows : ndarray, shape (13, 6), float64, C-contiguous
            Receives ``[x_hat (3); x_M; e (3); Delta e (3); E (3)]``.
        out_rows : ndarray, shape (6, 3), float64, C-contiguous
            Receives ``[current_A; current_unsaturated_A; sigma; switching_A; z_A; force_eq_A]``.

        Raises
        ------
        ValueError
            If a buffer has the wrong shape or dtype, or is not C-contiguous (a reshape would copy).
        """
        for name, buf, shape in (
            ("tick_rows", tick_rows, self._tick_rows.shape),
            ("out_rows", out_rows, self._out_rows.shape),
        ):
            if buf.shape != shape or buf.dtype != np.float64 or not buf.flags.c_contiguous:
                raise ValueError(
                    f"{name}: need a C-contiguous float64 array of shape {shape}, got "
                    f"{buf.dtype} {buf.shape} (contiguous: {buf.flags.c_contiguous})"
                )
        tick_rows[:] = self._tick_rows
        out_rows[:] = self._out_rows
        self._bind(tick_rows, out_rows)

    def _tick_matrices(self, cd: ChannelDesign) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, float, float]:
        """``(M^T, dot columns, [A_d^T; B_d^T], k^T, feed-forward, switch share)`` of one channel design.

        The dot columns are ``[K, w, r, c]`` (modal gain, switching direction, ``eta`` row,
        attachment deflection ``c . x = x - r theta``), applied to all tick rows at once.
        """
        deflection = np.zeros(N_STATES)
        deflection[IDX_X] = 1.0
        deflection[IDX_THETA] = -self._lever
        columns = np.ascontiguousarray(np.column_stack([cd.K, cd.switching_direction, cd.eta_row, deflection]))
        predict = np.ascontiguousarray(np.vstack([cd.A_d.T, cd.B_d[np.newaxis, :]]))
        sync_k_T = np.ascontiguousarray(cd.sync_k.T)
        return np.ascontiguousarray(cd.M.T), columns, predict, sync_k_T, cd.feedforward_A_per_rad, cd.switch_share

    # ----------------------------------------------------------------- state
    def reset(self) -> None:
        """Forget all state; the next ``step()`` initialises from its measurements."""
        self._state_rows[:] = 0.0
        self._force_integral[:] = 0.0
        self._flags[:] = False
        self._command[0] = 0.0

    def state_vector(self) -> FloatArray:
        """The law's dynamic state as one vector ``[x_pred (18), x_ref (6), force_integral (3)?]``.

        The force integrals are part of the state only for laws that integrate (``ki_force > 0``).
        """
        parts = [self._x_pred.ravel(), self._x_ref]
        if self._integrating:
            parts.append(self._force_integral)
        return np.concatenate(parts)

    def state_scale(self) -> FloatArray:
        """Typical magnitude of each entry of :meth:`state_vector` (for probing)."""
        s = self.design.for_n(N_CHANNELS).model.state_scale
        force_scale = float(np.max(self._area)) * s[IDX_P] * 0.01
        parts = [np.tile(s, N_CHANNELS), s]
        if self._integrating:
            parts.append(np.full(N_CHANNELS, force_scale))
        return np.concatenate(parts)

    def set_state_vector(self, state: FloatArray, healthy: BoolArray) -> None:
        """Set the dynamic state (inverse of :meth:`state_vector`); mark ``healthy`` as running."""
        n = N_CHANNELS * N_STATES
        self._x_pred[:] = state[:n].reshape(N_CHANNELS, N_STATES)
        self._x_ref[:] = state[n : n + N_STATES]
        if self._integrating:
            self._force_integral[:] = state[n + N_STATES :]
        self._flags[:N_CHANNELS] = healthy
        self._flags[N_CHANNELS] = True
        self._command[0] = 0.0

    def _initialise_channel(self, n: int, inp: LawInputs) -> None:
        """Estimate channel ``n``'s state from its measurements (missing ones: 0 / derived)."""
        x = inp.position_m[n]
        F = inp.force_N[n]
        x = x if np.isfinite(x) else 0.0
        F = F if np.isfinite(F) else 0.0
        est = self._x_pred[n]
        est[:] = 0.0
        est[IDX_THETA] = (x - F / self._stiffness[n]) / self._lever
        est[IDX_X] = x
        rate = inp.rudder_rate_rad_s
        est[IDX_THETA_DOT] = rate if np.isfinite(rate) else 0.0
        p = inp.pressure_Pa[n]
        est[IDX_P] = p if np.isfinite(p) else F / self._area[n]
        spool = inp.spool_m[n]
        est[IDX_SPOOL] = spool if np.isfinite(spool) else 0.0
        self._force_integral[n] = 0.0

    # ------------------------------------------------------------------ tick
    def step(self, inp: LawInputs) -> LawOutputs:
        """Compute this tick's currents from this tick's measurements (the compiled kernel).

        Parameters
        ----------
        inp : LawInputs
            Measurements sampled at this tick (NaN where not received). Filling
            ``self.inputs`` in place costs nothing more; any other ``LawInputs`` (float64
            arrays, ``healthy`` bool, as :class:`LawInputs` makes them: other dtypes would
            compile a new kernel) is copied into ``self.inputs`` by the kernel call.

        Returns
        -------
        LawOutputs
            The law's preallocated output object (overwritten next tick).

        Notes
        -----
        One call of :func:`hil.control.kernels.law_step`, which writes the bound output
        buffers in place; :meth:`step_reference` is the same tick in readable numpy.
        """
        out = self.outputs
        views = self._input_views
        if (
            inp is self.inputs
            and inp.force_N is views[0]
            and inp.position_m is views[1]
            and inp.pressure_Pa is views[2]
            and inp.spool_m is views[3]
            and inp.healthy is views[4]
        ):
            out.n_active = law_step(
                float(inp.theta_ref_rad), float(inp.rudder_rate_rad_s), self._samples, *self.kernel_buffers
            )
        else:
            arrays = (inp.force_N, inp.position_m, inp.pressure_Pa, inp.spool_m, inp.healthy)
            self._reseat_inputs(inp)
            out.n_active = law_step_from(
                float(inp.theta_ref_rad), float(inp.rudder_rate_rad_s), *arrays, self._samples, *self.kernel_buffers
            )
        return out

    def _reseat_inputs(self, inp: LawInputs) -> None:
        """Make ``self.inputs`` view the kernel's buffers again and carry ``inp``'s scalars over.

        ``law_step_from`` then copies ``inp``'s arrays, read before this (``inp`` may be
        ``self.inputs`` with an array replaced rather than filled in place), into those buffers.
        """
        own = self.inputs
        if inp is not own:
            own.theta_ref_rad = inp.theta_ref_rad
            own.rudder_angle_rad = inp.rudder_angle_rad
            own.rudder_rate_rad_s = inp.rudder_rate_rad_s
        own.force_N, own.position_m, own.pressure_Pa, own.spool_m, own.healthy = self._input_views

    def step_reference(self, inp: LawInputs) -> LawOutputs:
        """:meth:`step` in readable numpy and floats: the specification of the kernel.

        Numpy does the (3, 6) and (6, 6) products, a few fused ones; the per-channel
        scalars (switching, ``z``, force equalisation, limits, anti-windup) are plain
        floats. Same state, same outputs (to rounding) as :meth:`step`.
        """
        out = self.outputs
        healthy: list[bool] = inp.healthy.tolist()
        flags: list[bool] = self._flags.tolist()
        was, started = flags[:N_CHANNELS], flags[N_CHANNELS]
        if not (started and healthy == was and all(healthy)):
            for n in range(N_CHANNELS):
                if not (healthy[n] and was[n] and started):
                    self._initialise_channel(n, inp)
        n_active = healthy.count(True)
        out.n_active = n_active
        if n_active == 0:
            out.current_A[:] = 0.0
            out.current_unsaturated_A[:] = 0.0
            self._flags[:N_CHANNELS] = healthy
            return out
        M_T, columns, predict, sync_k_T, feedforward, switch_share = self._matrices[n_active]
        weights, (w0, w1, w2), (m0, m1, m2), errors = self._patterns[tuple(healthy)]
        pred = self._x_pred
        x_ref = self._x_ref
        if not started:
            # Reference model starts where the rudder is (mean of the healthy estimates).
            np.dot(weights, pred, out=x_ref)
            self._command[0] = x_ref[IDX_THETA]
            self._flags[N_CHANNELS] = True

        # Observer correction with this tick's x_n and F_n (skip a channel's missing sample).
        lever = self._lever
        k0, k1, k2 = self._stiffness_list
        x0, x1, x2 = inp.position_m.tolist()
        f0, f1, f2 = inp.force_N.tolist()
        p0, p1, p2 = pred.tolist()
        i00 = x0 - p0[IDX_X]
        i10 = x1 - p1[IDX_X]
        i20 = x2 - p2[IDX_X]
        i01 = f0 - (p0[IDX_THETA] * -lever + p0[IDX_X]) * k0
        i11 = f1 - (p1[IDX_THETA] * -lever + p1[IDX_X]) * k1
        i21 = f2 - (p2[IDX_THETA] * -lever + p2[IDX_X]) * k2
        self._innov_flat[:] = (
            0.0 if i00 != i00 else i00,
            0.0 if i01 != i01 else i01,
            0.0 if i10 != i10 else i10,
            0.0 if i11 != i11 else i11,
            0.0 if i20 != i20 else i20,
            0.0 if i21 != i21 else i21,
        )
        xh = out.x_hat
        np.dot(self._innov, M_T, out=xh)
        xh += pred

        # Errors of (9): control error against x_M, sync error against the healthy mean.
        rows = self._tick_rows
        out.x_ref[:] = x_ref
        np.dot(errors, rows[: N_CHANNELS + 1], out=self._errors)
        np.dot(out.sync_error, sync_k_T, out=out.sliding_error)
        out.sliding_error += out.control_error
        # Every dot product of the tick in one: rows x_hat, x_M, e, Delta e, E against [K, w, r, c].
        np.dot(rows, columns, out=self._dot_rows)
        (kx0, _, _, c0), (kx1, _, _, c1), (kx2, _, _, c2), (kref, _, _, _), _, _, _, *rest = self._dot_rows.tolist()
        (_, _, r0, _), (_, _, r1, _), (_, _, r2, _), (_, sg0, _, _), (_, sg1, _, _), (_, sg2, _, _) = rest

        # Prefiltered command (exact first-order ZOH); gain 1 = no filter.
        theta_cmd = float(self._command[0])
        theta_cmd += self._prefilter_gain * (inp.theta_ref_rad - theta_cmd)
        self._command[0] = theta_cmd
        g = feedforward * theta_cmd
        if self.sync:
            h = self.h_A
            phi = self._boundary_layer
            if self.linear_probe and phi <= 0.0:
                s0 = s1 = s2 = 0.0  # the pure sign has no linear part
            elif phi > 0.0:
                s0, s1, s2 = sg0 / phi, sg1 / phi, sg2 / phi
                s0 = 1.0 if s0 > 1.0 else (-1.0 if s0 < -1.0 else s0)
                s1 = 1.0 if s1 > 1.0 else (-1.0 if s1 < -1.0 else s1)
                s2 = 1.0 if s2 > 1.0 else (-1.0 if s2 < -1.0 else s2)
            else:
                s0, s1, s2 = float(np.sign(sg0)), float(np.sign(sg1)), float(np.sign(sg2))
            # Exact z of (24): -h mean(s) - h share (s_n - mean(s)) + r . Delta e_n.
            mean_s = w0 * s0 + w1 * s1 + w2 * s2
            share = -h * switch_share
            z0 = (s0 - mean_s) * share - h * mean_s + r0
            z1 = (s1 - mean_s) * share - h * mean_s + r1
            z2 = (s2 - mean_s) * share - h * mean_s + r2
            if self._explicit:
                u0, u1, u2 = (g - kx0) + z0, (g - kx1) + z1, (g - kx2) + z2
            else:
                u0, u1, u2 = g + z0, g + z1, g + z2
            sync_rows = [sg0, sg1, sg2, s0 * -h, s1 * -h, s2 * -h, z0, z1, z2]
        else:
            u0, u1, u2 = g - kx0, g - kx1, g - kx2
            sync_rows = self._zeros9

        fe0 = fe1 = fe2 = 0.0
        d0 = d1 = d2 = 0.0
        if self.force_eq:
            # A force sample that did not arrive is replaced by the estimate K (x - r theta).
            F0 = f0 if f0 == f0 else k0 * c0
            F1 = f1 if f1 == f1 else k1 * c1
            F2 = f2 if f2 == f2 else k2 * c2
            mean_F = w0 * F0 + w1 * F1 + w2 * F2
            d0, d1, d2 = F0 - mean_F, F1 - mean_F, F2 - mean_F
            kp, ki = self._kp_force, self._ki_force
            q0, q1, q2 = self._force_integral.tolist()
            fe0 = d0 * -kp - q0 * ki
            fe1 = d1 * -kp - q1 * ki
            fe2 = d2 * -kp - q2 * ki
            u0 += fe0
            u1 += fe1
            u2 += fe2

        u0 *= m0
        u1 *= m1
        u2 *= m2
        limit = self.current_limit_A
        a0 = limit if u0 > limit else (-limit if u0 < -limit else u0)
        a1 = limit if u1 > limit else (-limit if u1 < -limit else u1)
        a2 = limit if u2 > limit else (-limit if u2 < -limit else u2)
        self._out_flat[:] = [a0, a1, a2, u0, u1, u2, *sync_rows, fe0, fe1, fe2]
        out.saturated[:] = (u0 != a0, u1 != a1, u2 != a2)

        if self._integrating:
            # Conditional integration (anti-windup): freeze a channel's integral when the
            # integral term would push it further into the current limit.
            T = self.period_s
            ki = self._ki_force
            if healthy[0] and not (u0 != a0 and (-ki * d0) * u0 > 0.0):
                q0 += d0 * T
            if healthy[1] and not (u1 != a1 and (-ki * d1) * u1 > 0.0):
                q1 += d1 * T
            if healthy[2] and not (u2 != a2 and (-ki * d2) * u2 > 0.0):
                q2 += d2 * T
            # Keep the integrals zero-mean over the healthy channels: their sum is not
            # observable in the spread (it would be a marginal mode and a common bias).
            mean_q = w0 * q0 + w1 * q1 + w2 * q2
            self._force_integral[:] = ((q0 - mean_q) * m0, (q1 - mean_q) * m1, (q2 - mean_q) * m2)

        # Predict x_hat(k+1|k) = A_d x_hat(k|k) + B_d u(k) with the applied current, and the
        # reference model (8) as sampled, aware of the current limit, in one product.
        u_ref = min(max(g - kref, -limit), limit)
        ext = self._predict_rows
        ext[:, :N_STATES] = rows[: N_CHANNELS + 1]
        ext[:, N_STATES] = (a0, a1, a2, u_ref)
        np.dot(ext, predict, out=self._state_rows)
        self._flags[:N_CHANNELS] = healthy
        return out
