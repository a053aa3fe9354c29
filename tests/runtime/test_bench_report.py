"""What ``hil bench loop`` reports besides the loop's own timing."""

from __future__ import annotations

import json
from collections import namedtuple
from pathlib import Path

import pytest

from hil.cli.bench import steal_fraction
from hil.rig.clock import LoopTiming

Times = namedtuple("Times", "user nice system idle iowait irq softirq steal")


def test_steal_fraction_is_the_stolen_share_of_all_cpu_time_between_two_samples() -> None:
    before = Times(100, 0, 10, 500, 0, 0, 0, 20)
    after = Times(160, 0, 20, 520, 0, 0, 0, 30)  # 100 s of CPU time passed, 10 of them stolen
    assert steal_fraction(before, after) == 0.1
    assert steal_fraction(before, before) is None


def test_no_steal_field_means_not_reported() -> None:
    NoSteal = namedtuple("NoSteal", "user system idle")
    assert steal_fraction(NoSteal(1, 1, 1), NoSteal(2, 2, 2)) is None


# --------------------------------------------------------------- the host's floor beside the rig
def test_rounds_cover_the_duration_and_the_last_one_takes_the_rest() -> None:
    from hil.cli.bench import round_lengths

    assert round_lengths(10.0, 2.0) == [2.0] * 5
    lengths = round_lengths(5.0, 2.0)
    assert lengths == [2.0, 2.0, 1.0]
    assert round_lengths(1.0, 2.0) == [1.0]
    with pytest.raises(ValueError, match="> 0"):
        round_lengths(0.0, 1.0)


def _timing(ticks: int, overruns: int, lateness_us: list[float]) -> LoopTiming:
    timing = LoopTiming.new()
    timing.ticks, timing.overruns, timing.skipped_ticks = ticks, overruns, 2 * overruns
    for us in lateness_us:
        timing.lateness.add(us * 1e-6)
        timing.compute.add(2 * us * 1e-6)
    return timing


def test_merged_rounds_count_every_tick_and_keep_the_percentiles_of_all_samples() -> None:
    from hil.cli.bench import merge_timing

    run = LoopTiming.new()
    merge_timing(run, _timing(100, 3, [10.5] * 98 + [500.5, 900.0]))
    merge_timing(run, _timing(50, 1, [20.5] * 50))
    assert (run.ticks, run.overruns, run.skipped_ticks) == (150, 4, 8)
    assert run.lateness.count == 150
    assert run.lateness.summary_us()["max"] == pytest.approx(900.0)
    assert run.lateness.percentile_s(50) == pytest.approx(10e-6)
    assert run.lateness.percentile_s(99) == pytest.approx(500e-6)  # rank 149 of 150
    assert run.compute.summary_us()["max"] == pytest.approx(1800.0)
    assert run.summary()["overrun_pct"] == pytest.approx(100 * 4 / 150)


def test_floor_ratios_compare_overrun_rates_and_lateness_and_state_the_criterion() -> None:
    from hil.cli.bench import floor_ratios

    floor = _timing(1000, 10, [5.5] * 980 + [100.5] * 20)  # 1 %, p99 100 us
    rig = _timing(1000, 12, [5.5] * 980 + [300.5] * 20)  # 1.2 %, p99 300 us
    r = floor_ratios(rig, floor)
    assert r["overrun_rate"] == pytest.approx(1.2)
    assert r["wake_lateness_p99"] == pytest.approx(3.0)
    assert r["within_floor"]
    assert not floor_ratios(_timing(1000, 13, [5.0]), floor)["within_floor"]  # 1.3 % > 1.2 % + 0.01 pp
    quiet = _timing(1000, 0, [0.5] * 1000)  # no overrun, lateness in the 0 us bin
    r = floor_ratios(_timing(1000, 0, [5.0]), quiet)
    assert r["overrun_rate"] is None and r["wake_lateness_p99"] is None and r["within_floor"]


def test_the_bare_loop_accounts_for_every_deadline() -> None:
    from hil.cli.bench import bare_loop

    timing = bare_loop(1e-3, 0.05)
    assert timing.ticks <= 50
    assert timing.ticks + timing.skipped_ticks >= 50  # each deadline was woken for or skipped
    assert timing.lateness.count == timing.ticks
    assert timing.compute.count == 0  # no work


def test_bench_loop_reports_the_rig_the_floor_and_the_law_step_in_one_run(tmp_path: Path) -> None:
    from hil.cli import main

    out = tmp_path / "loop.json"
    assert main(["bench", "loop", "--duration", "0.2", "--round", "0.1", "--no-telemetry", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["rounds"] == 2
    for node in ("controller", "emulator"):
        assert {"ticks", "overruns", "compute_us", "io_us", "wake_lateness_us"} <= set(result[node])
        assert 0 < result[node]["ticks"] <= 200
    assert 0 < result["floor"]["ticks"] <= 200
    assert {"overrun_rate", "wake_lateness_p99", "within_floor"} <= set(result["floor_ratio"])
    assert result["law_step_us"]["kernel"] > 0 and result["law_step_us"]["reference"] > 0
    # Every command the plant applied has its latency: after a feedback sample, at a substep boundary.
    assert 0 < result["commands_applied"] <= result["emulator"]["ticks"]
    assert {"p50", "p99", "max"} <= set(result["command_latency_us"])
    assert 0 < result["command_latency_us"]["p50"] <= result["command_latency_us"]["max"]


def test_a_finished_rounds_nodes_are_freed_between_rounds_though_they_were_frozen_alive() -> None:
    """A round's nodes are still referenced when the collector is frozen after it; once the next round
    replaces them they are garbage (in reference cycles) and must be freed, not kept for the whole run."""
    import gc
    import weakref

    from hil.cli.bench import collect_between_rounds

    class Node:
        def __init__(self) -> None:
            self.me = self  # a reference cycle, as the nodes' bound methods and views make
            self.bins = [0] * 50_000

    was_enabled = gc.isenabled()
    gc.disable()
    try:
        node = Node()
        alive = weakref.ref(node)
        collect_between_rounds()  # after the round: node still referenced, so frozen
        del node  # the next round's nodes replace it
        collect_between_rounds()
        assert alive() is None, "a finished round's nodes stay in memory"
    finally:
        gc.unfreeze()
        if was_enabled:
            gc.enable()
