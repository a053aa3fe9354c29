"""Slow reference implementation of the control law: ``hil.control.laws`` before the fast tick.

Kept verbatim (one numpy call per operation, loops over channels) so that
``test_fast_tick.py`` can check that ``ControlLaw.step`` (now the compiled kernel of
:mod:`hil.control.kernels`) gives the same currents and estimates. The package keeps its
own readable tick, ``ControlLaw.step_reference``. Not used by the package. It reads and writes the
package's own :class:`~hil.control.laws.LawInputs` / :class:`~hil.control.laws.LawOutputs`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hil.control.design import ControllerDesign
from hil.control.laws import LawInputs, LawOutputs
from hil.control.model import IDX_P, IDX_SPOOL, IDX_THETA, IDX_THETA_DOT, IDX_X, N_STATES
from hil.control.sync_law import switching_signal, z_exact
from hil.params import N_CHANNELS

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


class ReferenceControlLaw:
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
    reference-model state (6,), the force integrals (3,) [N s]. A channel that is not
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
        self.inputs = LawInputs()
        self.outputs = LawOutputs()
        #: True while :func:`hil.control.check.closed_loop_blocks` probes the linear part.
        self.linear_probe = False
        self._stiffness = np.array([c.stiffness for c in design.params.channels])
        self._area = np.array([c.area for c in design.params.channels])
        self._lever = design.params.rudder.lever_arm
        self._x_pred = np.zeros((N_CHANNELS, N_STATES))
        self._x_ref = np.zeros(N_STATES)
        self._force_integral = np.zeros(N_CHANNELS)
        self._was_healthy = np.zeros(N_CHANNELS, dtype=bool)
        self._started = False
        self._theta_cmd = 0.0
        tau = design.settings.reference_tau_s
        self._prefilter_gain = 1.0 - float(np.exp(-self.period_s / tau)) if tau > 0.0 else 1.0
        # Scratch arrays (no allocation in the tick beyond small temporaries).
        self._innov = np.zeros((N_CHANNELS, 2))
        self._weights = np.zeros(N_CHANNELS)
        self._mean_x = np.zeros(N_STATES)
        self._s = np.zeros(N_CHANNELS)
        self._tmp3 = np.zeros(N_CHANNELS)
        self._force = np.zeros(N_CHANNELS)
        self._spread = np.zeros(N_CHANNELS)
        self._innov_nan = np.zeros((N_CHANNELS, 2), dtype=bool)
        self._tmp36 = np.zeros((N_CHANNELS, N_STATES))
        self._transposed = {
            n: (np.ascontiguousarray(cd.M.T), np.ascontiguousarray(cd.A_d.T)) for n, cd in design.by_n_active.items()
        }
        self.reset()

    # ----------------------------------------------------------------- state
    def reset(self) -> None:
        """Forget all state; the next ``step()`` initialises from its measurements."""
        self._x_pred[:] = 0.0
        self._x_ref[:] = 0.0
        self._force_integral[:] = 0.0
        self._was_healthy[:] = False
        self._started = False
        self._theta_cmd = 0.0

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
        self._was_healthy[:] = healthy
        self._started = True
        self._theta_cmd = 0.0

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
        """Compute this tick's currents from this tick's measurements.

        Parameters
        ----------
        inp : LawInputs
            Measurements sampled at this tick (NaN where not received).

        Returns
        -------
        LawOutputs
            The law's preallocated output object (overwritten next tick).
        """
        out = self.outputs
        healthy = inp.healthy
        was = self._was_healthy
        n_active = 0
        for n in range(N_CHANNELS):
            ok = bool(healthy[n])
            n_active += ok
            if not (ok and was[n] and self._started):
                self._initialise_channel(n, inp)
        out.n_active = n_active
        if n_active == 0:
            out.current_A[:] = 0.0
            out.current_unsaturated_A[:] = 0.0
            was[:] = False
            return out
        d = self.design.for_n(n_active)
        M_T, A_d_T = self._transposed[n_active]
        st = self.settings
        w = self._weights
        np.multiply(healthy, 1.0 / n_active, out=w)
        if not self._started:
            # Reference model starts where the rudder is (mean of the healthy estimates).
            np.dot(w, self._x_pred, out=self._x_ref)
            self._theta_cmd = float(self._x_ref[IDX_THETA])
            self._started = True

        # Observer correction with this tick's x_n and F_n (skip a channel's missing sample).
        xh = out.x_hat
        innov = self._innov
        pred = self._x_pred
        innov[:, 0] = inp.position_m
        innov[:, 1] = inp.force_N
        innov[:, 0] -= pred[:, IDX_X]
        np.multiply(pred[:, IDX_THETA], -self._lever, out=self._tmp3)
        self._tmp3 += pred[:, IDX_X]
        self._tmp3 *= self._stiffness
        innov[:, 1] -= self._tmp3
        np.isnan(innov, out=self._innov_nan)
        np.copyto(innov, 0.0, where=self._innov_nan)
        np.dot(innov, M_T, out=xh)
        xh += pred

        # Errors of (9): control error against x_M, sync error against the healthy mean.
        x_ref = self._x_ref
        out.x_ref[:] = x_ref
        np.subtract(xh, x_ref, out=out.control_error)
        np.dot(w, xh, out=self._mean_x)
        np.subtract(xh, self._mean_x, out=out.sync_error)
        np.dot(out.sync_error, d.sync_k.T, out=out.sliding_error)
        out.sliding_error += out.control_error

        # Prefiltered command (exact first-order ZOH); gain 1 = no filter.
        self._theta_cmd += self._prefilter_gain * (inp.theta_ref_rad - self._theta_cmd)
        g = d.feedforward_A_per_rad * self._theta_cmd
        u = out.current_unsaturated_A
        if self.sync:
            np.dot(out.sliding_error, d.switching_direction, out=out.sigma)
            s = switching_signal(out.sigma, st.boundary_layer, self._s)
            if self.linear_probe and st.boundary_layer <= 0.0:
                s[:] = 0.0  # the pure sign has no linear part
            np.multiply(s, -self.h_A, out=out.switching_A)
            np.dot(out.sync_error, d.eta_row, out=self._tmp3)
            z_exact(s, w, self.h_A, d.switch_share, self._tmp3, out.z_A)
            if st.reading == "explicit":
                np.dot(xh, d.K, out=u)
                np.subtract(g, u, out=u)
            else:
                u[:] = g
            u += out.z_A
        else:
            np.dot(xh, d.K, out=u)
            np.subtract(g, u, out=u)

        spread = self._spread
        if self.force_eq:
            force = self._force
            force[:] = inp.force_N
            for n in range(N_CHANNELS):
                if force[n] != force[n]:  # NaN: not received, use the estimate
                    force[n] = self._stiffness[n] * (xh[n, IDX_X] - self._lever * xh[n, IDX_THETA])
            np.subtract(force, float(w @ force), out=spread)
            fe = out.force_eq_A
            np.multiply(spread, -st.kp_force, out=fe)
            np.multiply(self._force_integral, st.ki_force, out=self._tmp3)
            fe -= self._tmp3
            u += fe

        u *= healthy
        limit = self.current_limit_A
        np.minimum(u, limit, out=out.current_A)
        np.maximum(out.current_A, -limit, out=out.current_A)
        np.not_equal(u, out.current_A, out=out.saturated)

        if self._integrating:
            # Conditional integration (anti-windup): freeze a channel's integral when the
            # integral term would push it further into the current limit.
            q = self._force_integral
            for n in range(N_CHANNELS):
                if not healthy[n]:
                    continue
                if out.saturated[n] and (-st.ki_force * spread[n]) * u[n] > 0.0:
                    continue
                q[n] += spread[n] * self.period_s
            # Keep the integrals zero-mean over the healthy channels: their sum is not
            # observable in the spread (it would be a marginal mode and a common bias).
            q -= float(w @ q)
            q *= healthy

        # Predict: x_hat(k+1|k) = A_d x_hat(k|k) + B_d u(k) with the applied current.
        np.dot(xh, A_d_T, out=pred)
        np.multiply(out.current_A[:, np.newaxis], d.B_d, out=self._tmp36)
        pred += self._tmp36
        # Reference model (8) as sampled, aware of the current limit.
        u_ref = min(max(g - float(d.K @ x_ref), -limit), limit)
        np.dot(d.A_d, x_ref, out=self._mean_x)
        np.multiply(d.B_d, u_ref, out=x_ref)
        x_ref += self._mean_x
        was[:] = healthy
        return out
