"""Campaigns on Dask, everything on 127.0.0.1: a local cluster, an external scheduler and worker, a killed worker.

Every test compares the rows with the serial in-process run's: the same file gives the
same rows (bit-identical metrics) whatever runs the batches.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import distributed  # in the test extra: a missing install fails here, it is not skipped
import psutil
import pytest

from hil.campaign import Campaign
from hil.campaign.execute import LOOPBACK, run_campaign
from hil.campaign.results import read_rows
from hil.cli import main

from .conftest import DATA, rows_by_key

pytestmark = pytest.mark.slow


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        return int(s.getsockname()[1])


def _our_processes() -> set[int]:
    """Processes this test process started, less multiprocessing's resource tracker (it lives as long as we do)."""
    return {
        p.pid
        for p in psutil.Process().children(recursive=True)
        if "multiprocessing.resource_tracker" not in " ".join(p.cmdline())
    }


def _stop(proc: subprocess.Popen[bytes]) -> None:
    """End a process started here and everything it started (its own session)."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)


def test_local_cluster_of_two_worker_processes_gives_the_serial_rows(
    tiny: Campaign, tiny_serial: dict[str, dict[str, Any]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = _our_processes()
    assert main(["campaign", "run", str(DATA / "tiny.toml"), "--out", str(tmp_path), "--workers", "2"]) == 0
    err = capsys.readouterr().err
    assert "dask: 2 workers, dashboard http://127.0.0.1:" in err
    assert "18/18 runs" in err  # the progress bar reached the end
    assert rows_by_key(tmp_path) == tiny_serial
    workers = {r["worker"] for r in read_rows(tmp_path)}
    assert all(w.startswith(f"tcp://{LOOPBACK}:") for w in workers)
    # the cluster's processes are gone with the command
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        left = _our_processes() - before
        if not left:
            break
        time.sleep(0.1)
    assert not left


@pytest.fixture
def external_cluster(tmp_path: Path) -> Iterator[str]:
    """``dask scheduler`` and ``dask worker`` as processes of their own, on free loopback ports."""
    dask = str(Path(sys.executable).parent / "dask")
    port = _free_port()
    address = f"tcp://{LOOPBACK}:{port}"
    common: dict[str, Any] = {
        "start_new_session": True,
        "stdout": subprocess.DEVNULL,
        "stderr": subprocess.DEVNULL,
        "cwd": tmp_path,
    }
    scheduler = subprocess.Popen(
        [dask, "scheduler", "--host", LOOPBACK, "--port", str(port), "--dashboard-address", f"{LOOPBACK}:0"], **common
    )
    worker = subprocess.Popen(
        [
            dask,
            "worker",
            address,
            "--host",
            LOOPBACK,
            "--nthreads",
            "1",
            "--nworkers",
            "2",
            "--dashboard-address",
            f"{LOOPBACK}:0",
            "--death-timeout",
            "60",
            "--local-directory",
            str(tmp_path / "dask-worker"),
        ],
        **common,
    )
    try:
        yield address
    finally:
        _stop(worker)
        _stop(scheduler)


def test_external_scheduler_and_workers_give_the_serial_rows(
    external_cluster: str, tiny_serial: dict[str, dict[str, Any]], tmp_path: Path
) -> None:
    out = tmp_path / "out"
    args = ["campaign", "run", str(DATA / "tiny.toml"), "--out", str(out), "--scheduler", external_cluster, "--quiet"]
    assert main(args) == 0
    assert rows_by_key(out) == tiny_serial


@pytest.fixture
def cluster() -> Iterator[Any]:
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host=LOOPBACK, dashboard_address=f"{LOOPBACK}:0"
    ) as c:
        yield c


def test_worker_killed_mid_task_loses_and_duplicates_nothing(
    cluster: Any, long_campaign: Campaign, long_serial: dict[str, dict[str, Any]], tmp_path: Path
) -> None:
    control = distributed.Client(cluster)
    killed: list[tuple[str, int, list[str]]] = []
    stop = threading.Event()

    def kill_a_busy_worker_after_the_first_write() -> None:
        # once a batch is on disk, kill the process of a worker that is computing one
        while not stop.is_set() and not killed:
            if any((tmp_path / "results").glob("part-*.parquet")):
                busy = {a: list(ks) for a, ks in control.processing().items() if ks}
                if busy:
                    address = sorted(busy)[0]
                    pid = control.run(os.getpid, workers=[address])[address]
                    time.sleep(0.05)  # inside the task, not at its start
                    os.kill(pid, signal.SIGKILL)
                    killed.append((address, pid, busy[address]))
                    return
            time.sleep(0.01)

    watcher = threading.Thread(target=kill_a_busy_worker_after_the_first_write, daemon=True)
    watcher.start()
    try:
        summary = run_campaign(long_campaign, tmp_path, scheduler=cluster.scheduler_address, progress=False)
    finally:
        stop.set()
        watcher.join(timeout=10)
        control.close()
    assert killed, "no worker was busy after the first batch: nothing was killed"
    assert not psutil.pid_exists(killed[0][1]) or psutil.Process(killed[0][1]).status() == psutil.STATUS_ZOMBIE
    assert sorted(summary.executed_batches) == list(range(summary.n_batches))
    assert summary.written_runs == long_campaign.n_runs
    assert rows_by_key(tmp_path) == long_serial  # every run key exactly once, the serial values
