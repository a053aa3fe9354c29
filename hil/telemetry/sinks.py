"""Where telemetry goes: the ``--rerun`` spec, its parser and the argparse options.

Spec grammar (comma-separated items, several may be combined)::

    save[:PATH.rrd]     write a recording file (no PATH: the run's default file)
    spawn[:LIMIT]       start (or reuse) a local native viewer; LIMIT its memory cap,
                        e.g. "25%" (default) or "2GB"; the viewer drops oldest data beyond it
    connect[:URL]       stream to a running viewer / server, default rerun+http://127.0.0.1:9876/proxy
    serve[:WEB_PORT]    host a gRPC server on 127.0.0.1:9876 and a web viewer on
                        http://127.0.0.1:WEB_PORT (default 9090), both bound to loopback only
    none                no telemetry at all (not even the default file)

Unless the spec is ``none``, a ``save`` into the run directory is always added when no
explicit ``save:PATH`` is given (see :meth:`RerunSinkSpec.resolve`).

This module does not import Rerun.
"""

from __future__ import annotations

import argparse
import re
import uuid
from dataclasses import dataclass, replace
from pathlib import Path

DEFAULT_VIEWER_URL = "rerun+http://127.0.0.1:9876/proxy"
DEFAULT_SPAWN_MEMORY_LIMIT = "25%"
DEFAULT_WEB_PORT = 9090
SERVE_GRPC_PORT = 9876

_MEMORY_LIMIT_RE = re.compile(r"^(100|[1-9][0-9]?)%$|^[0-9]+(\.[0-9]+)?(B|kB|KB|MB|GB|TB|KiB|MiB|GiB|TiB)$")
_URL_RE = re.compile(r"^rerun(\+https?)?://[A-Za-z0-9.\-\[\]:]+/proxy$")
_RECORDING_ID_RE = re.compile(r"^[A-Za-z0-9_.\-]{1,128}$")
_KINDS = ("save", "spawn", "connect", "serve", "none")


class RerunSpecError(ValueError):
    """A ``--rerun`` spec (or ``--recording-id``) is malformed."""


@dataclass(frozen=True)
class RerunSinkSpec:
    """Parsed ``--rerun`` spec.

    Attributes
    ----------
    save_paths : tuple of Path
        Explicit ``save:PATH`` files.
    save_default : bool
        A bare ``save`` item: write the run's default file.
    spawn : bool
        Start or reuse a local native viewer (port 9876).
    spawn_memory_limit : str
        Memory cap of the spawned viewer, e.g. ``"25%"`` or ``"2GB"``.
    connect_urls : tuple of str
        Viewer / server gRPC URLs to stream to.
    serve : bool
        Host a loopback-only gRPC server (port :data:`SERVE_GRPC_PORT`) and web viewer.
    serve_web_port : int
        HTTP port of the served web viewer.
    disabled : bool
        ``none``: no sink at all.
    """

    save_paths: tuple[Path, ...] = ()
    save_default: bool = False
    spawn: bool = False
    spawn_memory_limit: str = DEFAULT_SPAWN_MEMORY_LIMIT
    connect_urls: tuple[str, ...] = ()
    serve: bool = False
    serve_web_port: int = DEFAULT_WEB_PORT
    disabled: bool = False

    def resolve(self, default_save_path: Path | None) -> RerunSinkSpec:
        """Fill in the default save file.

        Parameters
        ----------
        default_save_path : Path or None
            The run's default recording file (next to its other logs). ``None``: no default.

        Returns
        -------
        RerunSinkSpec
            A spec whose ``save_paths`` are all the files to write and ``save_default`` is False.

        Raises
        ------
        RerunSpecError
            If the spec has a bare ``save`` but no default path is known.
        """
        if self.disabled:
            return self
        paths = list(self.save_paths)
        if self.save_default and default_save_path is None:
            raise RerunSpecError("--rerun: 'save' without a path needs a run directory; use save:PATH.rrd")
        if default_save_path is not None and (self.save_default or not paths):
            default = Path(default_save_path)
            if default not in paths:
                paths.append(default)
        return replace(self, save_paths=tuple(paths), save_default=False)

    @property
    def is_empty(self) -> bool:
        """True when nothing would be sent anywhere."""
        return self.disabled or not (
            self.save_paths or self.save_default or self.spawn or self.connect_urls or self.serve
        )


