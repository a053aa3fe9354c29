"""Standard schemas, schema validation and the blueprint built from them."""

from __future__ import annotations

import pytest
import rerun.blueprint as rrb

from hil.params import N_CHANNELS
from hil.telemetry import (
    FRAME_CAUSES,
    VIEWS,
    SchemaError,
    Series,
    TelemetrySchema,
    build_blueprint,
    controller_schema,
    plant_schema,
)
from hil.telemetry.blueprint import view_contents

CHANNELS = range(1, N_CHANNELS + 1)


def test_controller_schema_declares_everything_the_dashboards_need() -> None:
    names = set(controller_schema().names)
    required = {"rudder_command", "rudder_measured", "rudder_estimated", "force_spread"}
    for n in CHANNELS:
        required |= {
            f"force_{n}",
            f"position_{n}",
            f"pressure_{n}",
            f"spool_{n}",
            f"current_{n}",
            f"error_norm_{n}",
            f"sync_error_norm_{n}",
            f"sliding_{n}",
            f"switching_{n}",
            f"z_{n}",
            f"health_{n}",
        }
    required |= {"wake_lateness", "compute_time", "io_time", "overruns", "bus_load"}
    required |= {f"frames_{cause}" for cause in FRAME_CAUSES}
    assert required <= names


def test_plant_schema_declares_the_truth() -> None:
    names = set(plant_schema().names)
    required = {"rudder_truth", "force_spread", "faults_active"}
    for n in CHANNELS:
        required |= {f"force_{n}", f"position_{n}", f"pressure_{n}", f"spool_{n}", f"current_{n}", f"mode_{n}"}
    assert required <= names


def test_controller_and_plant_entities_do_not_collide() -> None:
    ctrl = {g.entity_path for g in controller_schema().groups}
    plant = {g.entity_path for g in plant_schema().groups}
    assert not ctrl & plant


def test_index_lookup_and_missing_name() -> None:
    schema = controller_schema()
    assert schema.series[schema.index("force_2")].label == "F2"
    with pytest.raises(KeyError, match="no series 'force_9'"):
        schema.index("force_9")


@pytest.mark.parametrize(
    ("series", "reason"),
    [
        ([Series("a", "/a", "N", "a", "forces"), Series("a", "/b", "N", "a", "forces")], "duplicate series name"),
        ([Series("a", "/g", "N", "a", "forces"), Series("b", "/g", "m", "b", "forces")], "mixes units"),
        ([Series("a", "/telemetry/s/dropped", "", "a", "drops")], "reserved path"),
        ([], "no series"),
    ],
)
def test_schema_validation(series: list[Series], reason: str) -> None:
    with pytest.raises(SchemaError, match=reason):
        TelemetrySchema("s", series)


@pytest.mark.parametrize(
    ("kwargs", "reason"),
    [
        ({"name": "Bad Name"}, "series name"),
        ({"entity_path": "no/leading/slash"}, "entity path"),
        ({"entity_path": "/has space"}, "entity path"),
        ({"scale": 0.0}, "scale"),
    ],
)
def test_series_validation(kwargs: dict[str, object], reason: str) -> None:
    base: dict[str, object] = {"name": "ok", "entity_path": "/ok", "unit": "", "label": "ok", "view": "forces"}
    base.update(kwargs)
    with pytest.raises(SchemaError, match=reason):
        Series(**base)  # type: ignore[arg-type]


def test_every_entity_lands_in_exactly_one_view() -> None:
    schemas = [controller_schema(), plant_schema()]
    contents = view_contents(schemas)
    placed = [path for paths in contents.values() for path in paths]
    expected = {g.entity_path for s in schemas for g in s.groups} | {s.drop_entity_path for s in schemas}
    assert sorted(placed) == sorted(expected)
    assert set(contents) == set(VIEWS)
    # Estimate and truth share the plot.
    assert contents["rudder"] == ["/rudder/angle/controller", "/rudder/angle/plant"]
    assert contents["forces"] == ["/force/controller", "/force/plant"]


def test_unknown_view_key_is_rejected() -> None:
    schema = TelemetrySchema("s", [Series("a", "/a", "", "a", "no_such_view")])
    with pytest.raises(KeyError, match="unknown view"):
        view_contents([schema])


def test_blueprint_builds() -> None:
    assert isinstance(build_blueprint(), rrb.Blueprint)
