"""Truth output: the emulator's full state trajectory, every sample, SI units.

While the emulator runs, each row goes to a binary *journal* beside the CSV (``truth.csv.journal``):
one unbuffered ``write`` of the row's 30 float64 values a tick, so a killed emulator leaves every row
it wrote intact (at most the row being written is cut short). At :meth:`TruthWriter.close` the journal
becomes the CSV users read (every float as its ``repr``: the values round-trip exactly) and is removed.
:func:`read_truth` reads either: a finished run's CSV, or a killed (or still running) run's journal.

The format is documented in ``docs/truth.md``: numpy's ``.npy`` version 1.0
header (magic, version, a dict literal naming one little-endian float64 field per column, parsed by
numpy's own safe reader) followed by fixed-size records. The header's ``shape`` is written as ``(0,)``
and never updated (the file grows while the run runs): the rows are the file's size after the header
divided by the record size, and a trailing partial record is the row a kill cut short.

Why not the CSV row itself each tick: formatting 30 floats with ``repr`` and writing the text cost
15-21 us of the emulator's tick on the host (about 15 % of it), some 50x that in the software-emulated
VM; filling a preallocated float64 record and writing its 240 bytes costs 2.3-2.7 us
(``tests/plant/bench_truth_row.py``, both side by side).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import numpy.typing as npt
from numpy.lib import format as npy_format

from plant_emulator.model import PlantState

TRUTH_COLUMNS: tuple[str, ...] = (
    "tick",
    "t",
    "theta",
    "theta_dot",
    "x1",
    "x2",
    "x3",
    "v1",
    "v2",
    "v3",
    "P1",
    "P2",
    "P3",
    "xv1",
    "xv2",
    "xv3",
    "F1",
    "F2",
    "F3",
    "i1",
    "i2",
    "i3",
    "mode1",
    "mode2",
    "mode3",
    "fail_safe1",
    "fail_safe2",
    "fail_safe3",
    "M_L",
    "cmd_age",
)
"""Units: s, rad, rad/s, m, m/s, Pa, m, N, A, N m; modes as the DBC's raw values; ``cmd_age``: periods
since the last valid current command (0: one arrived for this tick)."""

INTEGER_COLUMNS: frozenset[str] = frozenset(
    {"tick", "mode1", "mode2", "mode3", "fail_safe1", "fail_safe2", "fail_safe3", "cmd_age"}
)
"""Columns the CSV writes as integers (the journal holds them as exact float64 values)."""

JOURNAL_SUFFIX = ".journal"
"""The journal of ``truth.csv`` is ``truth.csv.journal``."""

#: Record layout: indices into the float64 row of the journal.
_TICK, _TIME, _STATE = 0, 1, 2
_CURRENT = _STATE + 17
_MODES = _CURRENT + 3
_FAIL_SAFE = _MODES + 3
_TORQUE = _FAIL_SAFE + 3
_AGE = _TORQUE + 1
assert len(TRUTH_COLUMNS) == _AGE + 1

#: The CSV's text of a row, one ``%`` conversion per column: ``%r`` (``repr``, exact: the format since the
#: first row) for floats, ``%d`` for the integer columns; one C-level format call a row.
_CSV_ROW = ",".join("%d" if name in INTEGER_COLUMNS else "%r" for name in TRUTH_COLUMNS) + "\n"


class TruthFormatError(ValueError):
    """A truth file (CSV or journal) that is not one: bad magic, foreign columns, wrong field types."""


def journal_path(path: str | Path) -> Path:
    """The journal a :class:`TruthWriter` of the CSV ``path`` writes while it runs."""
    path = Path(path)
    return path.with_name(path.name + JOURNAL_SUFFIX)


def _record_dtype(columns: Sequence[str] = TRUTH_COLUMNS) -> np.dtype[np.void]:
    return np.dtype([(name, "<f8") for name in columns])


def _journal_header(columns: Sequence[str] = TRUTH_COLUMNS) -> bytes:
    import io

    out = io.BytesIO()
    header = {"descr": npy_format.dtype_to_descr(_record_dtype(columns)), "fortran_order": False, "shape": (0,)}
    npy_format.write_array_header_1_0(out, header)
    return out.getvalue()


def _put(file: BinaryIO, data: bytes | memoryview, where: Path) -> None:
    """All of ``data`` with as few ``write`` calls as the kernel allows (a raw write may take fewer bytes)."""
    view = memoryview(data).cast("B")
    while view:
        written = file.write(view)
        if not written:
            raise OSError(f"{where}: write made no progress")
        view = view[written:]


def _csv_lines(records: npt.NDArray[np.float64]) -> list[str]:
    """The CSV's data lines of ``records`` (rows of :data:`TRUTH_COLUMNS`' float64 values)."""
    row = _CSV_ROW
    return [row % tuple(values) for values in records.tolist()]


class TruthWriter:
    """The plant's true state, a row a tick: a kill-safe binary journal while running, a CSV once closed.

    Every row goes to the journal with one ``write`` system call (nothing is buffered in the process),
    so a killed emulator loses at most the row being written. :meth:`close` writes the CSV ``path``
    (atomically: a temporary file renamed) from the journal and removes the journal.

    Parameters
    ----------
    path : str or Path
        The CSV (parent directories are created); the journal is :func:`journal_path` of it.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.journal = journal_path(self.path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO = open(self.journal, "wb", buffering=0)  # noqa: SIM115 - closed in close()
        _put(self._file, _journal_header(), self.journal)
        self._record = np.zeros(len(TRUTH_COLUMNS))
        self._bytes = memoryview(self._record.data).cast("B")  # the record's own bytes, no copy a tick
        self.rows = 0

    def _commit(self) -> None:
        written = self._file.write(self._bytes)
        if written != len(self._bytes):  # a regular file takes it whole; finish a short write all the same
            _put(self._file, self._bytes[written or 0 :], self.journal)
        self.rows += 1

    def write(
        self,
        tick: int,
        state: PlantState,
        current_A: npt.NDArray[np.float64] | Sequence[float],
        modes: npt.NDArray[Any] | Sequence[int],
        fail_safe: npt.NDArray[np.bool_] | Sequence[bool],
        command_age: int = 0,
    ) -> None:
        """One row: the state sampled at ``tick`` and the currents applied from it on."""
        r = self._record
        r[_TICK], r[_TIME], r[_STATE], r[_STATE + 1] = tick, state.time_s, state.theta_rad, state.theta_dot_rad_s
        for k, values in enumerate(
            (state.position_m, state.velocity_m_s, state.load_pressure_Pa, state.spool_m, state.force_N)
        ):
            r[_STATE + 2 + 3 * k : _STATE + 5 + 3 * k] = values
        r[_CURRENT:_MODES] = current_A
        r[_MODES:_FAIL_SAFE] = [int(m) for m in modes]
        r[_FAIL_SAFE:_TORQUE] = [bool(f) for f in fail_safe]
        r[_TORQUE], r[_AGE] = state.external_torque_Nm, command_age
        self._commit()

    def write_sample(
        self,
        tick: int,
        time_s: float,
        state_and_force: npt.NDArray[np.float64],
        current_A: npt.NDArray[np.float64],
        modes: Sequence[int],
        fail_safe: npt.NDArray[np.bool_],
        external_torque_Nm: float,
        command_age: int = 0,
    ) -> None:
        """:meth:`write`'s row from a node's sample: the state vector sampled at ``tick`` (order
        ``hil.params.STATE_NAMES``) followed by its three attachment forces [N], 17 values."""
        r = self._record
        r[_TICK], r[_TIME] = tick, time_s
        r[_STATE:_CURRENT] = state_and_force
        r[_CURRENT:_MODES] = current_A
        r[_MODES:_FAIL_SAFE] = modes
        r[_FAIL_SAFE:_TORQUE] = fail_safe
        r[_TORQUE], r[_AGE] = external_torque_Nm, command_age
        self._commit()

    def close(self) -> None:
        """Write the CSV from the journal, then remove the journal (a second call does nothing)."""
        if self._file.closed:
            return
        self._file.close()
        csv_from_journal(self.journal, self.path)


CSV_CHUNK_ROWS = 65_536
"""Rows read from the journal and formatted at a time when the CSV is written (16 MB of records): a long
run's journal is never held in memory whole."""


def csv_from_journal(journal: str | Path, csv: str | Path | None = None) -> Path:
    """Write the truth CSV of ``journal`` (a :class:`TruthWriter`'s, or one a killed emulator left), then
    remove the journal. What :meth:`TruthWriter.close` does; for a killed run, ``hil truth``.

    Parameters
    ----------
    journal : str or Path
        The journal (``truth.csv.journal``).
    csv : str or Path, optional
        The CSV to write (default: the journal's name without ``.journal``).

    Returns
    -------
    Path
        The CSV. It is written to ``<csv>.partial`` and renamed, so it is whole or absent, and the journal
        is removed only after the rename.

    Raises
    ------
    TruthFormatError
        If ``journal`` is not a truth journal (nothing is written).
    """
    journal = Path(journal)
    if csv is None:
        if not journal.name.endswith(JOURNAL_SUFFIX):
            raise TruthFormatError(f"{journal}: a journal's name ends with {JOURNAL_SUFFIX}; name the CSV to write")
        csv = journal.with_name(journal.name[: -len(JOURNAL_SUFFIX)])
    csv = Path(csv)
    with open(journal, "rb") as f:
        names, _, whole = _journal_layout(f, journal)
    if names != TRUTH_COLUMNS:
        raise TruthFormatError(f"{journal}: columns {names}, expected {TRUTH_COLUMNS}")
    partial = csv.with_name(csv.name + ".partial")
    with open(partial, "w", encoding="ascii", newline="") as out:
        out.write(",".join(TRUTH_COLUMNS) + "\n")
        for first in range(0, whole, CSV_CHUNK_ROWS):
            records = read_journal(journal, first, rows=min(CSV_CHUNK_ROWS, whole - first))
            out.writelines(_csv_lines(np.column_stack([records[name] for name in TRUTH_COLUMNS])))
    os.replace(partial, csv)  # the CSV is whole or absent; the journal goes only after it
    journal.unlink()
    return csv


def _journal_layout(f: BinaryIO, path: Path) -> tuple[tuple[str, ...], int, int]:
    """``(columns, offset of the first record, whole records)`` of the open journal ``f``, checked."""
    try:
        version = npy_format.read_magic(f)
        if version != (1, 0):
            raise TruthFormatError(f"{path}: journal header version {version}, expected (1, 0)")
        _, fortran_order, dtype = npy_format.read_array_header_1_0(f)
    except TruthFormatError:
        raise
    except ValueError as exc:  # numpy's own: bad magic, header not a dict literal, cut short
        raise TruthFormatError(f"{path}: not a truth journal ({exc})") from exc
    names = dtype.names
    if fortran_order or names is None or dtype != _record_dtype(names):
        raise TruthFormatError(f"{path}: journal records {dtype}, expected named little-endian float64 fields")
    if "tick" not in names:
        raise TruthFormatError(f"{path}: journal has no 'tick' column (columns {names})")
    start = f.tell()
    return names, start, (os.fstat(f.fileno()).st_size - start) // dtype.itemsize


def read_journal(path: str | Path, first_row: int = 0, rows: int | None = None) -> dict[str, npt.NDArray[np.float64]]:
    """The whole rows of a truth journal from ``first_row`` on (at most ``rows`` of them), column name to
    float64 values.

    A trailing partial record (the row a kill cut short) is left out.

    Raises
    ------
    TruthFormatError
        If the file is not a truth journal (magic, version, header, fields not all float64).
    OSError
        If it cannot be read (``FileNotFoundError`` when it does not exist).
    """
    path = Path(path)
    with open(path, "rb") as f:
        names, start, whole = _journal_layout(f, path)
        record = 8 * len(names)
        first_row = min(max(first_row, 0), whole)
        last_row = whole if rows is None else min(whole, first_row + max(rows, 0))
        f.seek(start + first_row * record)
        data = f.read((last_row - first_row) * record)
    n = len(data) // record  # the file may have been truncated between fstat and read
    flat = np.frombuffer(data, dtype="<f8", count=n * len(names)).reshape(n, len(names))
    return {name: flat[:, k].copy() for k, name in enumerate(names)}


def _read_csv(path: Path, first_row: int) -> dict[str, npt.NDArray[np.float64]]:
    with open(path, encoding="ascii", newline="") as f:
        header = f.readline()
        lines = f.read().splitlines()[max(first_row, 0) :]
    columns = header.rstrip("\n").split(",")
    if not header.endswith("\n") or "tick" not in columns:
        raise TruthFormatError(f"{path}: not a truth CSV (header {header[:80]!r})")
    try:
        values = np.loadtxt(lines, delimiter=",", dtype=np.float64, ndmin=2) if lines else np.zeros((0, len(columns)))
    except ValueError as exc:
        raise TruthFormatError(f"{path}: a row that is not {len(columns)} numbers ({exc})") from exc
    if values.shape[1] != len(columns):
        raise TruthFormatError(f"{path}: rows of {values.shape[1]} values under {len(columns)} columns")
    return {name: values[:, k].copy() for k, name in enumerate(columns)}


def read_truth(path: str | Path, first_row: int = 0) -> dict[str, npt.NDArray[np.float64]]:
    """The truth rows of a run, column name to float64 values: the one reader of truth files.

    ``path`` is the CSV the run was given (``truth.csv``): once the emulator closed it, the CSV is read;
    while the CSV does not exist (the emulator still runs, or was killed), its journal is read, every
    whole row (:func:`read_journal`). A journal's path may be given directly. ``first_row`` skips the
    rows before it (a reader following a growing journal).

    Raises
    ------
    FileNotFoundError
        If neither the CSV nor its journal exists.
    TruthFormatError
        If the file is not a truth file.
    """
    path = Path(path)
    if path.name.endswith(JOURNAL_SUFFIX):
        return read_journal(path, first_row)
    if path.exists():
        return _read_csv(path, first_row)
    journal = journal_path(path)
    try:
        return read_journal(journal, first_row)
    except FileNotFoundError:
        if path.exists():  # closed between the two looks: the CSV is there now
            return _read_csv(path, first_row)
        raise FileNotFoundError(f"{path}: no truth CSV and no journal {journal.name}") from None


def truth_rows(path: str | Path) -> int:
    """How many whole rows the truth file of ``path`` holds now (CSV or journal, as :func:`read_truth`); a
    journal's from its size, nothing parsed."""
    path = Path(path)
    journal = path if path.name.endswith(JOURNAL_SUFFIX) else journal_path(path)
    if path == journal or not path.exists():
        try:
            with open(journal, "rb") as f:
                return _journal_layout(f, journal)[2]
        except FileNotFoundError:
            if not path.exists():
                raise FileNotFoundError(f"{path}: no truth CSV and no journal {journal.name}") from None
    return len(read_truth(path)["tick"])
