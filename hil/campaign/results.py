"""The results of a campaign: one Parquet dataset, one row per run, written as batches finish.

Layout of an output folder::

    DIR/campaign.toml        the campaign file as run (a resumed campaign must be the same text)
    DIR/manifest.json        name, hash of the file, planned runs and batches
    DIR/results/part-NNNNNN.parquet   the rows of batch NNNNNN (one file per finished batch)

A part is written to a temporary name and renamed into place, so a crash leaves either
the whole batch or none of it.  The writer keeps the set of run keys on disk and drops
every row whose key is already there: a batch delivered twice (a task retried after its
worker died while the first attempt's result still arrived) or re-run by ``--resume``
adds nothing twice.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import fields
from pathlib import Path
from typing import Any

from hil.campaign.model import RESULT_METRIC_NAMES, Campaign, CampaignError
from hil.params import N_CHANNELS, ChannelParameters, RudderParameters

RESULTS_DIR = "results"
MANIFEST = "manifest.json"
CAMPAIGN_COPY = "campaign.toml"

IDENTITY_COLUMNS: tuple[tuple[str, str], ...] = (
    ("run_key", "string"),
    ("batch", "int64"),
    ("scenario", "string"),
    ("law", "string"),
    ("fault", "string"),
    ("fault_kind", "string"),
    ("fault_channel", "int64"),
    ("fault_sensor", "string"),
    ("seed", "int64"),
    ("draw", "int64"),
    ("sensor_seed", "int64"),
)
OUTCOME_COLUMNS: tuple[tuple[str, str], ...] = (
    ("stable", "bool"),
    ("diverged", "bool"),
    ("verdict", "string"),
    ("reasons", "string"),
    ("detected_by", "string"),  # hil.campaign.model.HEALTH_TEXT_NAMES
    ("wall_s", "float64"),
    ("batch_wall_s", "float64"),
    ("worker", "string"),
)
TIMING_COLUMNS: tuple[str, ...] = ("wall_s", "batch_wall_s", "worker")
"""Columns that depend on the machine and the moment, not on the campaign (left out of equality checks)."""


def parameter_columns() -> list[str]:
    """``ch<n>_<field>`` for every ChannelParameters field of the three channels, then ``rudder_<field>``."""
    cols = [f"ch{n + 1}_{f.name}" for n in range(N_CHANNELS) for f in fields(ChannelParameters)]
    return cols + [f"rudder_{f.name}" for f in fields(RudderParameters)]


def fault_parameter_columns(campaign: Campaign) -> list[str]:
    """``fault_<key>`` for every numeric key of any fault case (start_s, bias, current_A, ...)."""
    keys: set[str] = set()
    for case in campaign.faults:
        keys.update(k for k in case.fixed if k not in ("channel", "sensor"))
        keys.update(case.ranges)
    return [f"fault_{k}" for k in sorted(keys)]


def schema(campaign: Campaign) -> Any:
    """The pyarrow schema of the campaign's rows (the same for every part)."""
    import pyarrow as pa

    types = {"string": pa.string(), "int64": pa.int64(), "float64": pa.float64(), "bool": pa.bool_()}
    cols = list(IDENTITY_COLUMNS)
    cols += [(c, "float64") for c in parameter_columns()]
    cols += [(c, "float64") for c in fault_parameter_columns(campaign)]
    cols += [(m, "float64") for m in RESULT_METRIC_NAMES]
    cols += list(OUTCOME_COLUMNS)
    return pa.schema([(name, types[t]) for name, t in cols])


