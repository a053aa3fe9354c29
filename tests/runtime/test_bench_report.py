"""What ``hil bench loop`` reports besides the loop's own timing."""

from __future__ import annotations

from collections import namedtuple

from hil.cli.bench import steal_fraction

Times = namedtuple("Times", "user nice system idle iowait irq softirq steal")


def test_steal_fraction_is_the_stolen_share_of_all_cpu_time_between_two_samples() -> None:
    before = Times(100, 0, 10, 500, 0, 0, 0, 20)
    after = Times(160, 0, 20, 520, 0, 0, 0, 30)  # 100 s of CPU time passed, 10 of them stolen
    assert steal_fraction(before, after) == 0.1
    assert steal_fraction(before, before) is None


def test_no_steal_field_means_not_reported() -> None:
    NoSteal = namedtuple("NoSteal", "user system idle")
    assert steal_fraction(NoSteal(1, 1, 1), NoSteal(2, 2, 2)) is None
