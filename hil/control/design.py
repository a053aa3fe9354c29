"""Controller design, built once, and the coupled closed-loop check.

:func:`build_design` turns ``RigParameters`` + control period + settings into a
:class:`ControllerDesign`: for every number of active channels ``N = 1, 2, 3``
the per-channel model (7) (rudder share ``J_r/N``, ``b_r/N``, nominal = mean
channel), its exact ZOH, the modal gain ``K``, the feed-forward, the observer,
the Lyapunov matrix ``P`` of (13), the switching direction ``B_m^T P`` and ``h``.

:func:`check_coupled` builds the linear part of the *implemented* closed loop
(coupled plant with each channel's own ``K_Qx`` + three observers + reference
model + law integrators) by probing the law's ``step()`` with small state
vectors, and returns its eigenvalues; :func:`build_design` refuses
(:class:`DesignError`) any design whose coupled loop is unstable or lacks the
required margin, for every subset of healthy channels.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from hil.control.lyapunov import LyapunovError, solve_lyapunov
from hil.control.modal import PolePlacementError, default_modal_poles, place_scaled
from hil.control.model import (
    IDX_THETA,
    N_STATES,
    ChannelModel,
    channel_matrices,
    channel_model,
    coupled_model,
    zoh,
)
from hil.control.observer import observer_gain
from hil.control.settings import ControllerSettings
from hil.params import N_CHANNELS, RigParameters

FloatArray = NDArray[np.float64]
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
        Which plant linearisation (see :func:`operating_points`).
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
        Filled by :func:`build_design` (empty when built with ``check=False``).
    law_name : str
        The law the coupled check was run for.
    """

    params: RigParameters
    period_s: float
    settings: ControllerSettings
    by_n_active: dict[int, ChannelDesign]
    h_A: float
    coupled: tuple[CoupledCheck, ...] = field(default=())
    law_name: str = "paper"

    def for_n(self, n_active: int) -> ChannelDesign:
        """The per-channel design for ``n_active`` healthy channels (1..3)."""
        return self.by_n_active[n_active]


def _channel_design(
    params: RigParameters, period_s: float, settings: ControllerSettings, n_active: int
) -> ChannelDesign:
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
    *,
    law_name: str = "paper",
    check: bool = True,
) -> ControllerDesign:
    """Design the controller and (by default) check the coupled loop of ``law_name``.

    Parameters
    ----------
    params : RigParameters
        Rig parameters; the design model is the mean channel, the coupled check
        uses every channel's own parameters.
    period_s : float
        Control period [s].
    settings : ControllerSettings, optional
        Gains and poles (defaults if omitted), adapted to ``period_s`` by
        :meth:`ControllerSettings.for_period` (unchanged at 1 ms).
    law_name : str
        Law whose linear part is checked (see :mod:`hil.control.registry`).
    check : bool
        Run the coupled check and refuse unstable designs.

    Raises
    ------
    DesignError
        Uncontrollable/unobservable model, non-Hurwitz ``A_M``, non-positive-definite
        ``P``, or a coupled closed loop that is unstable or lacks the margin.
    """
    settings = (settings or ControllerSettings()).for_period(period_s)
    if not period_s > 0.0:
        raise DesignError(f"control period must be > 0 s, got {period_s}")
    by_n = {n: _channel_design(params, period_s, settings, n) for n in range(1, N_CHANNELS + 1)}
    h = by_n[N_CHANNELS].h_bound_A if settings.h_from_bound else settings.h
    design = ControllerDesign(
        params=params, period_s=period_s, settings=settings, by_n_active=by_n, h_A=h, law_name=law_name
    )
    if not check:
        return design
    checks = []
    for point, plant_params in operating_points(params).items():
        for m in range(N_CHANNELS, 0, -1):
            for active in itertools.combinations(range(N_CHANNELS), m):
                result = check_coupled(design, law_name, active, plant_params=plant_params, label=point)
                checks.append(result)
                if not result.slowest_rad_s <= -settings.stability_margin_rad_s:
                    raise DesignError(
                        f"coupled closed loop of law {law_name!r} with healthy channels "
                        f"{[a + 1 for a in active]} at the {point} operating point is "
                        f"{'unstable' if result.slowest_rad_s >= 0 else 'too slow'}: "
                        f"slowest pole log|z|/T = {result.slowest_rad_s:.1f} 1/s "
                        f"(required <= {-settings.stability_margin_rad_s:.1f})"
                    )
    return ControllerDesign(
        params=params,
        period_s=period_s,
        settings=settings,
        by_n_active=by_n,
        h_A=h,
        coupled=tuple(checks),
        law_name=law_name,
    )


def operating_points(params: RigParameters) -> dict[str, RigParameters]:
    """Plant linearisations the coupled check covers.

    ``"nominal"``: each channel's ``K_QP`` as given; ``"valve-null"``: ``K_QP = 0``,
    the slope of the square-root orifice law at zero spool, where the plant has the
    least damping (the loop ends there after every move).
    """
    null = RigParameters(channels=tuple(dataclasses.replace(c, kqp=0.0) for c in params.channels), rudder=params.rudder)
    return {"nominal": params, "valve-null": null}


