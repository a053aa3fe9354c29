"""Shared pieces of the campaign tests: the small campaigns, the serial reference rows, row comparison."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from hil.campaign import Campaign, load_campaign
from hil.campaign.execute import run_campaign
from hil.campaign.results import TIMING_COLUMNS, read_rows

DATA = Path(__file__).parent / "data"


def rows_by_key(out_dir: Path) -> dict[str, dict[str, Any]]:
    """The dataset's rows by run key, machine-dependent columns left out; fails on a duplicate key."""
    rows = read_rows(out_dir)
    keys = [r["run_key"] for r in rows]
    assert len(keys) == len(set(keys)), "a run key is written twice"
    return {r["run_key"]: {k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows}


@pytest.fixture(scope="session")
def tiny() -> Campaign:
    return load_campaign(DATA / "tiny.toml")


@pytest.fixture(scope="session")
def long_campaign() -> Campaign:
    return load_campaign(DATA / "long.toml")


@pytest.fixture(scope="session")
def tiny_serial(tiny: Campaign, tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    out = tmp_path_factory.mktemp("tiny-serial")
    run_campaign(tiny, out, progress=False)
    return rows_by_key(out)


@pytest.fixture(scope="session")
def long_serial(long_campaign: Campaign, tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    out = tmp_path_factory.mktemp("long-serial")
    run_campaign(long_campaign, out, progress=False)
    return rows_by_key(out)
