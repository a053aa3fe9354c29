"""Controller design: the gains, computed once from the rig parameters.

:func:`build_design` turns ``RigParameters`` + control period + settings into a
:class:`ControllerDesign`: for every number of active channels ``N = 1, 2, 3``
the per-channel model (7) (rudder share ``J_r/N``, ``b_r/N``, nominal = mean
channel), its exact ZOH, the modal gain ``K``, the feed-forward, the observer,
the Lyapunov matrix ``P`` of (13), the switching direction ``B_m^T P`` and ``h``.

A design from :func:`build_design` is not checked yet: :mod:`hil.control.check`
closes the coupled loop of a law on it, and :func:`hil.control.registry.design_law`
returns the checked design together with the law it was checked for.

This module imports scipy (pole placement, Lyapunov) only inside :func:`build_design`:
its types load without it, so a saved design (:mod:`hil.control.design_file`) runs a
controller that never imports scipy.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from hil.arrays import FloatArray
from hil.control.model import IDX_THETA, N_STATES, ChannelModel, channel_matrices, channel_model, zoh
from hil.control.settings import ControllerSettings
from hil.params import N_CHANNELS, RigParameters

ComplexArray = NDArray[np.complex128]


class DesignError(ValueError):
    """A design that must not run: uncontrollable, non-positive-definite ``P``, unstable when coupled."""


@dataclass(frozen=True)
class ChannelDesign:
    """Per-channel design for one number of active channels.

    Attributes
    ----------
    n_active : int
        Channels sharing the rudder in this model.
    model : ChannelModel
        Continuous model (7) with scaling.
    A_d, B_d : ndarray (6, 6), (6,)
        Exact ZOH of model (7) at the control period.
    K : ndarray (6,)
        Modal gain [A per state unit], ``u = g - K x``.
    modal_poles : ndarray of complex (6,)
        Designed continuous poles of ``A_M = A - B K`` [rad/s].
    feedforward_A_per_rad : float
        ``g = feedforward_A_per_rad * theta_ref`` gives the reference model's steady
        rudder angle equal to ``theta_ref``.
    A_M : ndarray (6, 6)
        Continuous reference model (8), ``A - B K``.
    A_Md : ndarray (6, 6)
        Reference model as sampled: ``A_d - B_d K``.
    L, M : ndarray (6, 2)
        Observer gains (prediction ``L`` and current-estimator ``M = A_d^-1 L``), SI.
    observer_poles : ndarray of complex (6,)
        Observer poles in the s-plane [rad/s].
    P_scaled : ndarray (6, 6)
        Solution of (13) on scaled states.
    switching_direction : ndarray (6,)
        ``w`` with ``sigma = w . E`` (SI ``E``): ``B_m^T P`` mapped to SI and normalised
        so that ``|sigma| = 1`` is a full-envelope scaled error.
    h_bound_A : float
        ``||B_m^+|| sup ||rho_n||`` from the parameter spread (scaled, in A).
    sync_k : ndarray (6, 6)
        Synchronisation matrix ``k`` (diagonal unless ``k_deflection`` > 0).
    eta_row : ndarray (6,)
        Row ``r`` of the exact solution ``z_n = -h mean(s) - h (s_n - mean(s)) / (1 + k_6)
        + r . Delta e_n`` (reading-dependent, [A per state unit]).
    switch_share : float
        ``1 / (1 + k_6)`` (``k_6``: sync coefficient of the spool, the input state).
    """

    n_active: int
    model: ChannelModel
    A_d: FloatArray
    B_d: FloatArray
    K: FloatArray
    modal_poles: ComplexArray
    feedforward_A_per_rad: float
    A_M: FloatArray
    A_Md: FloatArray
    L: FloatArray
    M: FloatArray
    observer_poles: ComplexArray
    P_scaled: FloatArray
    switching_direction: FloatArray
    h_bound_A: float
    sync_k: FloatArray
    eta_row: FloatArray
    switch_share: float


@dataclass(frozen=True)
class CoupledCheck:
    """Result of the coupled closed-loop check for one set of healthy channels.

    Attributes
    ----------
    active : tuple of int
        Healthy channel indices.
    eigenvalues_z : ndarray of complex
        Discrete closed-loop eigenvalues (plant + observers + reference + law).
    slowest_rad_s : float
        ``max log|z| / T`` [1/s]: negative is stable; its magnitude is the margin.
    period_s : float
        Control period [s].
    operating_point : str
        Which plant linearisation (see :func:`hil.control.check.operating_points`).
    gain_margin_low, gain_margin_high : float
        Range of a common actuator gain factor ``alpha`` (plant input ``alpha u``)
        keeping the coupled loop stable, searched over [0.05, 20].
    """

    active: tuple[int, ...]
    eigenvalues_z: ComplexArray
    slowest_rad_s: float
    gain_margin_low: float
    gain_margin_high: float
    period_s: float
    operating_point: str = "nominal"

    @property
    def eigenvalues_s(self) -> ComplexArray:
        """Equivalent continuous eigenvalues ``log(z) / T`` (aliased above Nyquist) [rad/s]."""
        z = self.eigenvalues_z
        safe = np.where(np.abs(z) > 1e-300, z, 1e-300).astype(complex)
        return np.asarray(np.log(safe) / self.period_s, dtype=complex)


@dataclass(frozen=True)
class ControllerDesign:
    """Everything the laws need, precomputed (no scipy in ``step()``).

    Attributes
    ----------
    params : RigParameters
        The rig the design is for.
    period_s : float
        Control period [s].
    settings : ControllerSettings
        Gains and poles as used at ``period_s`` (after :meth:`ControllerSettings.for_period`).
    by_n_active : dict of int to ChannelDesign
        Per-channel designs for ``N = 1, 2, 3`` active channels.
    h_A : float
        Switching gain used by the law [A].
    coupled : tuple of CoupledCheck
        The coupled checks this design passed (empty: not checked, as :func:`build_design`
        returns it).
    law_name : str or None
        The law the coupled check was run for (None: not checked). A checked design runs
        only that law (:func:`hil.control.registry.make_law`).
    law_arrays : dict of str to ndarray
        Arrays a law designs for itself on top of the per-channel designs (the ``lqr`` law's
        gains, :func:`hil.control.lqr.design_arrays`), saved with the design file; empty
        for the other laws.
    """

    params: RigParameters
    period_s: float
    settings: ControllerSettings
    by_n_active: dict[int, ChannelDesign]
    h_A: float
    coupled: tuple[CoupledCheck, ...] = field(default=())
    law_name: str | None = None
    law_arrays: dict[str, FloatArray] = field(default_factory=dict)

    def for_n(self, n_active: int) -> ChannelDesign:
        """The per-channel design for ``n_active`` healthy channels (1..3)."""
        return self.by_n_active[n_active]


def _channel_design(
    params: RigParameters, period_s: float, settings: ControllerSettings, n_active: int
) -> ChannelDesign:
    # scipy is imported here, not at the top: a saved design loads without it (see the module docstring).
    from hil.control.lyapunov import LyapunovError, solve_lyapunov
    from hil.control.modal import PolePlacementError, default_modal_poles, place_scaled
    from hil.control.observer import observer_gain

    nominal = params.nominal_channel()
    model = channel_model(nominal, params.rudder, n_active, settings.current_limit_A)
    A, B = model.A, model.B
    try:
        poles = default_modal_poles(A, settings.integrator_pole_rad_s, settings.spool_pole_rad_s)
        K = place_scaled(model, poles)[0]
    except PolePlacementError as exc:
        raise DesignError(f"modal controller (N_active={n_active}): {exc}") from exc
    A_M = A - B @ K[np.newaxis, :]
    if np.max(np.linalg.eigvals(A_M).real) >= 0.0:
        raise DesignError(f"reference model A_M (N_active={n_active}) is not Hurwitz")
    # Steady state of x' = A_M x + B g: x = -A_M^-1 B g; pick g so theta = theta_ref.
    dc = -np.linalg.solve(A_M, B[:, 0])
    if abs(dc[IDX_THETA]) < 1e-300:
        raise DesignError(f"reference model (N_active={n_active}) has no DC gain to the rudder angle")
    feedforward = 1.0 / float(dc[IDX_THETA])
    A_d, B_d2 = zoh(A, B, period_s)
    B_d = B_d2[:, 0]
    A_Md = A_d - np.outer(B_d, K)
    try:
        obs_poles = np.asarray(settings.observer_poles_rad_s, dtype=complex)
        L = observer_gain(model, A_d, obs_poles, period_s)
    except PolePlacementError as exc:
        raise DesignError(f"observer (N_active={n_active}): {exc}") from exc
    M = np.asarray(np.linalg.solve(A_d, L), dtype=float)
    A_s, B_s, _ = model.scaled()
    K_s = K * model.state_scale / model.input_scale
    A_Ms = A_s - B_s @ K_s[np.newaxis, :]
    try:
        P_s = solve_lyapunov(A_Ms, np.diag(np.asarray(settings.q_diag, dtype=float)))
    except LyapunovError as exc:
        raise DesignError(f"Lyapunov (13) (N_active={n_active}): {exc}") from exc
    w_s = B_s[:, 0] @ P_s
    w_s = w_s / np.linalg.norm(w_s)
    switching = w_s / model.state_scale
    # h >= ||B_m^+|| sup ||rho_n||: rho_n from the K_Qx (etc.) spread, scaled states within
    # the envelope (|x_s| <= 1 per component); B_m^+ = B^T / (B^T B).
    rho_sup = 0.0
    for ch in params.channels:
        A_n, _, _ = channel_matrices(ch, params.rudder, n_active)
        dA_s = (A_n - A) * model.state_scale[np.newaxis, :] / model.state_scale[:, np.newaxis]
        rho_sup = max(rho_sup, float(np.linalg.norm(dA_s, 2)) * np.sqrt(N_STATES))
    h_bound = rho_sup / float(np.linalg.norm(B_s)) * model.input_scale
    # Exact eta of (20): eta_n = B^+ (k A - A_M k) Delta e_n + k_6 Delta u_n (B^+ k B = k_6).
    k = np.asarray(settings.sync_matrix(params.rudder.lever_arm), dtype=float)
    B_pinv = B[:, 0] / float(B[:, 0] @ B[:, 0])
    c_row = B_pinv @ (k @ A - A_M @ k)
    k6 = float(B_pinv @ k @ B[:, 0])  # B^+ k B: how much of Delta u_n enters eta_n
    # explicit: u_n = g - K x_n + z_n adds k_6 K Delta e_n; literal (14): u_n = g + z_n.
    explicit_term = k6 * K if settings.reading == "explicit" else 0.0 * K
    eta_row = (-c_row + explicit_term) / (1.0 + k6)
    return ChannelDesign(
        n_active=n_active,
        model=model,
        A_d=A_d,
        B_d=B_d,
        K=K,
        modal_poles=poles,
        feedforward_A_per_rad=feedforward,
        A_M=A_M,
        A_Md=A_Md,
        L=L,
        M=M,
        observer_poles=obs_poles,
        P_scaled=P_s,
        switching_direction=switching,
        h_bound_A=h_bound,
        sync_k=k,
        eta_row=eta_row,
        switch_share=1.0 / (1.0 + k6),
    )


def build_design(
    params: RigParameters,
    period_s: float,
    settings: ControllerSettings | None = None,
) -> ControllerDesign:
    """Design the controller (not checked: see :func:`hil.control.registry.design_law`).

    Parameters
    ----------
    params : RigParameters
        Rig parameters; the design model is the mean channel.
    period_s : float
        Control period [s].
    settings : ControllerSettings, optional
        Gains and poles (defaults if omitted), adapted to ``period_s`` by
        :meth:`ControllerSettings.for_period` (unchanged at 1 ms).

    Raises
    ------
    DesignError
        Uncontrollable/unobservable model, non-Hurwitz ``A_M`` or non-positive-definite ``P``.
    """
    settings = (settings or ControllerSettings()).for_period(period_s)
    if not period_s > 0.0:
        raise DesignError(f"control period must be > 0 s, got {period_s}")
    by_n = {n: _channel_design(params, period_s, settings, n) for n in range(1, N_CHANNELS + 1)}
    h = by_n[N_CHANNELS].h_bound_A if settings.h_from_bound else settings.h
    return ControllerDesign(params=params, period_s=period_s, settings=settings, by_n_active=by_n, h_A=h)
