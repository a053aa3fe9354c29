"""Telemetry is the lossy path: a publisher that never gets ready or is killed costs recordings, never the loop.

The stalled publisher is a real worker process held in its interpreter's start-up by a
``sitecustomize`` module on its ``PYTHONPATH`` (what a machine too slow to import Rerun
looks like from the parent); the killed one is a real worker sent SIGKILL mid-run.
"""

from __future__ import annotations

import ast
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from hil.telemetry import TelemetryPublisher, TickBuffer, controller_schema, parse_rerun_spec

pytestmark = pytest.mark.skipif(not Path("/dev/shm").is_dir(), reason="needs POSIX shared memory (Linux)")

STALL_ENV = "HIL_TEST_STALL_WORKER_PIDFILE"
_SITECUSTOMIZE = textwrap.dedent(
    f"""
    # Test only: the first telemetry worker to start never finishes its start-up.
    import os, sys, time
    if "hil.telemetry.worker" in getattr(sys, "orig_argv", ()) and os.environ.get({STALL_ENV!r}):
        try:
            fd = os.open(os.environ[{STALL_ENV!r}], os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            pass
        else:
            os.write(fd, str(os.getpid()).encode())
            os.close(fd)
            time.sleep(3600)
    """
)


def stall_first_worker(tmp_path: Path, env: dict[str, str]) -> Path:
    """Make the first telemetry worker started with ``env`` stall for good; returns where its pid lands."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(_SITECUSTOMIZE)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(site), env.get("PYTHONPATH", "")) if p)
    pid_file = tmp_path / "stalled-worker.pid"
    env[STALL_ENV] = str(pid_file)
    return pid_file


def wait_for(condition: object, limit_s: float = 60.0) -> bool:
    """Poll ``condition()`` until true or ``limit_s`` passed (a bound on hanging, not a timing claim)."""
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        if condition():  # type: ignore[operator]
            return True
        time.sleep(0.05)
    return bool(condition())  # type: ignore[operator]


def test_a_publisher_that_never_gets_ready_costs_its_rows_not_the_caller(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    env = dict(os.environ)
    pid_file = stall_first_worker(tmp_path, env)
    for key in ("PYTHONPATH", STALL_ENV):
        monkeypatch.setenv(key, env[key])
    buf = TickBuffer(controller_schema(), 64)
    warnings: list[str] = []
    pub = TelemetryPublisher([buf], parse_rerun_spec(f"save:{tmp_path / 'never.rrd'}"), warn=warnings.append)
    pub.start(wait_s=0.5)  # returns (warned) instead of raising: the loop would start now
    assert wait_for(pid_file.exists)
    stalled = int(pid_file.read_text())
    assert stalled == pub.worker_process_pid
    assert not pub.ready
    row = np.zeros(buf.schema.n_fields)
    for k in range(200):  # more than the ring holds: the oldest are overwritten while nobody drains
        buf.push(k, k * 1e-3, row)
    assert pub.rows_lost() == {"controller": 200 - 63}
    assert wait_for(lambda: len(warnings) == 2)  # the watcher's check (every 0.5 s) has seen the loss
    stats = pub.close(timeout_s=0.5)
    assert "not ready" in stats.failure
    assert stats.rows_sent == {"controller": 0}
    assert stats.rows_dropped == {"controller": 200}
    assert not psutil.pid_exists(stalled) or psutil.Process(stalled).status() == psutil.STATUS_ZOMBIE
    assert not (Path("/dev/shm") / buf.shm_name).exists()
    # Once per cause: not up at start, rows being lost (seen by the watcher), not recorded at close.
    assert len(warnings) == len(set(warnings)) == 3, warnings
    assert "not up after 0.5 s" in warnings[0]
    assert "rows lost so far {'controller': 137}" in warnings[1]
    assert "not ready" in warnings[2] and "rows not recorded {'controller': 200}" in warnings[2]
    assert not (tmp_path / "never.rrd").exists()


def test_a_publisher_killed_mid_run_costs_only_the_rows_after_its_death(tmp_path: Path) -> None:
    buf = TickBuffer(controller_schema(), 256)
    warnings: list[str] = []
    pub = TelemetryPublisher([buf], parse_rerun_spec(f"save:{tmp_path / 'killed.rrd'}"), warn=warnings.append)
    pub.start()
    worker = pub.worker_pid
    assert worker is not None
    row = np.zeros(buf.schema.n_fields)
    for k in range(100):
        buf.push(k, k * 1e-3, row)
    assert pub.publish_now() == 100  # drained by the worker before it dies
    os.kill(worker, signal.SIGKILL)
    assert wait_for(lambda: pub.failure is not None)
    assert not pub.ready
    for k in range(100, 150):
        buf.push(k, k * 1e-3, row)  # the producer never notices
    stats = pub.close()
    assert "killed by SIGKILL" in stats.failure
    assert stats.rows_sent == {"controller": 100} and stats.rows_dropped == {"controller": 50}
    # Once for the death; on a loaded host the worker may also have been slow to start (said apart).
    assert [w for w in warnings if "not up after" not in w] == [w for w in warnings if "killed by SIGKILL" in w]
    assert sum("killed by SIGKILL" in w for w in warnings) == 1, warnings


HIL_RUN = [sys.executable, "-m", "hil", "run", "--transport", "virtual", "--viewer", "no"]


def recording_has_rows(folder: Path, proc: subprocess.Popen[str], min_bytes: int = 100_000) -> bool:
    """Whether a ``.rrd`` file in ``folder`` passed ``min_bytes`` while ``proc`` still ran: rows, not only the
    header and blueprint a worker writes when it gets ready (about 1 kB; a second of rows is some 600 kB)."""
    while proc.poll() is None:
        if any(path.stat().st_size > min_bytes for path in folder.glob("*.rrd")):
            return proc.poll() is None
        time.sleep(0.05)
    return False


def _telemetry_line(stdout: str) -> tuple[list[dict[str, int]], list[dict[str, int]]]:
    match = re.search(r"telemetry: rows sent (\[.*?\]), dropped (\[.*?\])", stdout)
    assert match, stdout
    return ast.literal_eval(match.group(1)), ast.literal_eval(match.group(2))


def test_hil_run_ends_on_time_with_one_publisher_never_ready_and_one_killed(tmp_path: Path) -> None:
    """Both nodes run to the end of the run; the summary counts what telemetry lost; no traceback."""
    env = dict(os.environ)
    pid_file = stall_first_worker(tmp_path, env)
    run_dir = tmp_path / "run"
    # Long enough that the kill falls mid-run: on a busy CI host the live worker took some 5 s to write its
    # first rows, and in a 5 s run it was killed after it had sent every row (nothing left to lose).
    duration_s = 12.0
    proc = subprocess.Popen(
        [*HIL_RUN, "--duration", str(duration_s), "--run-dir", str(run_dir)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=tmp_path,
    )
    try:
        assert proc.stdout is not None
        lines = []
        for line in proc.stdout:  # until the loop starts
            lines.append(line)
            if "real-time hygiene" in line:
                break
        assert pid_file.exists(), "".join(lines)
        stalled = int(pid_file.read_text())
        workers = [
            p
            for p in psutil.Process(proc.pid).children()
            if "hil.telemetry.worker" in " ".join(p.cmdline()) and p.pid != stalled
        ]
        assert len(workers) == 1, workers
        # Mid-run, once the live worker has been draining rows (the stalled one writes no recording). Not a
        # fixed sleep: on a loaded host a worker took over a second to get ready and write its first rows.
        assert recording_has_rows(run_dir, proc), "no recording got rows while the run lasted"
        workers[0].send_signal(signal.SIGKILL)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    stdout = "".join(lines) + out
    assert proc.returncode == 0, stdout + err
    assert "Traceback" not in err and "Traceback" not in stdout, err
    ticks = {}
    for name in ("controller", "plant"):
        summary = json.loads((run_dir / f"{name}-summary.json").read_text())
        assert summary["stop_reason"].startswith("duration") or name == "plant", summary["stop_reason"]
        ticks[name] = summary["timing"]["ticks"]  # ticks run (the plant counts held periods too)
    # The controller ran its whole length: every period a tick or a counted skip.
    ctrl = json.loads((run_dir / "controller-summary.json").read_text())
    assert ctrl["ticks"] + ctrl["timing"]["skipped_ticks"] == round(duration_s / 1e-3)
    sent, dropped = _telemetry_line(stdout)
    by_source = {
        next(iter(s)): (next(iter(s.values())), next(iter(d.values()))) for s, d in zip(sent, dropped, strict=True)
    }
    # One publisher recorded nothing, the other part of the run; each row of each node is sent or counted lost.
    assert sorted(v[0] == 0 for v in by_source.values()) == [False, True], by_source
    for source, (n_sent, n_dropped) in by_source.items():
        assert n_dropped > 0, by_source
        assert n_sent + n_dropped == ticks[source], (source, by_source, ticks)
    assert err.count("killed by SIGKILL") == 1, err
    assert err.count("not ready") == 1, err
