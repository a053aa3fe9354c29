"""The coupled peer: a discrete LQR on the whole three-channel plant, with a Kalman estimator.

Where every other law is one per-channel controller per channel plus a synchronising term,
``lqr`` is what a control engineer would hold the paper's law against: one optimal linear
controller for the coupled plant of :func:`hil.control.model.coupled_model` (one rudder, the
four hydraulic states of each active channel, nominal = mean channel), designed for the
command latency.

Design (:func:`design_arrays`, scipy), per pattern of healthy channels (``m`` active):

* plant: the coupled model discretised with the latency (:func:`hil.control.model.delayed_zoh`),
  augmented with the ``n_d`` past commands it needs: ``z = [x; u_{k-1}; ...; u_{k-n_d}]``;
* cost per tick, scaled states (the envelopes of :func:`hil.control.model.state_scale`)::

      J = sum  w_a (theta - theta_cmd)^2 / 0.1^2 + w_s sum_n (F_n - mean F)^2 / F_env^2
             + w_x |x_scaled - x_ss,scaled|^2 + sum_n (u_n / i_max)^2

  (``lqr_angle_weight``, ``lqr_spread_weight``, ``lqr_state_weight``; ``F_env`` = 10 % of
  the supply pressure on the piston area);
* ``u = -K (z - z_ss(theta_cmd))`` with ``z_ss`` the equilibrium at the commanded angle
  (pistons at ``r theta``, no force, no pressure, spool at null, no current: the piston
  integrator makes the plant type 1, so this tracks without an integrator);
* estimator: the steady-state Kalman gain of the coupled model from the two every-tick
  signals of each active channel (``x_n``, ``F_n``), process noise ``lqr_process_noise``
  on the scaled states against unit noise on the scaled outputs; current-estimator form
  ``x_hat(k|k) = x_hat(k|k-1) + M (y_k - C x_hat(k|k-1))`` and the prediction with the
  latency, ``x_hat(k+1|k) = A_d x_hat(k|k) + B_now u_{k-d} + B_prev u_{k-d-1}``: the past
  commands are known, so the estimator carries the delay exactly.

Every pattern's matrices are embedded in the three-channel layout (14 states, zero rows and
columns for a channel out), so the tick is the same few products for every pattern. A
channel out is commanded 0 A; any change of the healthy pattern re-initialises the estimate
from the measurements (as the other laws do for the channel that changed).

The tick: :meth:`LqrLaw.step_reference` in readable numpy (a handful of products on (17, 6),
(3, 17) and (17, 17) arrays) is the specification; :meth:`LqrLaw.step` runs the same tick as the
compiled kernel :func:`hil.control.lqr_kernel.lqr_tick` (22 us -> a few us per tick, measured
with ``python -m hil.control.bench``).
"""

from __future__ import annotations

import math

import numpy as np

from hil.arrays import BoolArray, FloatArray
from hil.control.design import ControllerDesign, DesignError
from hil.control.laws import ControlLaw, LawInputs, LawOutputs
from hil.control.lqr_kernel import (
    C_K_VALVE,
    C_LEVER,
    C_LIMIT,
    C_N_DELAY,
    C_PREFILTER,
    C_STIFFNESS,
    C_WHOLE,
    N_CONSTS,
    lqr_tick,
)
from hil.control.model import (
    IDX_SPOOL,
    IDX_THETA,
    IDX_THETA_DOT,
    IDX_X,
    LATENCY_SNAP,
    coupled_model,
    delayed_zoh,
    state_scale,
)
from hil.params import N_CHANNELS, RigParameters

N_COUPLED = 2 + 4 * N_CHANNELS
"""States of the coupled plant with every channel: ``[theta, theta_dot, (x, x_dot, p, spool) x 3]``."""
N_ESTIMATE = N_COUPLED + N_CHANNELS
"""The estimator's states: the coupled plant and one flow offset (equivalent spool offset [m]) per channel."""
N_OUTPUTS = 2 * N_CHANNELS
"""Every-tick outputs ``[x_1, F_1, x_2, F_2, x_3, F_3]``."""

LAW_NAME = "lqr"


