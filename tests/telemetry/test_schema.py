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
    required |= {"wake_lateness", "compute_time", "io_time", "overruns"}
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


def test_the_tick_writes_feedback_and_law_outputs_through_contiguous_views() -> None:
    from hil.telemetry.schema import FEEDBACK_SERIES, LAW_OUTPUT_SERIES, LAW_ROWS_WIDTH

    schema = controller_schema()
    assert schema.contiguous(FEEDBACK_SERIES).stop - schema.contiguous(FEEDBACK_SERIES).start == 4 * N_CHANNELS
    assert schema.contiguous(LAW_OUTPUT_SERIES).stop - schema.contiguous(LAW_OUTPUT_SERIES).start == 6 * N_CHANNELS
    rows = schema.input_slice("law_rows")
    assert rows.stop - rows.start == LAW_ROWS_WIDTH and schema.n_fields == len(schema.series) + LAW_ROWS_WIDTH + 6
    with pytest.raises(SchemaError, match="not contiguous"):
        schema.contiguous(["force_1", "force_3"])
    with pytest.raises(KeyError, match="no input"):
        schema.input_slice("nope")


def test_controller_derivation_equals_an_independent_computation() -> None:
    import pickle

    import numpy as np

    schema = pickle.loads(pickle.dumps(controller_schema()))  # as the publisher process gets it
    rng = np.random.default_rng(7)
    values = rng.standard_normal((50, schema.n_fields))
    values[:, schema.input_slice("state_scale")] = rng.uniform(1e-3, 1e7, 6)
    f = [schema.index(f"force_{n}") for n in CHANNELS]
    values[3, f[1]] = np.nan  # one force missing
    values[4, f] = np.nan  # no force frame this tick
    schema.derive(schema, values)
    rows = values[:, schema.input_slice("law_rows")].reshape(50, 13, 6)
    scale = values[:, schema.input_slice("state_scale")]
    for k in range(50):
        assert values[k, schema.index("rudder_estimated")] == pytest.approx(rows[k, 0:3, 0].mean(), rel=1e-12)
        finite = [values[k, c] for c in f if np.isfinite(values[k, c])]
        spread = values[k, schema.index("force_spread")]
        assert np.isnan(spread) if not finite else spread == pytest.approx(max(finite) - min(finite), rel=1e-12)
        for c in range(N_CHANNELS):
            e = np.linalg.norm(rows[k, 4 + c] / scale[k])
            de = np.linalg.norm(rows[k, 7 + c] / scale[k])
            assert values[k, schema.index(f"error_norm_{c + 1}")] == pytest.approx(e, rel=1e-12)
            assert values[k, schema.index(f"sync_error_norm_{c + 1}")] == pytest.approx(de, rel=1e-12)


def test_frame_causes_follow_the_codecs_status_order() -> None:
    """The controller copies the codec's counts into the row in one store: the orders must agree."""
    from hil.wire.codec import FrameCodec, RxStatus

    assert tuple(s.value for s in RxStatus) == FRAME_CAUSES
    assert tuple(s.value for s in FrameCodec().counts) == FRAME_CAUSES


def test_plant_derivation_gives_exactly_the_plants_own_values() -> None:
    """The emulator pushes the raw state; the publisher's forces must be the plant's, to the bit."""
    import pickle

    import numpy as np

    from hil.params import RigParameters
    from hil.telemetry.schema import PLANT_TICK_SERIES
    from plant_emulator.model import Plant

    params = RigParameters.paper()
    plant = Plant(params)
    schema = pickle.loads(pickle.dumps(plant_schema()))
    assert schema.contiguous(PLANT_TICK_SERIES).stop - schema.contiguous(PLANT_TICK_SERIES).start == 8
    rows, states = [], []
    for k in range(40):
        plant.step(np.array([0.01, 0.012, 0.008]) * np.sin(k / 5.0), 1e-3)
        row = np.full(schema.n_fields, np.nan)
        plant.copy_state_into(row[schema.input_slice("state")])
        row[schema.input_slice("stiffness")] = [c.stiffness for c in params.channels]
        row[schema.input_slice("lever")] = params.rudder.lever_arm
        rows.append(row)
        states.append(plant.state)
    values = np.array(rows)
    schema.derive(schema, values)
    for k, st in enumerate(states):

        def col(stem: str, v: np.ndarray = values[k]) -> np.ndarray:
            return v[[schema.index(f"{stem}_{n}") for n in CHANNELS]]

        assert values[k, schema.index("rudder_truth")] == st.theta_rad
        np.testing.assert_array_equal(col("force"), st.force_N)
        np.testing.assert_array_equal(col("position"), st.position_m)
        np.testing.assert_array_equal(col("pressure"), st.load_pressure_Pa)
        np.testing.assert_array_equal(col("spool"), st.spool_m)
        assert values[k, schema.index("force_spread")] == st.force_N.max() - st.force_N.min()
    assert np.ptp(values[:, schema.index("force_1")]) > 0.0


def test_packer_stores_a_contiguous_block_of_the_row_and_refuses_anything_else() -> None:
    import numpy as np

    from hil.telemetry.schema import PLANT_TICK_SERIES

    schema = plant_schema()
    row = np.zeros(schema.n_fields)
    schema.packer(PLANT_TICK_SERIES, row)(1.0, 2.0, 3.0, 0, 1, 2, 4, 3e-4)
    np.testing.assert_array_equal(row[schema.contiguous(PLANT_TICK_SERIES)], [1, 2, 3, 0, 1, 2, 4, 3e-4])
    assert np.count_nonzero(row) == 7
    with pytest.raises(SchemaError, match="not contiguous"):
        schema.packer(["current_1", "mode_1"], row)
    with pytest.raises(ValueError, match="contiguous float64 row"):
        schema.packer(PLANT_TICK_SERIES, np.zeros(schema.n_fields, dtype=np.float32))
