"""Dashboards for the Rerun viewer, built from the entity contract (``record/contract.py``).

``single_run`` has one panel per recorded entity, in the contract's order: the seed's Figure 3
panels (a)-(d) (tracking, errors with their funnel, v, U(v)), then the NN weight norm, the
adaptive estimates Ξ̂, Ψ, the rates and loop timing, and the event log. ``comparison``
overlays several runs recorded under ``/runs/<label>/`` per panel (the entities marked
``compared``).
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun.blueprint as rrb

from heli_service.record.contract import (
    ENTITY_TABLE,
    EVENTS_ENTITY,
    EVENTS_PANEL,
    RUNS_ROOT,
    TIME_TIMELINE,
    Entity,
    entity_path,
    run_root,
)


def _axis(entity: Entity) -> rrb.ScalarAxis | None:
    return rrb.ScalarAxis(range=entity.y_range) if entity.y_range else None


def _layout(views: list[rrb.TimeSeriesView], events: rrb.TextLogView) -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Vertical(rrb.Grid(*views, grid_columns=2), events, row_shares=[5, 1]),
        rrb.TimePanel(state="collapsed"),
        collapse_panels=True,
    )


def _window(window_s: float | None) -> rrb.VisibleTimeRange | None:
    """The last ``window_s`` seconds before the time cursor (None: the whole run)."""
    if window_s is None:
        return None
    return rrb.VisibleTimeRange(
        TIME_TIMELINE,
        start=rrb.TimeRangeBoundary.cursor_relative(seconds=-window_s),
        end=rrb.TimeRangeBoundary.cursor_relative(),
    )


def single_run(prefix: str = "", window_s: float | None = None) -> rrb.Blueprint:
    """The dashboard of one run whose entities live under ``prefix`` ("" for a plain run).

    ``window_s``: each panel shows only the last ``window_s`` seconds [s] before the time
    cursor, which follows the newest sample in a live view (``heli monitor --view``).
    """
    views = [
        rrb.TimeSeriesView(
            name=entity.panel,
            origin=entity_path(prefix, entity.path),
            axis_y=_axis(entity),
            time_ranges=_window(window_s),
        )
        for entity in ENTITY_TABLE
    ]
    events = rrb.TextLogView(name=EVENTS_PANEL, origin=entity_path(prefix, EVENTS_ENTITY))
    return _layout(views, events)


def comparison(labels: Sequence[str]) -> rrb.Blueprint:
    """One panel per quantity with every run in ``labels`` (under ``/runs/<label>``) overlaid."""
    origin = entity_path("", RUNS_ROOT)
    views = [
        rrb.TimeSeriesView(
            name=entity.panel,
            origin=origin,
            contents=[entity_path(run_root(label), entity.path) for label in labels],
            axis_y=_axis(entity),
        )
        for entity in ENTITY_TABLE
        if entity.compared
    ]
    events = rrb.TextLogView(
        name=EVENTS_PANEL,
        origin=origin,
        contents=[entity_path(run_root(label), EVENTS_ENTITY) for label in labels],
    )
    return _layout(views, events)