def delay_layout(period_s: float, latency_s: float) -> tuple[int, int]:
    """``(d, n_d)``: whole periods of the latency and past commands the model needs (numpy only).

    The same split as :func:`hil.control.model.delayed_zoh`.
    """
    periods = latency_s / period_s
    whole = math.floor(periods + LATENCY_SNAP)
    fraction = (periods - whole) * period_s
    return whole, whole + (1 if fraction > LATENCY_SNAP * period_s else 0)


def _nominal_params(params: RigParameters) -> RigParameters:
    nominal = params.nominal_channel()
    return RigParameters(channels=(nominal,) * N_CHANNELS, rudder=params.rudder)


def _embedding(active: tuple[int, ...]) -> FloatArray:
    """(14, 2 + 4 m) map from the coupled state of ``active`` to the three-channel layout."""
    E = np.zeros((N_COUPLED, 2 + 4 * len(active)))
    E[0, 0] = E[1, 1] = 1.0
    for k, n in enumerate(active):
        E[2 + 4 * n : 6 + 4 * n, 2 + 4 * k : 6 + 4 * k] = np.eye(4)
    return E


def design_arrays(design: ControllerDesign) -> dict[str, FloatArray]:
    """The LQR and estimator gains of every healthy pattern, embedded in the 14-state layout.

    Keys ``p<bits>/<name>`` with ``bits = h0 + 2 h1 + 4 h2``: ``K`` (3, 14 + 3 n_d) the
    feedback on ``[x - x_ss; u_{k-1}; ...]``, ``M`` (14, 6) the estimator's correction,
    ``A`` (14, 14), ``B_now`` and ``B_prev`` (14, 3) the latency model the estimator predicts with.

    Raises
    ------
    DesignError
        If a Riccati equation has no stabilising solution (weights or model at fault).
    """
    import scipy.linalg  # design only: a saved design runs without scipy

    st = design.settings
    T = design.period_s
    nominal = _nominal_params(design.params)
    ch = nominal.channels[0]
    r = design.params.rudder.lever_arm
    s6 = state_scale(ch, design.params.rudder, st.current_limit_A)
    force_env = 0.1 * ch.supply_pressure * ch.area
    d, n_d = delay_layout(T, st.command_latency_s)
    out: dict[str, FloatArray] = {}
    for bits in range(1, 2**N_CHANNELS):
        active = tuple(n for n in range(N_CHANNELS) if bits >> n & 1)
        m = len(active)
        cm = coupled_model(nominal, active)
        n_x = cm.A.shape[0]
        plant = delayed_zoh(cm.A, cm.B, T, st.command_latency_s)
        scale = np.concatenate([s6[:2], np.tile(s6[2:], m)])
        # Augmented model z = [x; u_{k-1}; ...; u_{k-n_d}], input u_k.
        n_z = n_x + m * n_d
        Phi = np.zeros((n_z, n_z))
        Gam = np.zeros((n_z, m))
        Phi[:n_x, :n_x] = plant.A_d

        # u_{k-j} enters as the input for j = 0, else through the j-th delay state.
        terms = [(d, plant.B_now)] + ([(d + 1, plant.B_prev)] if plant.fraction_s > 0.0 else [])
        for j, matrix in terms:
            if j == 0:
                Gam[:n_x] += matrix
            else:
                Phi[:n_x, n_x + m * (j - 1) : n_x + m * j] += matrix
        if n_d:
            Gam[n_x : n_x + m] = np.eye(m)
            for j in range(1, n_d):
                Phi[n_x + m * j : n_x + m * (j + 1), n_x + m * (j - 1) : n_x + m * j] = np.eye(m)
        # Cost on the plant states (SI), then zero on the delay states.
        angle = np.zeros(n_x)
        angle[0] = 1.0 / s6[IDX_THETA]
        forces = np.zeros((m, n_x))
        for k, n in enumerate(active):
            stiffness = nominal.channels[n].stiffness
            forces[k, 0] = -stiffness * r / force_env
            forces[k, 2 + 4 * k] = stiffness / force_env
        centre = np.eye(m) - np.full((m, m), 1.0 / m)
        Qx = (
            st.lqr_angle_weight * np.outer(angle, angle)
            + st.lqr_spread_weight * forces.T @ centre @ forces
            + st.lqr_state_weight * np.diag(1.0 / scale**2)
        )
        Q = np.zeros((n_z, n_z))
        Q[:n_x, :n_x] = Qx
        R = np.eye(m) / st.current_limit_A**2
        # The Riccati equation on scaled coordinates (states by their envelopes, current by its
        # limit): SI spans 1e-10 ... 1e9 and the solver loses the ordering otherwise.
        z_scale = np.concatenate([scale, np.full(m * n_d, st.current_limit_A)])
        u_scale = st.current_limit_A
        Phi_s = Phi * z_scale[np.newaxis, :] / z_scale[:, np.newaxis]
        Gam_s = Gam * u_scale / z_scale[:, np.newaxis]
        Q_s = Q * np.outer(z_scale, z_scale)
        R_s = R * u_scale**2
        try:
            X = scipy.linalg.solve_discrete_are(Phi_s, Gam_s, Q_s, R_s)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise DesignError(
                f"lqr (healthy {[a + 1 for a in active]}): no stabilising Riccati solution: {exc}"
            ) from exc
        K_s = np.linalg.solve(R_s + Gam_s.T @ X @ Gam_s, Gam_s.T @ X @ Phi_s)
        K = K_s * u_scale / z_scale[np.newaxis, :]
        if np.max(np.abs(np.linalg.eigvals(Phi - Gam @ K))) >= 1.0:
            raise DesignError(f"lqr (healthy {[a + 1 for a in active]}): the LQR loop is not stable on its model")
        # Kalman estimator on the plant states and one flow offset per channel (an equivalent spool
        # offset delta_n: p_n' += hyd_n K_Qx delta_n, a random walk). The mismatch the design model
        # lacks (K_Qx, valve null) shows as such an offset; the delay states are known commands.
        A_e = np.zeros((n_x + m, n_x + m))
        A_e[:n_x, :n_x] = cm.A
        for k in range(m):
            A_e[2 + 4 * k + 2, n_x + k] = cm.A[2 + 4 * k + 2, 2 + 4 * k + 3]
        B_e = np.vstack([cm.B, np.zeros((m, m))])
        est_plant = delayed_zoh(A_e, B_e, T, st.command_latency_s)
        C = np.hstack([cm.measurement_matrix(nominal), np.zeros((2 * m, m))])
        out_scale = np.tile([s6[IDX_X], force_env], m)
        W = np.diag(
            np.concatenate([st.lqr_process_noise * scale**2, np.full(m, st.lqr_disturbance_noise * s6[IDX_SPOOL] ** 2)])
        )
        V = np.diag(out_scale**2)
        e_scale = np.concatenate([scale, np.full(m, s6[IDX_SPOOL])])
        A_s = est_plant.A_d * e_scale[np.newaxis, :] / e_scale[:, np.newaxis]
        C_s = C * e_scale[np.newaxis, :] / out_scale[:, np.newaxis]
        W_s = W / np.outer(e_scale, e_scale)
        V_s = V / np.outer(out_scale, out_scale)
        try:
            Y = scipy.linalg.solve_discrete_are(A_s.T, C_s.T, W_s, V_s)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise DesignError(f"lqr estimator (healthy {[a + 1 for a in active]}): {exc}") from exc
        M_s = Y @ C_s.T @ np.linalg.inv(C_s @ Y @ C_s.T + V_s)
        M = M_s * e_scale[:, np.newaxis] / out_scale[np.newaxis, :]
        if np.max(np.abs(np.linalg.eigvals(est_plant.A_d - est_plant.A_d @ M @ C))) >= 1.0:
            raise DesignError(f"lqr estimator (healthy {[a + 1 for a in active]}) is not stable")
        # Embed in the three-channel layout [x (14); delta (3)].
        E = np.zeros((N_ESTIMATE, n_x + m))
        E[:N_COUPLED, :n_x] = _embedding(active)
        rows = np.zeros((N_CHANNELS, m))
        rows[list(active), range(m)] = 1.0
        E[N_COUPLED:, n_x:] = rows
        cols_y = np.zeros((N_OUTPUTS, 2 * m))
        for k, n in enumerate(active):
            cols_y[2 * n, 2 * k] = cols_y[2 * n + 1, 2 * k + 1] = 1.0
        K_full = np.zeros((N_CHANNELS, N_COUPLED + N_CHANNELS * n_d))
        K_full[:, :N_COUPLED] = rows @ K[:, :n_x] @ E[:N_COUPLED, :n_x].T
        for j in range(n_d):
            K_full[:, N_COUPLED + N_CHANNELS * j : N_COUPLED + N_CHANNELS * (j + 1)] = (
                rows @ K[:, n_x + m * j : n_x + m * (j + 1)] @ rows.T
            )
        out[f"p{bits}/K"] = K_full
        out[f"p{bits}/M"] = E @ M @ cols_y.T
        out[f"p{bits}/A"] = E @ est_plant.A_d @ E.T
        out[f"p{bits}/B_now"] = E @ est_plant.B_now @ rows.T
        out[f"p{bits}/B_prev"] = E @ est_plant.B_prev @ rows.T
    return out


