"""``hil design``: print the controller design and refuse one that is unstable when coupled."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

import numpy as np

from hil.cli.common import LAW_NAMES

if TYPE_CHECKING:
    from hil.control.design import ControllerDesign


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "design",
        help="design the controller, check the coupled loop, print poles/gains/P/margins",
        description="Design the controller for a scenario and check the coupled three-channel closed loop. "
        "Exits 2 (with the reason) when the design is refused.",
    )
    parser.add_argument("--scenario", default="paper", help="packaged scenario name or TOML path (default: paper)")
    parser.add_argument("--law", default="paper", choices=LAW_NAMES, help="law whose coupled loop is checked")
    parser.add_argument("--period", type=float, default=None, help="control period [s] (default: the scenario's)")
    parser.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a controller setting")
    parser.add_argument(
        "--save",
        type=Path,
        default=None,
        metavar="FILE",
        help="also save the checked design (npz + JSON metadata) for `hil controller --design FILE`; "
        "the design is checked for --set command_latency_s=... (default: the rig's latency, every mode)",
    )
    parser.set_defaults(func=run)


def _fmt_poles(poles: np.ndarray) -> str:
    return ", ".join(f"{p.real:.1f}{p.imag:+.1f}j" if abs(p.imag) > 1e-9 else f"{p.real:.1f}" for p in poles)


def print_design(design: ControllerDesign, out: TextIO | None = None) -> None:
    """Write the design report to ``out`` (stdout by default)."""
    from hil.control.model import STATE_NAMES, STATE_UNITS

    stream = out if out is not None else sys.stdout
    w = stream.write
    st = design.settings
    w(f"law {design.law_name}, control period {design.period_s * 1e3:.3f} ms, current limit {st.current_limit_A} A\n")
    w(
        f"switching gain h = {design.h_A:.4g} A (bound ||B_m^+|| sup||rho|| = {design.for_n(3).h_bound_A:.3g} A), "
        f"boundary layer {st.boundary_layer}, reading {st.reading}\n"
    )
    w(
        f"sync coefficients k = diag({', '.join(f'{k:g}' for k in st.sync_coefficients())}) "
        f"+ {st.k_deflection:g} on the deflection (x - r theta), "
        f"force-eq kp = {st.kp_force:g} A/N, ki = {st.ki_force:g} A/(N s), prefilter {st.reference_tau_s:g} s\n"
    )
    w(
        f"command latency {st.command_latency_s * 1e6:g} us (the coupled check's plant applies each command "
        "that long after its sample)\n"
    )
    if design.law_name == "lqr":
        w(
            f"lqr weights: angle {st.lqr_angle_weight:g}, force spread {st.lqr_spread_weight:g}, "
            f"states {st.lqr_state_weight:g}; estimator process noise {st.lqr_process_noise:g}, "
            f"flow-offset noise {st.lqr_disturbance_noise:g}\n"
        )
    for n, d in sorted(design.by_n_active.items(), reverse=True):
        w(f"\n== per-channel model (7), N_active = {n} (J_r/{n}, b_r/{n}) ==\n")
        w(f"open-loop poles [rad/s]: {_fmt_poles(np.linalg.eigvals(d.model.A))}\n")
        w(f"modal poles A_M [rad/s]: {_fmt_poles(d.modal_poles)}\n")
        w(
            "gain K [A per unit]: "
            + ", ".join(f"{name} {k:.4g} A/{unit}" for name, unit, k in zip(STATE_NAMES, STATE_UNITS, d.K, strict=True))
            + "\n"
        )
        w(f"feed-forward g/theta_ref = {d.feedforward_A_per_rad:.4g} A/rad\n")
        w(f"observer poles [rad/s]: {_fmt_poles(d.observer_poles)}\n")
        w(f"observer |z| = {', '.join(f'{abs(z):.3f}' for z in np.exp(d.observer_poles * design.period_s))}\n")
        w(f"P (scaled) eigenvalues: {', '.join(f'{e:.4g}' for e in np.linalg.eigvalsh(d.P_scaled))}\n")
        w(
            "switching direction B_m^T P (scaled, normalised): "
            + ", ".join(f"{v:.3f}" for v in d.switching_direction * d.model.state_scale)
            + "\n"
        )
    w("\n== coupled closed loop (plant 2+4m states + observers + reference + law) ==\n")
    for c in design.coupled:
        w(
            f"[{c.operating_point:10s}] healthy {[a + 1 for a in c.active]}: slowest log|z|/T = "
            f"{c.slowest_rad_s:8.1f} 1/s, max|z| = {np.max(np.abs(c.eigenvalues_z)):.4f}, "
            f"actuator gain margin [{c.gain_margin_low:.2f}, {c.gain_margin_high:.2f}]\n"
        )
    full = next((c for c in design.coupled if c.active == (0, 1, 2) and c.operating_point == "nominal"), None)
    if full is not None:
        s = full.eigenvalues_s
        order = np.argsort(-s.real)
        w("\ncoupled eigenvalues, all healthy, nominal (log(z)/T, slowest first, rad/s):\n")
        w(_fmt_poles(s[order]) + "\n")
    w(f"\nrequired margin: every pole log|z|/T <= {-st.stability_margin_rad_s:.1f} 1/s: OK\n")


def run(args: argparse.Namespace) -> int:
    from hil.control.design import DesignError
    from hil.control.design_file import save_design
    from hil.control.registry import UnknownLawError, design_law, settings_for_law
    from hil.control.settings import SettingsError, parse_assignments
    from hil.sim import SimError, resolve_scenario

    try:
        setup = resolve_scenario(args.scenario)
        overrides = {**setup.law_settings, **parse_assignments(args.set)}
        settings = settings_for_law(args.law, overrides)
        period = args.period if args.period is not None else setup.control_period_s
        design = design_law(args.law, setup.params, period, settings).design
    except (DesignError, SettingsError, UnknownLawError, SimError) as exc:
        print(f"hil design: design refused: {exc}", file=sys.stderr)
        return 2
    print_design(design)
    if args.save is not None:
        try:
            save_design(args.save, design)
        except OSError as exc:
            print(f"hil design: --save {args.save}: {exc}", file=sys.stderr)
            return 2
        print(
            f"saved the checked design of law {args.law} to {args.save} (run it with `hil controller --design "
            f"{args.save}` and the same scenario, law, period and settings)"
        )
    return 0
