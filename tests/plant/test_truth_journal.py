"""The truth journal: a kill cuts at most the row being written, values round-trip exactly through the
journal and the CSV, and a file that is not a truth file is a typed error, never a wrong table."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plant_emulator.truth import (
    TRUTH_COLUMNS,
    TruthFormatError,
    TruthWriter,
    journal_path,
    read_journal,
    read_truth,
    truth_rows,
)

N_FLOATS = 21  # t, 17 state-and-force values, 3 currents


def write_rows(writer: TruthWriter, values: np.ndarray, ticks: range) -> None:
    """One row per tick from ``values`` (rows of 21 floats + the torque), modes and flags from the tick."""
    for k in ticks:
        v = values[k]
        modes = (k % 3, (k + 1) % 3, 2)
        flags = np.array([k % 2 == 0, False, True])
        writer.write_sample(k, float(v[0]), v[1:18], v[18:21], modes, flags, float(v[21]), k % 7)


def expected_table(values: np.ndarray, ticks: range) -> dict[str, np.ndarray]:
    rows = [
        [k, *values[k][:21], k % 3, (k + 1) % 3, 2, float(k % 2 == 0), 0.0, 1.0, values[k][21], k % 7] for k in ticks
    ]
    table = np.array(rows, dtype=np.float64).reshape(-1, len(TRUTH_COLUMNS))
    return {name: table[:, i] for i, name in enumerate(TRUTH_COLUMNS)}


def assert_bitwise_equal(got: dict[str, np.ndarray], want: dict[str, np.ndarray]) -> None:
    assert list(got) == list(want)
    for name in want:
        # bit patterns: -0.0 stays -0.0, every NaN is a NaN, no value moves by an ulp
        assert got[name].shape == want[name].shape, name
        same = (got[name].view(np.uint64) == want[name].view(np.uint64)) | (np.isnan(got[name]) & np.isnan(want[name]))
        assert same.all(), (name, got[name][~same][:3], want[name][~same][:3])


finite_or_not = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64), st.sampled_from([0.0, -0.0, 5e-324, 0.1, 1e308])
)


@settings(max_examples=60, deadline=None)
@given(data=st.lists(st.lists(finite_or_not, min_size=22, max_size=22), min_size=1, max_size=12))
def test_values_round_trip_exactly_through_journal_and_csv(
    tmp_path_factory: pytest.TempPathFactory, data: list[list[float]]
) -> None:
    path = tmp_path_factory.mktemp("truth") / "truth.csv"
    values = np.array(data)
    ticks = range(len(data))
    writer = TruthWriter(path)
    write_rows(writer, values, ticks)
    want = expected_table(values, ticks)
    assert_bitwise_equal(read_truth(path), want)  # running: the journal
    writer.close()
    assert_bitwise_equal(read_truth(path), want)  # closed: the CSV
    assert not journal_path(path).exists()


def test_a_journal_cut_anywhere_reads_back_every_whole_row(tmp_path: Path) -> None:
    values = np.random.default_rng(7).normal(size=(5, 22))
    path = tmp_path / "truth.csv"
    writer = TruthWriter(path)
    write_rows(writer, values, range(5))
    full = journal_path(path).read_bytes()  # what a SIGKILL leaves: the journal, no CSV
    header = len(full) - 5 * 8 * len(TRUTH_COLUMNS)
    record = 8 * len(TRUTH_COLUMNS)
    for cut in range(header, len(full) + 1, 17):  # every length from the bare header to the whole file
        cut_path = tmp_path / f"cut-{cut}.csv.journal"
        cut_path.write_bytes(full[:cut])
        whole = (cut - header) // record
        assert_bitwise_equal(read_truth(cut_path), expected_table(values, range(whole)))
    assert_bitwise_equal(read_truth(path, first_row=3), expected_table(values, range(3, 5)))
    writer.close()


def test_the_csv_is_the_text_of_before(tmp_path: Path) -> None:
    """The CSV the journal becomes, byte for byte, for rows whose text is known (fails if formatting changes)."""
    path = tmp_path / "truth.csv"
    writer = TruthWriter(path)
    state = np.array(
        [0.05, -0.0, 1e-3, 2e-3, 3e-3, 0.1, 0.2, 0.3, 1.5e7, 2e7, 2.5e7, 1e-5, 2e-5, 3e-5, 100.0, -250.5, 1e300]
    )
    writer.write_sample(
        7, 0.007, state, np.array([0.01, -0.004, 0.0]), (0, 1, 2), np.array([True, False, True]), -3.0, 2
    )
    writer.write_sample(
        8, 1 / 3, state * 0 + np.nan, np.array([np.inf, -np.inf, 5e-324]), (2, 2, 2), np.zeros(3, bool), 0.0, 0
    )
    writer.close()
    assert path.read_text() == (
        ",".join(TRUTH_COLUMNS) + "\n"
        "7,0.007,0.05,-0.0,0.001,0.002,0.003,0.1,0.2,0.3,15000000.0,20000000.0,25000000.0,1e-05,2e-05,3e-05,"
        "100.0,-250.5,1e+300,0.01,-0.004,0.0,0,1,2,1,0,1,-3.0,2\n"
        "8,0.3333333333333333," + ",".join(["nan"] * 17) + ",inf,-inf,5e-324,2,2,2,0,0,0,0.0,0\n"
    )


def test_a_run_with_no_rows_closes_to_a_header_only_csv(tmp_path: Path) -> None:
    path = tmp_path / "truth.csv"
    writer = TruthWriter(path)
    assert truth_rows(path) == 0
    writer.close()
    writer.close()  # a second close does nothing
    assert path.read_text() == ",".join(TRUTH_COLUMNS) + "\n"
    assert truth_rows(path) == 0 and list(read_truth(path)) == list(TRUTH_COLUMNS)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"", "not a truth journal"),
        (b"tick,t\n1,2\n", "not a truth journal"),
        (b"\x93NUMPY\x02\x00" + b"\x00" * 40, "version"),
        (b"\x93NUMPY\x01\x00\x20\x00{'descr': [('ti", "not a truth journal"),
    ],
)
def test_a_journal_that_is_not_one_is_a_typed_error(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "truth.csv.journal"
    path.write_bytes(content)
    with pytest.raises(TruthFormatError, match=message):
        read_truth(path)


def test_a_journal_of_other_records_is_a_typed_error(tmp_path: Path) -> None:
    for dtype in ([("tick", "<i8"), ("t", "<f8")], [("tick", ">f8")], [("t", "<f8")], "<f8"):
        path = tmp_path / "truth.csv.journal"
        with path.open("wb") as f:
            np.save(f, np.zeros(2, dtype=dtype))  # a valid .npy, the wrong records
        with pytest.raises(TruthFormatError, match=r"tick|float64"):
            read_journal(path)


def test_a_csv_that_is_not_one_is_a_typed_error(tmp_path: Path) -> None:
    path = tmp_path / "truth.csv"
    for text in ("", "a,b\n1,2\n", "tick,t\n1,2\n3\n", "tick,t\n1,x\n"):
        path.write_text(text)
        with pytest.raises(TruthFormatError):
            read_truth(path)


def test_no_csv_and_no_journal_is_file_not_found(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no truth CSV and no journal"):
        read_truth(tmp_path / "truth.csv")


WRITER = """
import sys, numpy as np
from plant_emulator.truth import TruthWriter
w = TruthWriter(sys.argv[1])
v = np.arange(22, dtype=float)
k = 0
while True:
    w.write_sample(k, k * 1e-3, v[1:18] + k, v[18:21], (0, 0, 0), np.zeros(3, bool), 1.0, 0)
    k += 1
