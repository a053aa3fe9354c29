"""A checked controller design saved to a file, loaded without scipy.

Designing takes scipy (pole placement, Lyapunov) and the coupled check; in the VM that
costs a minute or more per controller start. ``hil design --save FILE`` writes the
checked design once; ``hil controller --design FILE`` loads it with numpy alone.

The file is one ``.npz`` archive (no pickles): the arrays of every per-channel design
(``n<N>/<field>``) and of every coupled check (``coupled<i>/eigenvalues_z``), and a
``metadata`` member holding UTF-8 JSON: the format name and version, the law, the control
period, the settings as used at that period, a fingerprint of the rig parameters, ``h``
and the coupled checks' scalars. :func:`load_design` refuses (:class:`DesignFileError`,
one line) a file that is not complete, of another version, or made for another law,
period, settings or rig than the command line asks for: running a design checked for
something else is what the check exists to prevent.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.control.design import ChannelDesign, ControllerDesign, CoupledCheck
from hil.control.model import N_STATES, OUTPUT_NAMES, channel_model
from hil.control.settings import ControllerSettings, SettingsError
from hil.params import N_CHANNELS, RigParameters

FORMAT_NAME = "rudder-hil controller design"
FORMAT_VERSION = 2
"""Bumped whenever the members or their meaning change; a file of another version is refused.
2: the settings hold ``command_latency_s`` (for ``transport_delay_ticks``), and a law's own arrays
(``law/<name>``, the ``lqr`` gains) are members."""

_N_OUT = len(OUTPUT_NAMES)
# Array fields of ChannelDesign: shape and whether complex. The model is rebuilt from the parameters.
_ARRAYS: dict[str, tuple[tuple[int, ...], bool]] = {
    "A_d": ((N_STATES, N_STATES), False),
    "B_d": ((N_STATES,), False),
    "K": ((N_STATES,), False),
    "modal_poles": ((N_STATES,), True),
    "A_M": ((N_STATES, N_STATES), False),
    "A_Md": ((N_STATES, N_STATES), False),
    "L": ((N_STATES, _N_OUT), False),
    "M": ((N_STATES, _N_OUT), False),
    "observer_poles": ((N_STATES,), True),
    "P_scaled": ((N_STATES, N_STATES), False),
    "switching_direction": ((N_STATES,), False),
    "sync_k": ((N_STATES, N_STATES), False),
    "eta_row": ((N_STATES,), False),
}
_SCALARS: tuple[str, ...] = ("feedforward_A_per_rad", "h_bound_A", "switch_share")


class DesignFileError(ValueError):
    """A design file that cannot be run: unreadable, incomplete, another version, or made for another set-up."""


def _jsonable(value: Any) -> Any:
    if isinstance(value, complex):
        return [value.real, value.imag]
    if isinstance(value, (tuple, list)):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    return value


def settings_record(settings: ControllerSettings) -> dict[str, Any]:
    """``settings`` as JSON values (complex poles as ``[re, im]``), the form the file keeps."""
    record: dict[str, Any] = _jsonable(dataclasses.asdict(settings))
    return record


def parameters_fingerprint(params: RigParameters) -> str:
    """SHA-256 of the rig parameters (every field, exact float text) as hex."""
    text = json.dumps(_jsonable(dataclasses.asdict(params)), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def save_design(path: Path, design: ControllerDesign) -> None:
    """Write the checked ``design`` to ``path`` (replaced atomically).

    Raises
    ------
    ValueError
        If the design was not checked (no law, no coupled checks): only a checked design may run.
    """
    if design.law_name is None or not design.coupled:
        raise ValueError("only a checked design can be saved (from hil.control.registry.design_law)")
    arrays: dict[str, NDArray[Any]] = {}
    channels: dict[str, dict[str, float]] = {}
    for n, cd in sorted(design.by_n_active.items()):
        for name in _ARRAYS:
            arrays[f"n{n}/{name}"] = np.asarray(getattr(cd, name))
        channels[str(n)] = {name: float(getattr(cd, name)) for name in _SCALARS}
    coupled = []
    for i, c in enumerate(design.coupled):
        arrays[f"coupled{i}/eigenvalues_z"] = np.asarray(c.eigenvalues_z, dtype=complex)
        coupled.append(
            {
                "active": list(c.active),
                "slowest_rad_s": c.slowest_rad_s,
                "gain_margin_low": c.gain_margin_low,
                "gain_margin_high": c.gain_margin_high,
                "operating_point": c.operating_point,
            }
        )
    metadata = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "law": design.law_name,
        "period_s": design.period_s,
        "settings": settings_record(design.settings),
        "parameters_fingerprint": parameters_fingerprint(design.params),
        "h_A": design.h_A,
        "channels": channels,
        "coupled": coupled,
        "law_arrays": sorted(design.law_arrays),
    }
    for name, value in sorted(design.law_arrays.items()):
        arrays[f"law/{name}"] = np.asarray(value, dtype=float)
    arrays["metadata"] = np.frombuffer(json.dumps(metadata, indent=1).encode(), dtype=np.uint8)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)  # type: ignore[arg-type]  # numpy's stub wants the arrays positional-or-keyword
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(buffer.getvalue())
    os.replace(tmp, path)


def _differences(file_record: Mapping[str, Any], wanted: Mapping[str, Any]) -> list[str]:
    keys = sorted(set(file_record) | set(wanted))
    return [
        f"{k} (file {file_record.get(k)!r}, command line {wanted.get(k)!r})"
        for k in keys
        if file_record.get(k) != wanted.get(k)
    ]


def load_design(
    path: Path, *, law_name: str, params: RigParameters, period_s: float, settings: ControllerSettings
) -> ControllerDesign:
    """Read a design saved by :func:`save_design` and check it is the one asked for.

    Parameters
    ----------
    path : Path
        The ``.npz`` file.
    law_name : str
        The law the command line runs; the file must have been checked for it.
    params : RigParameters
        The command line's rig; its fingerprint must match the file's.
    period_s : float
        Control period [s]; must equal the file's.
    settings : ControllerSettings
        The command line's settings; as used at ``period_s`` they must equal the file's.

    Raises
    ------
    DesignFileError
        With one line saying what is wrong.
    """
    try:
        with np.load(path, allow_pickle=False) as archive:
            members = {name: archive[name] for name in archive.files}
    except (OSError, EOFError, ValueError, zipfile.BadZipFile) as exc:
        raise DesignFileError(f"{path}: not a readable design file (truncated or not an .npz archive): {exc}") from None
    meta = _metadata(path, members)
    if meta.get("format") != FORMAT_NAME:
        raise DesignFileError(f"{path}: not a controller design (format {meta.get('format')!r})")
    if meta.get("format_version") != FORMAT_VERSION:
        raise DesignFileError(
            f"{path}: format version {meta.get('format_version')!r}, this hil reads "
            f"{FORMAT_VERSION}: save the design again with `hil design --save`"
        )
    if meta.get("law") != law_name:
        raise DesignFileError(f"{path}: designed and checked for law {meta.get('law')!r}, not {law_name!r}")
    if meta.get("period_s") != period_s:
        raise DesignFileError(
            f"{path}: designed for a control period of {meta.get('period_s')!r} s, not {period_s!r} s"
        )
    try:
        used = settings.for_period(period_s)
    except SettingsError as exc:
        raise DesignFileError(f"{path}: {exc}") from None
    diff = _differences(meta.get("settings") or {}, settings_record(used))
    if diff:
        raise DesignFileError(f"{path}: settings differ from the command line's: {'; '.join(diff)}")
    if meta.get("parameters_fingerprint") != parameters_fingerprint(params):
        raise DesignFileError(
            f"{path}: designed for other rig parameters (fingerprint "
            f"{str(meta.get('parameters_fingerprint'))[:12]}, the scenario's "
            f"{parameters_fingerprint(params)[:12]})"
        )
    try:
        return _design(path, meta, members, params, period_s, used)
    except (KeyError, TypeError, ValueError) as exc:
        raise DesignFileError(f"{path}: malformed design: {exc}") from None


def _metadata(path: Path, members: Mapping[str, NDArray[Any]]) -> dict[str, Any]:
    raw = members.get("metadata")
    if raw is None or raw.dtype != np.uint8 or raw.ndim != 1:
        raise DesignFileError(f"{path}: not a controller design (no metadata member)")
    try:
        meta = json.loads(raw.tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DesignFileError(f"{path}: metadata is not JSON: {exc}") from None
    if not isinstance(meta, dict):
        raise DesignFileError(f"{path}: metadata is not a JSON object")
    return meta


def _array(members: Mapping[str, NDArray[Any]], key: str, shape: tuple[int, ...] | None, complex_: bool) -> Any:
    if key not in members:
        raise KeyError(f"member {key!r} missing")
    a = members[key]
    want = np.complex128 if complex_ else np.float64
    if a.dtype != want:
        raise ValueError(f"member {key!r} is {a.dtype}, not {np.dtype(want)}")
    if shape is not None and a.shape != shape:
        raise ValueError(f"member {key!r} has shape {a.shape}, not {shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"member {key!r} is not finite")
    return a


def _finite(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{what} must be a finite number, got {value!r}")
    return float(value)


def _design(
    path: Path,
    meta: Mapping[str, Any],
    members: Mapping[str, NDArray[Any]],
    params: RigParameters,
    period_s: float,
    settings: ControllerSettings,
) -> ControllerDesign:
    channels = meta["channels"]
    by_n: dict[int, ChannelDesign] = {}
    nominal = params.nominal_channel()
    for n in range(1, N_CHANNELS + 1):
        fields: dict[str, Any] = {
            name: _array(members, f"n{n}/{name}", shape, cplx) for name, (shape, cplx) in _ARRAYS.items()
        }
        fields.update({name: _finite(channels[str(n)][name], f"channels.{n}.{name}") for name in _SCALARS})
        model = channel_model(nominal, params.rudder, n, settings.current_limit_A)
        by_n[n] = ChannelDesign(n_active=n, model=model, **fields)
    coupled = []
    for i, c in enumerate(meta["coupled"]):
        coupled.append(
            CoupledCheck(
                active=tuple(int(a) for a in c["active"]),
                eigenvalues_z=_array(members, f"coupled{i}/eigenvalues_z", None, True),
                slowest_rad_s=_finite(c["slowest_rad_s"], f"coupled[{i}].slowest_rad_s"),
                gain_margin_low=_finite(c["gain_margin_low"], f"coupled[{i}].gain_margin_low"),
                gain_margin_high=_finite(c["gain_margin_high"], f"coupled[{i}].gain_margin_high"),
                period_s=period_s,
                operating_point=str(c["operating_point"]),
            )
        )
    if not coupled:
        raise ValueError("no coupled checks: the design was not checked")
    law_arrays = _law_arrays(meta, members, str(meta["law"]), period_s, settings)
    return ControllerDesign(
        params=params,
        period_s=period_s,
        settings=settings,
        by_n_active=by_n,
        h_A=_finite(meta["h_A"], "h_A"),
        coupled=tuple(coupled),
        law_name=str(meta["law"]),
        law_arrays=law_arrays,
    )


def _law_arrays(
    meta: Mapping[str, Any],
    members: Mapping[str, NDArray[Any]],
    law_name: str,
    period_s: float,
    settings: ControllerSettings,
) -> dict[str, NDArray[np.float64]]:
    """The law's own arrays, each of the shape the law needs (the ``lqr`` gains; none for the others)."""
    names = meta["law_arrays"]
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise ValueError("law_arrays must be a list of member names")
    if law_name == "lqr":
        from hil.control.lqr import array_shapes  # numpy only

        shapes: dict[str, tuple[int, ...]] = array_shapes(period_s, settings.command_latency_s)
    else:
        shapes = {}
    if sorted(names) != sorted(shapes):
        raise ValueError(f"law {law_name!r} needs the arrays {sorted(shapes)}, the file lists {sorted(names)}")
    return {name: _array(members, f"law/{name}", shape, False) for name, shape in shapes.items()}