def closed_loop_blocks(
    design: ControllerDesign,
    law_name: str,
    active: tuple[int, ...],
    plant_params: RigParameters | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Linear maps of the implemented loop, found by probing the law's ``step()``.

    Returns ``(A_p, B_p, U_x, U_c, C_x, C_c)``: plant ``x' = A_p x + B_p u``; law
    current ``u = U_x x + U_c c``; law state ``c' = C_x x + C_c c`` (``c`` = the
    law's state vector, see ``ControlLaw.state_vector``). Amplitudes are small so
    saturations and the boundary layer stay linear; a pure ``sign`` switching term
    (``boundary_layer = 0``) has no linear part and is left out.
    """
    from hil.control.registry import make_law  # laws depend on this module

    params = plant_params if plant_params is not None else design.params
    cm = coupled_model(params, active)
    A_p, B_p = zoh(cm.A, cm.B, design.period_s)
    Cm = cm.measurement_matrix(params)
    law = make_law(law_name, design)
    law.linear_probe = True
    healthy = np.zeros(N_CHANNELS, dtype=bool)
    healthy[list(active)] = True
    n_x = A_p.shape[0]
    c0 = law.state_vector()
    n_c = c0.shape[0]
    # Probe scale: a tiny fraction of each state's envelope.
    x_scale = np.zeros(n_x)
    s = design.for_n(len(active)).model.state_scale
    x_scale[0:2] = s[0:2]
    for k in range(len(active)):
        x_scale[2 + 4 * k : 6 + 4 * k] = s[2:6]
    c_scale = law.state_scale()
    eps = 1e-6
    U_x = np.zeros((len(active), n_x))
    U_c = np.zeros((len(active), n_c))
    C_x = np.zeros((n_c, n_x))
    C_c = np.zeros((n_c, n_c))
    inputs = law.inputs
    for j in range(n_x + n_c):
        x = np.zeros(n_x)
        c = np.zeros(n_c)
        if j < n_x:
            x[j] = eps * x_scale[j]
            unit = x[j]
        else:
            c[j - n_x] = eps * c_scale[j - n_x]
            unit = c[j - n_x]
        law.set_state_vector(c, healthy)
        y = Cm @ x
        inputs.theta_ref_rad = 0.0
        inputs.position_m[:] = 0.0
        inputs.force_N[:] = 0.0
        for k, n in enumerate(active):
            inputs.position_m[n] = y[2 * k]
            inputs.force_N[n] = y[2 * k + 1]
        inputs.rudder_angle_rad = np.nan
        inputs.rudder_rate_rad_s = np.nan
        inputs.pressure_Pa[:] = np.nan
        inputs.spool_m[:] = np.nan
        inputs.healthy[:] = healthy
        out = law.step(inputs)
        u = out.current_A[list(active)] / unit
        c_next = law.state_vector() / unit
        if j < n_x:
            U_x[:, j] = u
            C_x[:, j] = c_next
        else:
            U_c[:, j - n_x] = u
            C_c[:, j - n_x] = c_next
    return A_p, B_p, U_x, U_c, C_x, C_c


def _closed_loop(blocks: tuple[FloatArray, ...], alpha: float, delay: int = 0) -> FloatArray:
    A_p, B_p, U_x, U_c, C_x, C_c = blocks
    if delay == 0:
        top = np.hstack([A_p + alpha * B_p @ U_x, alpha * B_p @ U_c])
        bottom = np.hstack([C_x, C_c])
        return np.vstack([top, bottom])
    # One period of transport delay: the plant integrates the previous tick's command, kept as state.
    n_x, n_c, n_u = A_p.shape[0], C_c.shape[0], U_x.shape[0]
    return np.block([
        [A_p, np.zeros((n_x, n_c)), alpha * B_p],
        [C_x, C_c, np.zeros((n_c, n_u))],
        [U_x, U_c, np.zeros((n_u, n_u))],
    ])


def _spectral_radius(blocks: tuple[FloatArray, ...], alpha: float, delay: int = 0) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(_closed_loop(blocks, alpha, delay)))))


def check_coupled(
    design: ControllerDesign,
    law_name: str,
    active: tuple[int, ...] = (0, 1, 2),
    *,
    plant_params: RigParameters | None = None,
    label: str = "nominal",
) -> CoupledCheck:
    """Eigenvalues and margins of the coupled closed loop for the healthy channels ``active``.

    Parameters
    ----------
    design : ControllerDesign
        The design (built with or without ``check``).
    law_name : str
        Law whose linear part is analysed.
    active : tuple of int
        Healthy channels (0-based); the others are detached from the rudder.
    plant_params : RigParameters, optional
        Plant linearisation to close the loop on (default: the design's parameters).
    label : str
        Name of the operating point, kept in the result.
    """
    blocks = closed_loop_blocks(design, law_name, tuple(active), plant_params)
    delay = design.settings.transport_delay_ticks
    eig = np.asarray(np.linalg.eigvals(_closed_loop(blocks, 1.0, delay)), dtype=complex)
    radius = float(np.max(np.abs(eig)))
    slowest = float(np.log(max(radius, 1e-300)) / design.period_s)

    def stable(alpha: float) -> bool:
        return _spectral_radius(blocks, alpha, delay) < 1.0

    low, high = 1.0, 1.0
    if radius < 1.0:
        low = _edge(stable, 1.0, 0.05)
        high = _edge(stable, 1.0, 20.0)
    return CoupledCheck(
        active=tuple(active),
        eigenvalues_z=eig,
        slowest_rad_s=slowest,
        gain_margin_low=low,
        gain_margin_high=high,
        period_s=design.period_s,
        operating_point=label,
    )


def _edge(stable: object, inside: float, outside: float, iterations: int = 12) -> float:
    """Bisect (geometrically) for the stability edge between ``inside`` and ``outside``."""
    assert callable(stable)
    if stable(outside):
        return outside
    a, b = inside, outside
    for _ in range(iterations):
        mid = float(np.sqrt(a * b))
        if stable(mid):
            a = mid
        else:
            b = mid
    return a
