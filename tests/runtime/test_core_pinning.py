"""The two-process run's CPU plan, applied to real processes: nodes pinned, their helpers moved off.

The host has no SocketCAN, so ``hil run`` cannot start its two nodes here; the same calls it makes
(:meth:`CorePlan.node_preexec` at ``Popen``, :func:`move_helpers` on the nodes' descendants) are applied
to two stand-in node processes that each start a helper process (as a node starts its telemetry
publisher), and the kernel's own view of their affinity and policy is read back.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from hil.cli.run import HELPER_NICE, CorePlan, PinReport, _descendants, move_helpers, side_by_side

HELPER = "import threading, time; threading.Thread(target=time.sleep, args=(30,), daemon=True).start(); time.sleep(30)"
NODE = f"""
import subprocess, sys, time
helper = subprocess.Popen([sys.executable, "-c", {HELPER!r}])
print(helper.pid, flush=True)
time.sleep(30)
"""


def test_plan_for_one_two_and_more_cpus() -> None:
    assert CorePlan.for_cpus({0}) == CorePlan(None, None, frozenset({0}))
    assert CorePlan.for_cpus({3, 1}) == CorePlan(1, 3, frozenset())
    assert CorePlan.for_cpus(range(6)) == CorePlan(0, 1, frozenset({2, 3, 4, 5}))
    assert CorePlan.for_cpus({0}).node_preexec(None) is None


def _threads_of(pid: int) -> list[int]:
    return [int(t) for t in os.listdir(f"/proc/{pid}/task")]


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs to pin two nodes apart")
@pytest.mark.parametrize("cpus", ["two", "three"])
def test_nodes_pinned_and_their_helpers_moved_off(cpus: str) -> None:
    mine = sorted(os.sched_getaffinity(0))
    # Three CPUs of the plan may be fewer real ones: the plan's 'others' only has to be a valid mask.
    plan = CorePlan.for_cpus(mine[:2]) if cpus == "two" else CorePlan(mine[0], mine[1], frozenset({mine[-1]}))
    nodes = [
        subprocess.Popen(
            [sys.executable, "-c", NODE], stdout=subprocess.PIPE, text=True, preexec_fn=plan.node_preexec(cpu)
        )
        for cpu in (plan.controller, plan.emulator)
    ]
    try:
        assert all(n.stdout is not None for n in nodes)
        helpers = [int(n.stdout.readline()) for n in nodes if n.stdout is not None]
        for helper in helpers:  # the helper's second thread is up
            deadline = time.monotonic() + 10
            while len(_threads_of(helper)) < 2 and time.monotonic() < deadline:
                time.sleep(0.05)
        node_pids = [n.pid for n in nodes]
        assert [_descendants(pid) for pid in node_pids] == [[h] for h in helpers]
        report = move_helpers(node_pids, plan)
        assert report.refused == {}
        for node, cpu in zip(node_pids, (plan.controller, plan.emulator), strict=True):
            assert os.sched_getaffinity(node) == {cpu}, "each node on its own CPU"
            assert os.sched_getscheduler(node) == os.SCHED_OTHER, "the nodes keep their policy"
        for helper in helpers:
            tids = _threads_of(helper)
            assert len(tids) >= 2 and set(tids) <= report.moved
            for tid in tids:
                if plan.others:
                    assert os.sched_getaffinity(tid) == set(plan.others)
                    assert os.sched_getscheduler(tid) == os.SCHED_OTHER
                else:
                    assert os.sched_getaffinity(tid) == set(mine), "free to run on any CPU..."
                    assert os.getpriority(os.PRIO_PROCESS, tid) == HELPER_NICE, "...with the smallest share"
        again = move_helpers(node_pids, plan, PinReport(moved=set(report.moved)))
        assert again.moved == report.moved and again.refused == {}
    finally:
        for n in nodes:
            for child in _descendants(n.pid):
                os.kill(child, 9)
            n.kill()
            n.wait()


def test_gone_processes_are_not_an_error() -> None:
    report = move_helpers([2**22 + 17], CorePlan.for_cpus(os.sched_getaffinity(0)))  # above any pid_max
    assert report.moved == set() and report.refused == {}


def test_side_by_side_shows_both_nodes_timing() -> None:
    ctrl = {"timing": {"ticks": 1000, "overruns": 2, "compute_us": {"p50": 12.5, "p99": 40.0}}}
    emu = {"timing": {"ticks": 999, "overruns": 3, "compute_us": {"p50": 30.25}}}
    text = side_by_side(ctrl, emu, CorePlan(0, 1, frozenset()))
    lines = {" ".join(line.split()[: len(line.split()) - 2]): line for line in text.splitlines()}
    assert lines["CPU"].split()[1:] == ["0", "1"]
    assert lines["ticks"].split()[1:] == ["1000", "999"]
    assert lines["compute_us p50"].split()[2:] == ["12.5", "30.2"]
    assert lines["compute_us p99"].split()[2:] == ["40", "-"]
    assert side_by_side({}, {}, CorePlan(None, None, frozenset())).count("-") > 10