def parse_rerun_spec(spec: str) -> RerunSinkSpec:
    """Parse a ``--rerun`` spec such as ``"save:run.rrd,spawn:2GB"``.

    Parameters
    ----------
    spec : str
        Comma-separated items, see the module docstring.

    Returns
    -------
    RerunSinkSpec

    Raises
    ------
    RerunSpecError
        On an empty item, unknown kind, bad argument, duplicate, or ``none`` combined with others.
    """
    text = spec.strip()
    if not text:
        raise RerunSpecError("--rerun: empty spec (use 'none' to disable telemetry)")
    save_paths: list[Path] = []
    save_default = False
    spawn = False
    memory_limit = DEFAULT_SPAWN_MEMORY_LIMIT
    urls: list[str] = []
    serve = False
    web_port = DEFAULT_WEB_PORT
    disabled = False
    items = [item.strip() for item in text.split(",")]
    for item in items:
        if not item:
            raise RerunSpecError(f"--rerun {spec!r}: empty item (stray comma?)")
        kind, sep, arg = item.partition(":")
        kind = kind.strip().lower()
        if kind not in _KINDS:
            raise RerunSpecError(f"--rerun {spec!r}: unknown sink {kind!r} (expected one of {', '.join(_KINDS)})")
        if sep and not arg:
            raise RerunSpecError(f"--rerun {spec!r}: {kind!r} has an empty argument after ':'")
        if kind == "none":
            if sep:
                raise RerunSpecError(f"--rerun {spec!r}: 'none' takes no argument")
            disabled = True
        elif kind == "save":
            if not sep:
                if save_default:
                    raise RerunSpecError(f"--rerun {spec!r}: 'save' given twice")
                save_default = True
                continue
            if not arg.lower().endswith(".rrd"):
                raise RerunSpecError(f"--rerun {spec!r}: save path {arg!r} must end in .rrd")
            path = Path(arg)
            if path in save_paths:
                raise RerunSpecError(f"--rerun {spec!r}: save path {arg!r} given twice")
            save_paths.append(path)
        elif kind == "spawn":
            if spawn:
                raise RerunSpecError(f"--rerun {spec!r}: 'spawn' given twice")
            spawn = True
            if sep:
                if not _MEMORY_LIMIT_RE.match(arg):
                    raise RerunSpecError(
                        f"--rerun {spec!r}: spawn memory limit {arg!r} must be a percentage (1%..100%) "
                        "or a size such as 512MB, 2GB, 1GiB"
                    )
                memory_limit = arg
        elif kind == "connect":
            url = arg if sep else DEFAULT_VIEWER_URL
            if not _URL_RE.match(url):
                raise RerunSpecError(
                    f"--rerun {spec!r}: connect URL {url!r} must look like rerun+http://HOST:PORT/proxy"
                )
            if url in urls:
                raise RerunSpecError(f"--rerun {spec!r}: connect URL {url!r} given twice")
            urls.append(url)
        else:  # serve
            if serve:
                raise RerunSpecError(f"--rerun {spec!r}: 'serve' given twice")
            serve = True
            if sep:
                web_port = _parse_port(spec, arg)
    if disabled and len(items) > 1:
        raise RerunSpecError(f"--rerun {spec!r}: 'none' cannot be combined with other sinks")
    if spawn and serve:
        raise RerunSpecError(f"--rerun {spec!r}: 'spawn' and 'serve' both use gRPC port {SERVE_GRPC_PORT}; pick one")
    if serve and web_port == SERVE_GRPC_PORT:
        raise RerunSpecError(f"--rerun {spec!r}: web port {web_port} is the gRPC server's port")
    return RerunSinkSpec(
        save_paths=tuple(save_paths),
        save_default=save_default,
        spawn=spawn,
        spawn_memory_limit=memory_limit,
        connect_urls=tuple(urls),
        serve=serve,
        serve_web_port=web_port,
        disabled=disabled,
    )


def _parse_port(spec: str, text: str) -> int:
    if not text.isdigit():
        raise RerunSpecError(f"--rerun {spec!r}: port {text!r} is not a number")
    port = int(text)
    if not 1 <= port <= 65535:
        raise RerunSpecError(f"--rerun {spec!r}: port {port} outside 1..65535")
    return port


def validate_recording_id(text: str) -> str:
    """Check a ``--recording-id`` (1-128 of letters, digits, ``_ . -``; a UUID fits).

    Raises
    ------
    RerunSpecError
        If it does not.
    """
    if not _RECORDING_ID_RE.match(text):
        raise RerunSpecError(f"--recording-id {text!r}: use 1-128 letters, digits, '_', '.', '-' (e.g. a UUID)")
    return text


def new_recording_id() -> str:
    """A fresh recording id (UUID4 text); give the same one to every process of a run."""
    return str(uuid.uuid4())


def _spec_type(text: str) -> RerunSinkSpec:
    try:
        return parse_rerun_spec(text)
    except RerunSpecError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def _recording_id_type(text: str) -> str:
    try:
        return validate_recording_id(text)
    except RerunSpecError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def add_rerun_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--rerun SPEC`` and ``--recording-id ID`` to a subcommand's parser.

    After parsing, ``args.rerun`` is a :class:`RerunSinkSpec` (default: the run's
    default save file only) and ``args.recording_id`` a str or None (None: the caller
    makes one with :func:`new_recording_id` and passes it to its child processes).
    """
    group = parser.add_argument_group("telemetry (Rerun)")
    group.add_argument(
        "--rerun",
        metavar="SPEC",
        type=_spec_type,
        default=RerunSinkSpec(),
        help=(
            "where telemetry goes, comma-separated: save[:PATH.rrd], spawn[:MEMLIMIT e.g. 25%%|2GB], "
            "connect[:URL], serve[:WEB_PORT] (loopback only), none. "
            "A save next to the run's logs is always added unless 'none' or an explicit save:PATH."
        ),
    )
    group.add_argument(
        "--recording-id",
        metavar="ID",
        type=_recording_id_type,
        default=None,
        help="Rerun recording id shared by the controller and plant processes of one run (default: new UUID)",
    )
