"""The viewer layout, sent once at start so nobody has to arrange panels by hand.

Every :class:`~hil.telemetry.schema.Series` names a view key; the blueprint puts each
entity in the view its series name, so controller and plant quantities of the same
kind (estimate vs truth) share a plot. Both processes of a run send the same
blueprint (built from both standard schemas), so whichever arrives last changes nothing.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from types import MappingProxyType
from typing import TYPE_CHECKING

from hil.telemetry.schema import TelemetrySchema, controller_schema, plant_schema

if TYPE_CHECKING:
    import rerun.blueprint as rrb

#: View key -> title, grouped by tab. The order is the on-screen order.
VIEWS: Mapping[str, str] = MappingProxyType(
    {
        "rudder": "Rudder angle: command / measured / estimated / truth [deg]",
        "forces": "Actuator forces F1-F3 [N]",
        "spread": "Force spread max-min [N]",
        "positions": "Piston positions [mm]",
        "pressures": "Load pressures [bar]",
        "spools": "Spool positions [um]",
        "currents": "Servo currents [mA]",
        "law_errors": "Law: |e_n| and |Δe_n|",
        "law_sliding": "Law: s_n, switching term, z_n",
        "health": "Health (0 ok 1 suspect 2 failed 3 readmitting), plant modes, faults",
        "loop": "Loop timing: wake lateness, compute, I/O [us]",
        "overruns": "Overruns (cumulative)",
        "frames": "Received frames by check result (cumulative)",
        "bus_load": "Bus load [%]",
        "drops": "Telemetry rows dropped (cumulative)",
        "bus_messages": "Decoded bus signals: one plot per message",
    }
)

#: View keys drawn as one plot per entity (e.g. one per CAN message), titled by the entity path.
PER_ENTITY_VIEWS: frozenset[str] = frozenset({"bus_messages"})

_TABS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("Rudder & force fight", ("rudder", "forces", "spread")),
    ("Channels", ("positions", "pressures", "spools", "currents")),
    ("Law", ("law_errors", "law_sliding", "health")),
    ("Loop & bus", ("loop", "overruns", "frames", "bus_load", "drops")),
    ("Bus messages", ("bus_messages",)),
)


def view_contents(schemas: Iterable[TelemetrySchema]) -> dict[str, list[str]]:
    """Entity paths shown by each view key, in first-declared order."""
    contents: dict[str, list[str]] = {key: [] for key in VIEWS}
    for schema in schemas:
        for group in schema.groups:
            for series in group.series:
                if series.view not in contents:
                    raise KeyError(
                        f"schema {schema.source!r}: series {series.name!r} names unknown view {series.view!r}"
                    )
                paths = contents[series.view]
                if group.entity_path not in paths:
                    paths.append(group.entity_path)
        contents["drops"].append(schema.drop_entity_path)
    return contents


def build_blueprint(schemas: Iterable[TelemetrySchema] | None = None) -> rrb.Blueprint:
    """The rig's blueprint: four tabs of time-series plots beside an events log.

    Parameters
    ----------
    schemas : iterable of TelemetrySchema, optional
        Schemas whose entities are laid out. Default: :func:`controller_schema` and
        :func:`plant_schema` (so every process of a run sends the same layout).

    Returns
    -------
    rerun.blueprint.Blueprint
    """
    # Imported here: the real-time process imports this package but never loads Rerun.
    import rerun.blueprint as rrb

    chosen = list(schemas) if schemas is not None else [controller_schema(), plant_schema()]
    contents = view_contents(chosen)
    tabs = []
    for tab_name, keys in _TABS:
        views = []
        for key in keys:
            if key in PER_ENTITY_VIEWS:
                views += [rrb.TimeSeriesView(origin="/", contents=[path], name=path) for path in contents[key]]
            elif contents[key]:
                views.append(rrb.TimeSeriesView(origin="/", contents=contents[key], name=VIEWS[key]))
        if views:
            tabs.append(rrb.Grid(*views, name=tab_name))
    events = rrb.TextLogView(origin="/events", contents=[s.event_entity_path for s in chosen], name="Events")
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Tabs(*tabs), events, column_shares=[3, 1]),
        rrb.TimePanel(timeline="sim_time"),
        collapse_panels=False,
    )
