"""Every gain and pole of the controller, in one frozen dataclass.

Overrides come as ``key=value`` strings (``hil sim --set k_s=10``) or as a
``dict`` (a scenario's ``[controller]`` table) and are converted by field type.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from hil.params import DEFAULT_COMMAND_LATENCY_S


class SettingsError(ValueError):
    """An unknown key or an invalid value in controller settings."""


READINGS = ("explicit", "literal")

MAX_COMMAND_LATENCY_S = 0.1
"""Largest command latency [s] the settings accept (the check adds one delay state per period)."""

REFERENCE_PERIOD_S = 1e-3
"""Control period [s] the gains are specified for (see :meth:`ControllerSettings.for_period`)."""


@dataclass(frozen=True)
class ControllerSettings:
    """Controller design settings (SI).

    Attributes
    ----------
    current_limit_A : float
        Servo current limit [A]; commands are saturated to +/- this.
    integrator_pole_rad_s : float
        Where the piston-integrator pole (open loop 0) is placed [rad/s].
    spool_pole_rad_s : float
        Where the spool pole (open loop ``-1/tau``) is placed [rad/s].  The
        hydraulic and structural pairs stay at their open-loop places.
    observer_poles_rad_s : tuple of complex
        The six observer poles (of ``A - G C``) in the s-plane [rad/s].
    q_diag : tuple of float
        Diagonal of ``Q`` (scaled states, order theta, theta_dot, x, x_dot, p, spool)
        in the Lyapunov equation (13); all > 0.
    k_s : float
        Synchronisation coefficient ``k`` of (9), the same for every state, >= 0.
    k_per_state : tuple of float
        ``k = diag(k_per_state)`` (6 values, state order) instead of ``k_s I``; empty
        means ``k_s`` for all states.  The paper's ``k`` is a diagonal matrix.
    k_deflection : float
        Extra synchronisation coefficient on the attachment deflection ``x - r theta``
        (``= F / K``): adds ``k_deflection (Delta x - r Delta theta)`` to the ``x`` row
        of ``k``, making ``k`` a (non-diagonal) matrix. Unlike ``k`` on ``x`` alone it is
        blind to a position-sensor bias (the bias cancels in ``x - r theta``).
    h : float
        Switching gain ``h`` [A]; ignored when ``h_from_bound`` is true.
    h_from_bound : bool
        Use ``h = ||B_m^+|| sup ||rho_n||`` (scaled) from the channel parameter spread.
    boundary_layer : float
        Width ``phi`` of the saturation replacing ``sign`` (dimensionless, on the
        normalised switching variable); 0 means the pure ``sign``.
    reference_tau_s : float
        Time constant [s] of the first-order prefilter on the commanded angle
        (0: none). It shapes the program signal ``g`` and the reference model input.
    reading : str
        ``"explicit"``: ``u_n = g - K x_n + z_n``; ``"literal"``: ``u_n = g + z_n`` (14).
    kp_force : float
        Force-equalisation proportional gain [A/N] on ``F_n - mean(F)``.
    ki_force : float
        Force-equalisation integral gain [A/(N s)].
    stability_margin_rad_s : float
        Required margin: every coupled closed-loop pole must have
        ``log|z| / T <= -stability_margin_rad_s``.
    min_gain_margin : float
        Required actuator-gain margin: every coupled loop must stay stable for a common
        factor on the plant input anywhere in ``[1 / min_gain_margin, min_gain_margin]``
        (>= 1; 1 requires nothing). The default 1.2 covers the valve-gain tolerance of
        the Monte Carlo (+/- 10 %) with room.
    period_scaling : bool
        Adapt the settings to the control period (:meth:`for_period`, applied by
        :func:`hil.control.design.build_design`): the gains above are then the values
        for :data:`REFERENCE_PERIOD_S` (1 ms). False: every value is used as given.
    lqr_angle_weight, lqr_spread_weight, lqr_state_weight : float
        Law ``lqr`` (:mod:`hil.control.lqr`): weights of the discrete LQR cost per tick on the
        scaled rudder-angle error, the scaled channel force differences ``F_n - mean(F)``
        and every scaled state; the scaled current has weight 1. All >= 0, angle > 0.
    lqr_process_noise : float
        Law ``lqr``: process-noise intensity (scaled states) of the steady-state Kalman
        estimator against unit measurement noise (scaled outputs), > 0; larger is faster.
    lqr_disturbance_noise : float
        Law ``lqr``: intensity of the random walk of each channel's flow offset (scaled by
        the spool envelope) in the estimator, > 0; larger follows a mismatch faster.
    observer_max_sT : float
        With ``period_scaling``, the largest ``|Re s| T`` and ``|Im s| T`` any observer
        pole may have (dimensionless; 3 keeps ``|z| >= exp(-3) = 0.05`` and the pole
        below 95 % of the Nyquist frequency ``pi / T``); faster sets are shrunk by one
        common factor. Must be in (0, pi).
    """

    current_limit_A: float = 0.5
    integrator_pole_rad_s: float = -30.0
    spool_pole_rad_s: float = -150.0
    observer_poles_rad_s: tuple[complex, ...] = (
        -800.0,
        -900.0,
        complex(-1000.0, 1000.0),
        complex(-1000.0, -1000.0),
        complex(-1500.0, 1500.0),
        complex(-1500.0, -1500.0),
    )
    q_diag: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    k_s: float = 0.0
    k_per_state: tuple[float, ...] = ()
    k_deflection: float = 0.0
    h: float = 0.005
    h_from_bound: bool = False
    boundary_layer: float = 0.01
    reference_tau_s: float = 0.02
    reading: str = "explicit"
    kp_force: float = 1e-5
    ki_force: float = 5e-4
    stability_margin_rad_s: float = 5.0
    min_gain_margin: float = 1.2
    period_scaling: bool = True
    observer_max_sT: float = 3.0
    lqr_angle_weight: float = 3.0
    lqr_spread_weight: float = 100.0
    lqr_state_weight: float = 1e-3
    lqr_process_noise: float = 1.0
    lqr_disturbance_noise: float = 1e5
    command_latency_s: float = DEFAULT_COMMAND_LATENCY_S
    """Time from a feedback sample to the command computed from it acting at the plant [s]: the
    coupled check models it exactly (:mod:`hil.control.check`), the ``lqr`` law's estimator too.
    The default is the rig's (:data:`hil.params.DEFAULT_COMMAND_LATENCY_S`), in realtime,
    lockstep and ``hil sim`` alike; one control period is the old "apply at the next tick"."""

    def __post_init__(self) -> None:
        latency = self.command_latency_s
        if isinstance(latency, bool) or not isinstance(latency, (int, float)) or not math.isfinite(latency):
            raise SettingsError(f"command_latency_s must be a finite number of seconds, got {latency!r}")
        if not 0.0 <= latency <= MAX_COMMAND_LATENCY_S:
            raise SettingsError(
                f"command_latency_s must be in [0, {MAX_COMMAND_LATENCY_S:g}] s, got {latency!r} "
                "(a latency in seconds, not in ticks or substeps)"
            )
        if not self.current_limit_A > 0.0:
            raise SettingsError(f"current_limit_A must be > 0, got {self.current_limit_A}")
        for name in ("integrator_pole_rad_s", "spool_pole_rad_s"):
            if not getattr(self, name) < 0.0:
                raise SettingsError(f"{name} must be < 0 (a stable pole), got {getattr(self, name)}")
        if len(self.observer_poles_rad_s) != 6:
            raise SettingsError(f"observer_poles_rad_s needs 6 poles, got {len(self.observer_poles_rad_s)}")
        if any(complex(p).real >= 0.0 for p in self.observer_poles_rad_s):
            raise SettingsError(f"observer poles must be stable: {self.observer_poles_rad_s}")
        if len(self.q_diag) != 6 or not all(q > 0.0 for q in self.q_diag):
            raise SettingsError(f"q_diag needs 6 values > 0, got {self.q_diag}")
        for name in (
            "k_s",
            "k_deflection",
            "h",
            "boundary_layer",
            "kp_force",
            "ki_force",
            "stability_margin_rad_s",
            "lqr_spread_weight",
            "lqr_state_weight",
        ):
            if not getattr(self, name) >= 0.0:
                raise SettingsError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not self.min_gain_margin >= 1.0:
            raise SettingsError(f"min_gain_margin must be >= 1, got {self.min_gain_margin}")
        for name in ("lqr_angle_weight", "lqr_process_noise", "lqr_disturbance_noise"):
            if not getattr(self, name) > 0.0:
                raise SettingsError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.k_per_state and (len(self.k_per_state) != 6 or min(self.k_per_state) < 0.0):
            raise SettingsError(f"k_per_state needs 6 values >= 0 (or none), got {self.k_per_state}")
        if not self.reference_tau_s >= 0.0:
            raise SettingsError(f"reference_tau_s must be >= 0, got {self.reference_tau_s}")
        if self.reading not in READINGS:
            raise SettingsError(f"reading must be one of {READINGS}, got {self.reading!r}")
        if not 0.0 < self.observer_max_sT < math.pi:
            raise SettingsError(f"observer_max_sT must be in (0, pi), got {self.observer_max_sT}")

    def for_period(self, period_s: float) -> ControllerSettings:
        """The settings as used at control period ``period_s`` [s].

        With ``period_scaling`` false, or at periods up to :data:`REFERENCE_PERIOD_S` with
        the observer poles within ``observer_max_sT``, this is ``self``. Otherwise:

        * the observer poles are multiplied by one common factor
          ``min(1, observer_max_sT / (T max |Re s|), observer_max_sT / (T max |Im s|))``
          (same pattern, slower; ``z = exp(s T)`` stays away from 0 and inside the Nyquist band);
        * the per-tick loop gains ``k_deflection``, ``k_per_state``, ``kp_force`` and ``ki_force`` are
          multiplied by ``min(1, REFERENCE_PERIOD_S / T)``: what one tick's correction does
          to the fast force-fight modes grows with ``T`` (the flow acts for a whole period).

        The returned copy has ``period_scaling = False`` (its values are literal).

        Raises
        ------
        SettingsError
            If ``period_s`` is not > 0.
        """
        if not period_s > 0.0:
            raise SettingsError(f"control period must be > 0 s, got {period_s}")
        if not self.period_scaling:
            return self
        poles = [complex(p) for p in self.observer_poles_rad_s]
        fastest_re = max(abs(p.real) for p in poles) * period_s
        fastest_im = max(abs(p.imag) for p in poles) * period_s
        pole_factor = min(1.0, self.observer_max_sT / fastest_re)
        if fastest_im > 0.0:
            pole_factor = min(pole_factor, self.observer_max_sT / fastest_im)
        gain_factor = min(1.0, REFERENCE_PERIOD_S / period_s)
        if pole_factor == 1.0 and gain_factor == 1.0:
            return self
        return dataclasses.replace(
            self,
            observer_poles_rad_s=tuple(p * pole_factor for p in poles),
            k_deflection=self.k_deflection * gain_factor,
            k_per_state=tuple(k * gain_factor for k in self.k_per_state),
            kp_force=self.kp_force * gain_factor,
            ki_force=self.ki_force * gain_factor,
            period_scaling=False,
        )

    def sync_matrix(self, lever_arm_m: float) -> list[list[float]]:
        """The synchronisation matrix ``k`` (6 x 6): ``diag(sync_coefficients())`` plus the deflection term."""
        k = [[0.0] * 6 for _ in range(6)]
        for i, value in enumerate(self.sync_coefficients()):
            k[i][i] = value
        k[2][2] += self.k_deflection
        k[2][0] -= self.k_deflection * lever_arm_m
        return k

    def sync_coefficients(self) -> tuple[float, ...]:
        """Diagonal of the synchronisation matrix ``k`` (6 values)."""
        return self.k_per_state if self.k_per_state else (self.k_s,) * 6

    def with_overrides(self, overrides: Mapping[str, Any]) -> ControllerSettings:
        """Return a copy with ``overrides`` applied (values may be strings)."""
        types = {f.name: f.type for f in dataclasses.fields(self)}
        changes: dict[str, Any] = {}
        for key, raw in overrides.items():
            if key not in types:
                raise SettingsError(f"unknown controller setting {key!r}; known: {', '.join(sorted(types))}")
            changes[key] = _convert(key, str(types[key]), raw)
        return dataclasses.replace(self, **changes)


def _convert(key: str, type_name: str, raw: Any) -> Any:
    try:
        if type_name == "bool":
            if isinstance(raw, bool):
                return raw
            text = str(raw).strip().lower()
            if text in ("1", "true", "yes", "on"):
                return True
            if text in ("0", "false", "no", "off"):
                return False
            raise ValueError(f"not a boolean: {raw!r}")
        if type_name == "float":
            return float(raw)
        if type_name == "int":
            value = float(raw)
            if value != int(value):
                raise ValueError(f"not an integer: {raw!r}")
            return int(value)
        if type_name == "str":
            return str(raw)
        if type_name.startswith("tuple[float"):
            items = raw if isinstance(raw, (list, tuple)) else [p for p in str(raw).split(",") if p.strip()]
            return tuple(float(p) for p in items)
        if type_name.startswith("tuple"):
            items = raw if isinstance(raw, (list, tuple)) else str(raw).split(",")
            return tuple(complex(str(p).replace(" ", "")) if isinstance(p, str) else complex(p) for p in items)
    except ValueError as exc:
        raise SettingsError(f"controller setting {key}: {exc}") from exc
    raise SettingsError(f"controller setting {key}: unsupported type {type_name}")


def parse_assignments(items: list[str] | None) -> dict[str, str]:
    """Parse ``["k_s=10", "h=0.1"]`` into a dict; raise :class:`SettingsError` on a bad item."""
    result: dict[str, str] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise SettingsError(f"--set expects key=value, got {item!r}")
        result[key.strip()] = value.strip()
    return result