def load_results_campaign(out_dir: str | Path) -> Campaign:
    """The campaign that wrote ``out_dir`` (its copy, with scenario paths resolved as at the first run).

    Raises
    ------
    CampaignError
        ``out_dir`` is not a campaign results folder.
    """
    from hil.campaign.model import parse_campaign

    out = Path(out_dir)
    copy, manifest_path = out / CAMPAIGN_COPY, out / MANIFEST
    if not copy.is_file() or not manifest_path.is_file():
        raise CampaignError(str(out), "", f"no {CAMPAIGN_COPY} and {MANIFEST} here: not a campaign results folder")
    source = str(json.loads(manifest_path.read_text()).get("source", str(copy)))
    base = None if source.startswith(("package:", "<")) else Path(source).parent
    return parse_campaign(copy.read_text(), source=source, base_dir=base)


def read_rows(out_dir: str | Path, columns: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Every row of the dataset in ``out_dir`` (all parts, file order), as dicts."""
    import pyarrow.parquet as pq

    parts = sorted((Path(out_dir) / RESULTS_DIR).glob("part-*.parquet"))
    rows: list[dict[str, Any]] = []
    for part in parts:
        rows.extend(pq.read_table(part, columns=list(columns) if columns else None).to_pylist())
    return rows


class ResultsWriter:
    """Appends batches of rows to the dataset in ``out_dir``, at most one row per run key.

    Parameters
    ----------
    out_dir : path
        Output folder (created).
    campaign : Campaign
        Gives the schema and the manifest.
    resume : bool
        Keep the rows already there (same campaign text required).  Without it an output
        folder that already holds results is refused.

    Raises
    ------
    CampaignError
        Results already there without ``resume``, or written by a different campaign file.
    """

    def __init__(self, out_dir: str | Path, campaign: Campaign, *, resume: bool, n_batches: int) -> None:
        self.out = Path(out_dir)
        self.campaign = campaign
        self.schema = schema(campaign)
        self.parts = self.out / RESULTS_DIR
        manifest_path = self.out / MANIFEST
        existing = sorted(self.parts.glob("part-*.parquet")) if self.parts.is_dir() else []
        if manifest_path.exists():
            manifest = json.loads(manifest_path.read_text())
            if manifest.get("sha256") != campaign.text_sha256:
                raise CampaignError(
                    campaign.source,
                    "",
                    f"{self.out} holds results of a different campaign file "
                    f"({manifest.get('source')}); use another --out",
                )
        if existing and not resume:
            raise CampaignError(
                campaign.source, "", f"{self.out} already holds results: pass --resume or another --out"
            )
        self.parts.mkdir(parents=True, exist_ok=True)
        for tmp in self.parts.glob("*.tmp"):
            tmp.unlink()  # a write that an interruption cut short: its batch is re-run
        (self.out / CAMPAIGN_COPY).write_text(campaign.text)
        manifest_path.write_text(
            json.dumps(
                {
                    "name": campaign.name,
                    "source": campaign.source,
                    "sha256": campaign.text_sha256,
                    "n_runs": campaign.n_runs,
                    "n_batches": n_batches,
                },
                indent=2,
            )
            + "\n"
        )
        self.done: set[str] = {r["run_key"] for r in read_rows(self.out, ["run_key"])}

    def write(self, batch: int, rows: Iterable[Mapping[str, Any]]) -> int:
        """Write the rows of ``batch`` whose run key is not there yet; returns how many were written."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        new = [dict(r) for r in rows if r["run_key"] not in self.done]
        if not new:
            return 0
        keys = [r["run_key"] for r in new]
        if len(set(keys)) != len(keys):
            raise ValueError(f"batch {batch} has a run key twice")
        name = f"part-{batch:06d}"
        path, n = self.parts / f"{name}.parquet", 1
        while path.exists():  # some of this batch's rows were there already: a second part
            path, n = self.parts / f"{name}-{n}.parquet", n + 1
        tmp = path.with_suffix(".tmp")
        pq.write_table(pa.Table.from_pylist(new, schema=self.schema), tmp)
        with tmp.open("rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        self.done.update(keys)
        return len(new)


__all__ = [
    "ResultsWriter",
    "fault_parameter_columns",
    "load_results_campaign",
    "parameter_columns",
    "read_rows",
    "schema",
]
