"""The command latency in the design: the delayed discretisation, the coupled check, the settings.

The rig applies a command a fixed latency after the feedback sample it was computed from
(``hil.params.DEFAULT_COMMAND_LATENCY_S``); the coupled check models that delay exactly, as
an augmented discrete model. Here: the discrete model against a fine-step simulation of the
delayed continuous system, latency 0 and one period against the undelayed and the one-tick
models, and the settings' refusals.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from hil.control.check import closed_loop_blocks, closed_loop_matrix
from hil.control.design import build_design
from hil.control.model import coupled_model, delayed_zoh, zoh
from hil.control.registry import design_law, law_factory, settings_for_law
from hil.control.settings import ControllerSettings, SettingsError
from hil.params import DEFAULT_COMMAND_LATENCY_S, RigParameters

PARAMS = RigParameters.paper()
T = 1e-3


def _fine_simulation(A: np.ndarray, B: np.ndarray, u: np.ndarray, latency_s: float, fine_s: float) -> np.ndarray:
    """States at every period of ``x' = A x + B u(t - L)`` (``u`` held per period), by exact fine steps."""
    n_fine = round(T / fine_s)
    delay_fine = round(latency_s / fine_s)
    # Exact steps of the augmented matrix exponential, independent of delayed_zoh's split.
    n, m = A.shape[0], B.shape[1]
    E = scipy.linalg.expm(np.block([[A, B], [np.zeros((m, n + m))]]) * fine_s)
    Phi, Gam = E[:n, :n], E[:n, n:]
    x = np.zeros(A.shape[0])
    out = [x.copy()]
    for k in range(u.shape[0]):
        for j in range(n_fine):
            fine_index = k * n_fine + j - delay_fine  # the fine step whose command acts now
            cmd = u[fine_index // n_fine] if fine_index >= 0 else np.zeros(B.shape[1])
            x = Phi @ x + Gam @ cmd
        out.append(x.copy())
    return np.array(out)


def _discrete_recursion(A: np.ndarray, B: np.ndarray, u: np.ndarray, latency_s: float) -> np.ndarray:
    plant = delayed_zoh(A, B, T, latency_s)
    d = plant.whole_periods
    x = np.zeros(A.shape[0])
    out = [x.copy()]
    zero = np.zeros(B.shape[1])
    for k in range(u.shape[0]):
        now = u[k - d] if k - d >= 0 else zero
        prev = u[k - d - 1] if k - d - 1 >= 0 else zero
        x = plant.A_d @ x + plant.B_now @ now + plant.B_prev @ prev
        out.append(x.copy())
    return np.array(out)


@pytest.mark.parametrize("latency_s", [0.0, 100e-6, DEFAULT_COMMAND_LATENCY_S, 700e-6, T, 1.3e-3, 2.5e-3])
def test_delayed_discretisation_matches_a_fine_simulation_of_the_delayed_plant(latency_s: float) -> None:
    cm = coupled_model(PARAMS)
    rng = np.random.default_rng(3)
    u = rng.uniform(-0.1, 0.1, size=(40, 3))
    fine = _fine_simulation(cm.A, cm.B, u, latency_s, fine_s=T / 100)
    discrete = _discrete_recursion(cm.A, cm.B, u, latency_s)
    scale = np.max(np.abs(fine), axis=0) + 1e-30
    assert np.max(np.abs(discrete - fine) / scale) < 1e-8
    # and the latency matters: the undelayed model is far off
    if latency_s > 0.0:
        undelayed = _discrete_recursion(cm.A, cm.B, u, 0.0)
        assert np.max(np.abs(undelayed - fine) / scale) > 1e-3


def test_delay_layout() -> None:
    cm = coupled_model(PARAMS)
    assert delayed_zoh(cm.A, cm.B, T, 0.0).delay_states == 0
    assert delayed_zoh(cm.A, cm.B, T, 300e-6).delay_states == 1
    p = delayed_zoh(cm.A, cm.B, T, T)
    assert (p.whole_periods, p.fraction_s, p.delay_states) == (1, 0.0, 1)
    p = delayed_zoh(cm.A, cm.B, T, 2.3e-3)
    assert p.whole_periods == 2 and p.fraction_s == pytest.approx(0.3e-3) and p.delay_states == 3
    # the two parts of the period add up to the ZOH over the whole period
    _, B_d = zoh(cm.A, cm.B, T)
    q = delayed_zoh(cm.A, cm.B, T, 0.4e-3)
    np.testing.assert_allclose(q.B_now + q.B_prev, B_d, rtol=1e-12, atol=1e-14 * np.max(np.abs(B_d)))
    with pytest.raises(ValueError, match="latency_s"):
        delayed_zoh(cm.A, cm.B, T, -1e-4)
    with pytest.raises(ValueError, match="latency_s"):
        delayed_zoh(cm.A, cm.B, T, math.nan)


def _old_models(blocks: tuple[np.ndarray, ...], delay: int) -> np.ndarray:
    """The check's closed loop before the latency model: no delay, or the previous tick's command."""
    A_p, B_p, U_x, U_c, C_x, C_c = blocks
    if delay == 0:
        return np.vstack([np.hstack([A_p + B_p @ U_x, B_p @ U_c]), np.hstack([C_x, C_c])])
    n_x, n_c, n_u = A_p.shape[0], C_c.shape[0], U_x.shape[0]
    return np.block(
        [
            [A_p, np.zeros((n_x, n_c)), B_p],
            [C_x, C_c, np.zeros((n_c, n_u))],
            [U_x, U_c, np.zeros((n_u, n_u))],
        ]
    )


@pytest.mark.parametrize(("latency_s", "ticks"), [(0.0, 0), (T, 1)])
def test_latency_zero_and_one_period_are_the_old_models(latency_s: float, ticks: int) -> None:
    settings = settings_for_law("deflection", {"command_latency_s": latency_s})
    design = build_design(PARAMS, T, settings)
    blocks = closed_loop_blocks(design, law_factory("deflection"), (0, 1, 2))
    A_p, B_p = zoh(coupled_model(PARAMS).A, coupled_model(PARAMS).B, T)
    old = _old_models((A_p, B_p, blocks.U_x, blocks.U_c, blocks.C_x, blocks.C_c), ticks)
    new = closed_loop_matrix(blocks)
    assert new.shape == old.shape
    np.testing.assert_allclose(new, old, rtol=1e-12, atol=1e-12 * np.max(np.abs(old)))


def test_latency_is_checked_not_ignored() -> None:
    # k_deflection 500 passes at the rig's 300 us but not with a whole period of delay
    ok = design_law("deflection", PARAMS, T, settings_for_law("deflection")).design
    assert ok.settings.command_latency_s == DEFAULT_COMMAND_LATENCY_S
    from hil.control.design import DesignError

    with pytest.raises(DesignError, match="coupled closed loop of law 'deflection'"):
        design_law("deflection", PARAMS, T, settings_for_law("deflection", {"command_latency_s": T}))
    # the closed loop grows by one delay state per channel
    n_0 = closed_loop_matrix(
        closed_loop_blocks(
            build_design(PARAMS, T, settings_for_law("none", {"command_latency_s": 0.0})),
            law_factory("none"),
            (0, 1, 2),
        )
    ).shape[0]
    n_l = closed_loop_matrix(closed_loop_blocks(build_design(PARAMS, T), law_factory("none"), (0, 1, 2))).shape[0]
    assert n_l == n_0 + 3


@pytest.mark.parametrize(
    ("value", "match"),
    [
        ("-1e-4", r"command_latency_s must be in \[0, 0.1\] s"),
        ("nan", "command_latency_s must be a finite number"),
        ("inf", "command_latency_s must be a finite number"),
        ("1", r"command_latency_s must be in \[0, 0.1\] s, got 1.0 \(a latency in seconds"),
        ("3 ticks", "controller setting command_latency_s"),
    ],
)
def test_bad_latencies_are_refused_with_a_clear_error(value: str, match: str) -> None:
    with pytest.raises(SettingsError, match=match):
        ControllerSettings().with_overrides({"command_latency_s": value})


def test_the_old_setting_is_gone_with_a_clear_error() -> None:
    with pytest.raises(SettingsError, match="unknown controller setting 'transport_delay_ticks'"):
        settings_for_law("paper", {"transport_delay_ticks": "1"})


def test_gain_margin_is_required() -> None:
    from hil.control.design import DesignError

    with pytest.raises(DesignError, match="too little actuator-gain margin"):
        design_law("paper-diag", PARAMS, T, settings_for_law("paper-diag", {"k_per_state": "0,0,600,0,0,0"}))
    with pytest.raises(SettingsError, match="min_gain_margin"):
        ControllerSettings(min_gain_margin=0.9)
