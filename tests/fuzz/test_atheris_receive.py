"""A short coverage-guided run of the receive path (atheris): nothing escapes, coverage grows.

The run is libFuzzer's, seeded (``-seed``), in a child process (libFuzzer ends its process).
Its kernels run as Python (``NUMBA_DISABLE_JIT=1``) and are checked, frame by frame, against
the reference classification and values of :meth:`hil.wire.codec.FrameCodec.decode`.
"""

from __future__ import annotations

from hil.cli.fuzz import atheris_run


def test_a_short_seeded_atheris_run_escapes_nothing_and_grows_coverage() -> None:
    result = atheris_run(3000, seed=1, timeout_s=300)
    assert result.returncode == 0, result.crash
    assert result.runs == 3000
    assert result.initial_cov is not None and result.final_cov is not None
    assert result.final_cov > result.initial_cov
    # It found its way past the CRC to the counter checks, and to the rejections before it.
    assert {"ok", "bad_crc", "bad_length", "unknown_id", "repeated"} <= set(result.statuses), result.statuses