def array_shapes(period_s: float, latency_s: float) -> dict[str, tuple[int, ...]]:
    """Shape of every array :func:`design_arrays` returns (for the design file's checks)."""
    _, n_d = delay_layout(period_s, latency_s)
    shapes: dict[str, tuple[int, ...]] = {}
    for bits in range(1, 2**N_CHANNELS):
        shapes[f"p{bits}/K"] = (N_CHANNELS, N_COUPLED + N_CHANNELS * n_d)
        shapes[f"p{bits}/M"] = (N_ESTIMATE, N_OUTPUTS)
        shapes[f"p{bits}/A"] = (N_ESTIMATE, N_ESTIMATE)
        shapes[f"p{bits}/B_now"] = (N_ESTIMATE, N_CHANNELS)
        shapes[f"p{bits}/B_prev"] = (N_ESTIMATE, N_CHANNELS)
    return shapes


class LqrLaw(ControlLaw):
    """The ``lqr`` law on a design carrying :func:`design_arrays` (see the module docstring).

    It shares :class:`ControlLaw`'s inputs, outputs and output buffers (so the runtime, the
    offline loop and the telemetry take it as they take any law): ``x_hat`` holds each
    healthy channel's view of the coupled estimate ``[theta, theta_dot, x_n, x_dot_n, p_n,
    spool_n]``, ``x_ref`` the equilibrium it steers to, ``control_error`` their difference;
    the synchronising outputs (``sigma``, ``z``, ...) are 0.

    State: the coupled estimate ``x_hat(k|k-1)`` (14), the commands applied in the last
    ``n_d`` ticks (3 each), the prefiltered command; plus the healthy pattern of the last
    tick and a started flag.
    """

    def __init__(self, design: ControllerDesign, name: str = LAW_NAME) -> None:
        super().__init__(design, name, sync=False, force_eq=False)
        arrays = design.law_arrays
        if not arrays:
            raise DesignError("the lqr law needs a design with its gains (hil.control.registry.design_law('lqr', ...))")
        _, self._n_delay = delay_layout(design.period_s, design.settings.command_latency_s)
        self._whole = delay_layout(design.period_s, design.settings.command_latency_s)[0]
        self._gains: dict[tuple[bool, ...], tuple[FloatArray, ...]] = {}
        for bits in range(1, 2**N_CHANNELS):
            pattern = tuple(bool(bits >> n & 1) for n in range(N_CHANNELS))
            self._gains[pattern] = tuple(
                np.ascontiguousarray(arrays[f"p{bits}/{key}"]) for key in ("K", "M", "A", "B_now", "B_prev")
            )
        self._estimate = np.zeros(N_ESTIMATE)
        self._corrected = np.zeros(N_ESTIMATE)
        self._k_valve = design.params.nominal_channel().k_valve
        self._target = np.zeros(N_COUPLED)
        self._delay_line = np.zeros((max(self._n_delay, 1), N_CHANNELS))
        self._feedback = np.zeros(N_COUPLED + N_CHANNELS * self._n_delay)
        self._y = np.zeros(N_OUTPUTS)
        self._was = np.zeros(N_CHANNELS, dtype=bool)
        self._running = False
        self._lqr_command = np.zeros(1)
        self._mask = np.zeros(N_CHANNELS)
        self._consts = np.zeros(N_CONSTS)
        self._consts[C_LEVER] = self._lever
        self._consts[C_PREFILTER] = self._prefilter_gain
        self._consts[C_K_VALVE] = self._k_valve
        self._consts[C_LIMIT] = self.current_limit_A
        self._consts[C_WHOLE] = self._whole
        self._consts[C_N_DELAY] = self._n_delay
        self._consts[C_STIFFNESS : C_STIFFNESS + N_CHANNELS] = self._stiffness
        self._target_unit = np.zeros(N_COUPLED)
        self._target_unit[0] = 1.0
        for n in range(N_CHANNELS):
            self._target_unit[2 + 4 * n] = self._lever
        self.reset()

    # ----------------------------------------------------------------- state
    def reset(self) -> None:
        """Forget all state; the next ``step()`` initialises from its measurements."""
        super().reset()
        if not hasattr(self, "_estimate"):
            return
        self._estimate[:] = 0.0
        self._delay_line[:] = 0.0
        self._was[:] = False
        self._running = False
        self._lqr_command[0] = 0.0

    def state_vector(self) -> FloatArray:
        """``[x_hat(k|k-1) (14), delta_hat (3), u_{k-1} (3), ..., u_{k-n_d} (3)]``."""
        return np.concatenate([self._estimate, self._delay_line[: self._n_delay].ravel()])

    def state_scale(self) -> FloatArray:
        """Typical magnitude of each entry of :meth:`state_vector` (for probing)."""
        s = self.design.for_n(N_CHANNELS).model.state_scale
        return np.concatenate(
            [
                s[:2],
                np.tile(s[2:], N_CHANNELS),
                np.full(N_CHANNELS, s[IDX_SPOOL]),
                np.full(N_CHANNELS * self._n_delay, self.current_limit_A),
            ]
        )

    def set_state_vector(self, state: FloatArray, healthy: BoolArray) -> None:
        """Set the dynamic state (inverse of :meth:`state_vector`); mark ``healthy`` as running."""
        self._estimate[:] = state[:N_ESTIMATE]
        self._delay_line[: self._n_delay] = state[N_ESTIMATE:].reshape(self._n_delay, N_CHANNELS)
        self._was[:] = healthy
        self._mask[:] = healthy
        self._running = True
        self._lqr_command[0] = 0.0

    def _initialise(self, inp: LawInputs, healthy: list[bool]) -> None:
        """Estimate the coupled state from this tick's measurements (missing ones: 0 / derived)."""
        est = self._estimate
        est[:] = 0.0
        angles = []
        for n in range(N_CHANNELS):
            if not healthy[n]:
                continue
            x = float(inp.position_m[n])
            F = float(inp.force_N[n])
            x = x if math.isfinite(x) else 0.0
            F = F if math.isfinite(F) else 0.0
            angles.append((x - F / float(self._stiffness[n])) / self._lever)
            j = 2 + 4 * n
            est[j] = x
            p = float(inp.pressure_Pa[n])
            est[j + 2] = p if math.isfinite(p) else F / float(self._area[n])
            spool = float(inp.spool_m[n])
            est[j + 3] = spool if math.isfinite(spool) else 0.0
        rate = float(inp.rudder_rate_rad_s)
        est[IDX_THETA] = sum(angles) / len(angles) if angles else 0.0
        est[IDX_THETA_DOT] = rate if math.isfinite(rate) else 0.0
        for n in range(N_CHANNELS):
            if healthy[n]:
                est[2 + 4 * n + 1] = self._lever * est[IDX_THETA_DOT]

    # ------------------------------------------------------------------ tick
    def step(self, inp: LawInputs) -> LawOutputs:
        """This tick's currents from this tick's measurements.

        A running tick (healthy pattern unchanged, a channel healthy) is one call of the compiled
        :func:`hil.control.lqr_kernel.lqr_tick`; the others (start, pattern change, all out) are
        :meth:`step_reference`, which is also the specification of the kernel.
        """
        healthy = inp.healthy
        was = self._was
        if not (
            self._running
            and bool(healthy[0]) == bool(was[0])
            and bool(healthy[1]) == bool(was[1])
            and bool(healthy[2]) == bool(was[2])
            and (was[0] or was[1] or was[2])
        ):
            return self.step_reference(inp)
        K, M, A, B_now, B_prev = self._gains[(bool(was[0]), bool(was[1]), bool(was[2]))]
        lqr_tick(
            float(inp.theta_ref_rad),
            inp.position_m,
            inp.force_N,
            self._mask,
            self._consts,
            K,
            M,
            A,
            B_now,
            B_prev,
            self._estimate,
            self._corrected,
            self._delay_line,
            self._lqr_command,
            self._tick_rows,
            self._out_rows,
            self.outputs.saturated,
        )
        self.outputs.n_active = int(self._mask.sum())
        return self.outputs

    def step_reference(self, inp: LawInputs) -> LawOutputs:
        """The tick in readable numpy: correct, steer to the commanded equilibrium, predict."""
        out = self.outputs
        healthy: list[bool] = [bool(h) for h in inp.healthy]
        n_active = healthy.count(True)
        out.n_active = n_active
        limit = self.current_limit_A
        if n_active == 0:
            out.current_A[:] = 0.0
            out.current_unsaturated_A[:] = 0.0
            self._shift(out.current_A)
            self._was[:] = False
            self._running = False
            return out
        if not (self._running and healthy == self._was.tolist()):
            self._initialise(inp, healthy)
            if not self._running:
                self._lqr_command[0] = float(self._estimate[IDX_THETA])
            self._running = True
            self._mask[:] = healthy
        K, M, A, B_now, B_prev = self._gains[tuple(healthy)]
        est = self._estimate
        # Innovations of x_n and F_n = K_n (x_n - r theta); a missing sample corrects nothing.
        y = self._y
        for n in range(N_CHANNELS):
            j = 2 + 4 * n
            ix = float(inp.position_m[n]) - est[j]
            iF = float(inp.force_N[n]) - float(self._stiffness[n]) * (est[j] - self._lever * est[IDX_THETA])
            y[2 * n] = ix if (healthy[n] and ix == ix) else 0.0
            y[2 * n + 1] = iF if (healthy[n] and iF == iF) else 0.0
        corrected = self._corrected
        np.dot(M, y, out=corrected)
        corrected += est
        # Prefiltered command (exact first-order ZOH) and the equilibrium at it.
        command = float(self._lqr_command[0])
        command += self._prefilter_gain * (float(inp.theta_ref_rad) - command)
        self._lqr_command[0] = command
        target = self._target
        np.multiply(self._target_unit, command, out=target)
        # Cancel the estimated flow offsets: the equilibrium has spool_n = -delta_n, held by
        # u_ss = -delta_n / k_valve (and so do the past commands in the delay line).
        offsets = corrected[N_COUPLED:]
        u_ss = offsets * (-1.0 / self._k_valve)
        for n in range(N_CHANNELS):
            target[2 + 4 * n + 3] = -offsets[n]
        fb = self._feedback
        np.subtract(corrected[:N_COUPLED], target, out=fb[:N_COUPLED])
        if self._n_delay:
            fb[N_COUPLED:] = (self._delay_line[: self._n_delay] - u_ss).ravel()
        u = u_ss - K @ fb
        mask = np.asarray(healthy, dtype=float)
        u *= mask
        applied = np.clip(u, -limit, limit)
        out.current_unsaturated_A[:] = u
        out.current_A[:] = applied
        out.saturated[:] = applied != u
        out.sigma[:] = 0.0
        out.switching_A[:] = 0.0
        out.z_A[:] = 0.0
        out.force_eq_A[:] = 0.0
        # The channel views of the estimate, the target and their difference.
        for n in range(N_CHANNELS):
            j = 2 + 4 * n
            view = out.x_hat[n]
            view[IDX_THETA] = corrected[IDX_THETA]
            view[IDX_THETA_DOT] = corrected[IDX_THETA_DOT]
            view[IDX_X : IDX_SPOOL + 1] = corrected[j : j + 4]
        out.x_ref[:] = 0.0
        out.x_ref[IDX_THETA] = command
        out.x_ref[IDX_X] = self._lever * command
        np.subtract(out.x_hat, out.x_ref, out=out.control_error)
        out.sync_error[:] = 0.0
        out.sliding_error[:] = 0.0
        # Predict with the latency: the command acting next period is u_{k-d} (and u_{k-d-1}).
        nxt = A @ corrected
        nxt += B_now @ self._past(self._whole, applied)
        if self._n_delay > self._whole:
            nxt += B_prev @ self._past(self._whole + 1, applied)
        est[:] = nxt
        self._shift(applied)
        self._was[:] = healthy
        return out

    def _past(self, j: int, now: FloatArray) -> FloatArray:
        """``u_{k-j}``: this tick's command for ``j = 0``, else the delay line."""
        return now if j == 0 else self._delay_line[j - 1]

    def _shift(self, applied: FloatArray) -> None:
        if self._n_delay:
            self._delay_line[1 : self._n_delay] = self._delay_line[: self._n_delay - 1].copy()
            self._delay_line[0] = applied