"""


def test_a_sigkilled_writer_leaves_a_journal_of_whole_consecutive_rows(tmp_path: Path) -> None:
    """A real process writing as fast as it can, SIGKILLed mid-stream: its journal reads back rows 0..n-1."""
    path = tmp_path / "truth.csv"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)])
    try:
        deadline = time.monotonic() + 60
        while not (journal_path(path).exists() and journal_path(path).stat().st_size > 200_000):
            assert proc.poll() is None and time.monotonic() < deadline, "the writer did not get going"
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert proc.returncode == -signal.SIGKILL and not path.exists()
    table = read_truth(path)
    n = len(table["tick"])
    assert n > 500 and truth_rows(path) == n
    np.testing.assert_array_equal(table["tick"], np.arange(n))
    np.testing.assert_array_equal(table["theta"], 1.0 + np.arange(n))


def test_a_killed_runs_journal_becomes_the_csv_a_closed_run_writes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``hil truth`` on the journal a kill left: the CSV has the same text as a closed writer's, in chunks
    (a long run's journal is never read whole), and the journal is gone."""
    import plant_emulator.truth as truth

    monkeypatch.setattr(truth, "CSV_CHUNK_ROWS", 7)  # several chunks, one of them partial
    values = np.random.default_rng(5).normal(size=(40, 22))
    closed = TruthWriter(tmp_path / "closed" / "truth.csv")
    write_rows(closed, values, range(40))
    closed.close()
    killed = TruthWriter(tmp_path / "killed" / "truth.csv")
    write_rows(killed, values, range(40))
    killed._file.close()  # what a SIGKILL leaves: the journal, no CSV
    with open(killed.journal, "ab") as f:
        f.write(b"\x01" * 100)  # and the row it cut short
    from hil.cli import main

    assert main(["truth", str(killed.journal)]) == 0
    assert not killed.journal.exists()
    assert killed.path.read_text() == closed.path.read_text()


def test_hil_truth_refuses_a_file_that_is_not_a_journal(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bogus = tmp_path / "truth.csv.journal"
    bogus.write_bytes(b"tick,t\n0,0.0\n")
    from hil.cli import main

    assert main(["truth", str(bogus)]) != 0
    assert "not a truth journal" in capsys.readouterr().err
    assert bogus.exists() and not (tmp_path / "truth.csv").exists()  # nothing written, nothing removed
