"""Locate and load the rig's CAN database (the single source of truth for frame layouts)."""

from __future__ import annotations

import functools
from pathlib import Path

import cantools
from cantools.database.can import Database

DBC_FILENAME = "rudder_hil.dbc"


class DatabaseError(ValueError):
    """The DBC file is missing, unreadable or does not describe the rig."""


def dbc_path() -> Path:
    """Path of the rig's DBC file.

    An installed wheel carries the file inside the package (``hil/_dbc``); a source
    checkout (editable install) reads it from the repository's top-level ``dbc/``.
    """
    package_dir = Path(__file__).resolve().parent.parent
    for candidate in (package_dir / "_dbc" / DBC_FILENAME, package_dir.parent / "dbc" / DBC_FILENAME):
        if candidate.is_file():
            return candidate
    raise DatabaseError(
        f"cannot find {DBC_FILENAME}: looked in {package_dir / '_dbc'} (installed wheel) "
        f"and {package_dir.parent / 'dbc'} (source checkout)"
    )


@functools.cache
def _load_cached(path: str) -> Database:
    return load_database_uncached(Path(path))


def load_database_uncached(path: Path) -> Database:
    """Parse ``path`` as a DBC, wrapping every parser failure in :class:`DatabaseError`."""
    try:
        db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except FileNotFoundError as exc:
        raise DatabaseError(f"{path}: no such file") from exc
    except Exception as exc:  # cantools raises several unrelated types on bad input
        raise DatabaseError(f"{path}: not a valid DBC: {exc}") from exc
    if not isinstance(db, Database):
        raise DatabaseError(f"{path}: not a CAN database")
    return db


def load_database(path: str | Path | None = None) -> Database:
    """Load (once per path, then cached) the rig's CAN database.

    Parameters
    ----------
    path : str or Path, optional
        A DBC file; default :func:`dbc_path`.
    """
    return _load_cached(str(Path(path) if path is not None else dbc_path()))
