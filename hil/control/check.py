"""The coupled closed-loop check: the law as implemented, on the three-channel plant.

:func:`check_coupled` builds the linear part of the *implemented* closed loop (coupled
plant with each channel's own ``K_Qx`` + three observers + reference model + law
integrators) by probing a law's ``step()`` with small state vectors, and returns its
eigenvalues; :func:`check_design` runs it for every subset of healthy channels at every
operating point and refuses (:class:`~hil.control.design.DesignError`) a design whose
coupled loop is unstable or lacks the required margin.

The law comes from a factory (``design -> law``), so this module depends on the law's
interface, not on the registry of names: :func:`hil.control.registry.design_law` passes
the factory of the law it will run, which is how the checked law and the running law
are the same.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from hil.arrays import FloatArray
from hil.control.design import ControllerDesign, CoupledCheck, DesignError
from hil.control.laws import ControlLaw
from hil.control.model import DelayedZoh, coupled_model, delayed_zoh
from hil.params import N_CHANNELS, RigParameters

LawFactory = Callable[[ControllerDesign], ControlLaw]
"""Builds the law to check (or to run) on a design."""


def check_design(design: ControllerDesign, law_factory: LawFactory) -> tuple[CoupledCheck, ...]:
    """Check the coupled loop of the law from ``law_factory`` for every healthy subset and operating point.

    Parameters
    ----------
    design : ControllerDesign
        The design to check (from :func:`hil.control.design.build_design`).
    law_factory : callable
        ``design -> ControlLaw``: the law whose linear part is checked.

    Returns
    -------
    tuple of CoupledCheck
        One per operating point and set of healthy channels, all channels first.

    Raises
    ------
    DesignError
        If any coupled loop is unstable, slower than ``settings.stability_margin_rad_s``, or
        loses stability for an actuator-gain factor within ``settings.min_gain_margin``.
    """
    law_name = law_factory(design).name
    margin = design.settings.stability_margin_rad_s
    gain_margin = design.settings.min_gain_margin
    checks = []
    for point, plant_params in operating_points(design.params).items():
        for m in range(N_CHANNELS, 0, -1):
            for active in itertools.combinations(range(N_CHANNELS), m):
                result = check_coupled(design, law_factory, active, plant_params=plant_params, label=point)
                checks.append(result)
                if not result.slowest_rad_s <= -margin:
                    raise DesignError(
                        f"coupled closed loop of law {law_name!r} with healthy channels "
                        f"{[a + 1 for a in active]} at the {point} operating point is "
                        f"{'unstable' if result.slowest_rad_s >= 0 else 'too slow'}: "
                        f"slowest pole log|z|/T = {result.slowest_rad_s:.1f} 1/s "
                        f"(required <= {-margin:.1f})"
                    )
                if not (result.gain_margin_high >= gain_margin and result.gain_margin_low <= 1.0 / gain_margin):
                    raise DesignError(
                        f"coupled closed loop of law {law_name!r} with healthy channels "
                        f"{[a + 1 for a in active]} at the {point} operating point has too little "
                        f"actuator-gain margin: stable for a plant-input factor in "
                        f"[{result.gain_margin_low:.3g}, {result.gain_margin_high:.3g}] "
                        f"(required [{1.0 / gain_margin:.3g}, {gain_margin:.3g}])"
                    )
    return tuple(checks)


def operating_points(params: RigParameters) -> dict[str, RigParameters]:
    """Plant linearisations the coupled check covers.

    ``"nominal"``: each channel's ``K_QP`` as given; ``"valve-null"``: ``K_QP = 0``,
    the slope of the square-root orifice law at zero spool, where the plant has the
    least damping (the loop ends there after every move).
    """
    null = RigParameters(channels=tuple(dataclasses.replace(c, kqp=0.0) for c in params.channels), rudder=params.rudder)
    return {"nominal": params, "valve-null": null}


class LoopBlocks(NamedTuple):
    """The linear maps of one coupled loop (see :func:`closed_loop_blocks`)."""

    plant: DelayedZoh
    U_x: FloatArray
    U_c: FloatArray
    C_x: FloatArray
    C_c: FloatArray


def closed_loop_blocks(
    design: ControllerDesign,
    law_factory: LawFactory,
    active: tuple[int, ...],
    plant_params: RigParameters | None = None,
) -> LoopBlocks:
    """Linear maps of the implemented loop, found by probing the law's ``step()``.

    Plant: the coupled model discretised with the design's command latency
    (:func:`hil.control.model.delayed_zoh`); law current ``u = U_x x + U_c c``; law state
    ``c' = C_x x + C_c c`` (``c`` = the law's state vector, see ``ControlLaw.state_vector``).
    Amplitudes are small so saturations and the boundary layer stay linear; a pure ``sign``
    switching term (``boundary_layer = 0``) has no linear part and is left out.
    """
    params = plant_params if plant_params is not None else design.params
    cm = coupled_model(params, active)
    plant = delayed_zoh(cm.A, cm.B, design.period_s, design.settings.command_latency_s)
    A_p = plant.A_d
    Cm = cm.measurement_matrix(params)
    law = law_factory(design)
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
    return LoopBlocks(plant, U_x, U_c, C_x, C_c)


def closed_loop_matrix(blocks: LoopBlocks, alpha: float = 1.0) -> FloatArray:
    """The closed loop's transition matrix on ``[x; c; u_{k-1}; ...; u_{k-n}]``.

    ``n`` = :attr:`DelayedZoh.delay_states`. The plant integrates ``alpha (B_now u_{k-d} +
    B_prev u_{k-d-1})`` (``alpha``: a common actuator-gain factor); ``u_k = U_x x + U_c c``;
    the delay line shifts by one each tick. Latency 0 is the undelayed loop, one period the
    plant integrating the previous tick's command.
    """
    plant, U_x, U_c, C_x, C_c = blocks
    n_x, n_c, n_u = plant.A_d.shape[0], C_c.shape[0], U_x.shape[0]
    d, n_d = plant.whole_periods, plant.delay_states
    n = n_x + n_c + n_u * n_d
    # Row maps of u_{k-j} on the augmented state: j = 0 is the law, j >= 1 the delay line.
    now = np.zeros((n_u, n))
    now[:, :n_x] = U_x
    now[:, n_x : n_x + n_c] = U_c

    def past(j: int) -> FloatArray:
        if j == 0:
            return now
        sel = np.zeros((n_u, n))
        start = n_x + n_c + n_u * (j - 1)
        sel[:, start : start + n_u] = np.eye(n_u)
        return sel

    M = np.zeros((n, n))
    M[:n_x, :n_x] = plant.A_d
    M[:n_x] += alpha * plant.B_now @ past(d)
    if plant.fraction_s > 0.0:
        M[:n_x] += alpha * plant.B_prev @ past(d + 1)
    M[n_x : n_x + n_c, :n_x] = C_x
    M[n_x : n_x + n_c, n_x : n_x + n_c] = C_c
    for j in range(n_d):
        M[n_x + n_c + n_u * j : n_x + n_c + n_u * (j + 1)] = past(j)
    return M


def _spectral_radius(blocks: LoopBlocks, alpha: float) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(blocks, alpha)))))


def check_coupled(
    design: ControllerDesign,
    law_factory: LawFactory,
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
    law_factory : callable
        ``design -> ControlLaw``: the law whose linear part is analysed.
    active : tuple of int
        Healthy channels (0-based); the others are detached from the rudder.
    plant_params : RigParameters, optional
        Plant linearisation to close the loop on (default: the design's parameters).
    label : str
        Name of the operating point, kept in the result.
    """
    blocks = closed_loop_blocks(design, law_factory, tuple(active), plant_params)
    eig = np.asarray(np.linalg.eigvals(closed_loop_matrix(blocks, 1.0)), dtype=complex)
    radius = float(np.max(np.abs(eig)))
    slowest = float(np.log(max(radius, 1e-300)) / design.period_s)

    def stable(alpha: float) -> bool:
        return _spectral_radius(blocks, alpha) < 1.0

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
