"""Dashboards for the Rerun viewer, built from the entity contract (``record/contract.py``).

``single_run`` has one panel per recorded entity, in the contract's order: the seed's Figure 3
panels (a)-(d) (tracking, errors with their funnel, v, U(v)), then the NN weight norm, the
adaptive estimates Ξ̂, Ψ, the rates and loop timing, and the event log. ``live_run`` has the
same panels over a live view's one entity, following the newest sample. ``comparison``
overlays several runs recorded under ``/runs/<label>/`` per panel (the entities marked
``compared``): each run's funnel in that run's colour, and, given the runs' data
(:func:`heli_service.record.figure.panel_ranges`, ``free_corner``), each panel's y range and
its legend in the right-hand corner the data leave free (the transient is at the left).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from rerun.blueprint.api import VisualizerLike

from heli_service.core.model import SEED_U_MAX_V
from heli_service.record.contract import (
    ENTITY_TABLE,
    ERROR_WINDOW_S,
    EVENTS_ENTITY,
    EVENTS_PANEL,
    FIGURE_PANELS,
    LIVE_ENTITY,
    LIVE_SLICES,
    LIVE_WINDOW_S,
    RUNS_ROOT,
    TIME_TIMELINE,
    Entity,
    entity_path,
    panel_range,
    run_colors,
    run_root,
)

#: Legend corners by name (``heli_service.record.figure.free_corner``'s answers).
CORNERS = {
    "right_top": rrb.components.Corner2D.RightTop,
    "right_bottom": rrb.components.Corner2D.RightBottom,
}
#: Line widths in the comparison's funnel panels: the error, then its bound ±I.
ERROR_WIDTH, BOUND_WIDTH = 2.0, 1.0


def _axis(
    entity: Entity, volts_v: float, y_range: tuple[float, float] | None = None
) -> rrb.ScalarAxis | None:
    chosen = y_range or panel_range(entity, volts_v)
    return rrb.ScalarAxis(range=chosen) if chosen else None


def _run_colors(
    labels: Sequence[str], having: Sequence[str], funnels: Sequence[str], entity: Entity
) -> dict[rr.datatypes.EntityPathLike, VisualizerLike]:
    """Every run of ``having`` (of ``labels``) in its own colour on this panel: its series in
    the run's colours (:func:`~heli_service.record.contract.run_colors`), and where it has a
    funnel (``funnels``), the error and its ±I in the run's colour of the axis, the bound
    thinner (the recording draws every bound in one grey)."""
    overrides: dict[rr.datatypes.EntityPathLike, VisualizerLike] = {}
    for index, label in enumerate(labels):
        if label not in having:
            continue
        colors = run_colors(entity, index)
        path = entity_path(run_root(label), entity.path)
        if label in funnels:
            overrides[path] = rr.SeriesLines(
                colors=np.full(len(entity.series), colors[0], dtype=np.uint32),
                widths=[ERROR_WIDTH] + [BOUND_WIDTH] * (len(entity.series) - 1),
            )
        else:
            overrides[path] = rr.SeriesLines(colors=np.array(colors, dtype=np.uint32))
    return overrides


def _time_range(entity: Entity) -> rrb.VisibleTimeRange | None:
    """The error panels' first :data:`ERROR_WINDOW_S` seconds (the others: the whole run)."""
    if not entity.path.startswith("error/"):
        return None
    return rrb.VisibleTimeRange(
        TIME_TIMELINE,
        start=rrb.TimeRangeBoundary.absolute(seconds=0.0),
        end=rrb.TimeRangeBoundary.absolute(seconds=ERROR_WINDOW_S),
    )


def _layout(
    views: list[tuple[str, rrb.TimeSeriesView]], events: rrb.TextLogView, live: bool = False
) -> rrb.Blueprint:
    """Two tabs of panels over the events: the figure's (a)-(j) (:data:`FIGURE_PANELS`: three
    rows of two, each ~250 px at 1000 px), then the law's internals; the time panel on the
    run's own timeline; ``views`` are (entity sub-path, its view). A live view follows the newest sample (a viewer would otherwise pick
    ``log_time`` and play a stream from its start, ever further behind)."""
    time_panel = (
        rrb.TimePanel(state="collapsed", timeline=TIME_TIMELINE, play_state="following")
        if live
        else rrb.TimePanel(state="collapsed", timeline=TIME_TIMELINE)
    )
    figure = [view for path, view in views if path in FIGURE_PANELS]
    rest = [view for path, view in views if path not in FIGURE_PANELS]
    tabs = rrb.Tabs(
        rrb.Grid(*figure, grid_columns=2, name="figure (a)-(j)"),
        rrb.Grid(*rest, grid_columns=2, name="internals"),
        active_tab=0,
    )
    return rrb.Blueprint(
        rrb.Vertical(tabs, events, row_shares=[6, 1]),
        time_panel,
        collapse_panels=True,
    )


def _view(entity: Entity, **kwargs) -> tuple[str, rrb.TimeSeriesView]:
    """``entity``'s panel, with its sub-path (which tab it goes in)."""
    return entity.path, rrb.TimeSeriesView(**kwargs)


def _window(window_s: float) -> rrb.VisibleTimeRange:
    """The last ``window_s`` seconds [s] before the time cursor."""
    return rrb.VisibleTimeRange(
        TIME_TIMELINE,
        start=rrb.TimeRangeBoundary.cursor_relative(seconds=-window_s),
        end=rrb.TimeRangeBoundary.cursor_relative(),
    )


def single_run(
    prefix: str = "", volts_v: float = SEED_U_MAX_V, entities: Sequence[Entity] = ENTITY_TABLE
) -> rrb.Blueprint:
    """The dashboard of one run whose entities live under ``prefix`` ("" for a plain run), its
    voltage panels scaled to the plant's largest limit ``volts_v`` [V]: a panel per entity of
    ``entities`` (the run's law's: :func:`~heli_service.record.contract.entities_of`)."""
    views = [
        _view(
            entity,
            name=entity.panel,
            origin=entity_path(prefix, entity.path),
            axis_y=_axis(entity, volts_v),
            time_ranges=_time_range(entity),
            # the transient is at the left: the legend in the top right corner
            plot_legend=rrb.PlotLegend(corner=CORNERS["right_top"]),
        )
        for entity in entities
    ]
    events = rrb.TextLogView(name=EVENTS_PANEL, origin=entity_path(prefix, EVENTS_ENTITY))
    return _layout(views, events)


def live_run(
    window_s: float = LIVE_WINDOW_S,
    volts_v: float = SEED_U_MAX_V,
    entities: Sequence[Entity] = ENTITY_TABLE,
) -> rrb.Blueprint:
    """The dashboard of a run in progress (``heli monitor --view``): the panels of
    :func:`single_run` for ``entities`` (the run's law's), each showing its series of the one
    live entity (:data:`~heli_service.record.contract.LIVE_ENTITY`, which carries every
    entity's), over the last ``window_s`` seconds [s] before the newest sample, its voltage
    panels scaled to ``volts_v`` [V]. A panel's title names its series; the legend is off (it
    would list the hidden series of every other panel)."""
    width = sum(len(entity.series) for entity in ENTITY_TABLE)
    views = []
    for entity in entities:
        # the live entity's columns of this entity (a law without a funnel: e, not ±I)
        mine = range(width)[LIVE_SLICES[entity.path]][: len(entity.series)]
        shown = [column in mine for column in range(width)]
        views.append(
            _view(
                entity,
                name=entity.panel,
                origin="/",
                contents=[entity_path("", LIVE_ENTITY)],
                axis_y=_axis(entity, volts_v),
                time_ranges=_window(window_s),
                plot_legend=rrb.PlotLegend(visible=False),
                overrides={entity_path("", LIVE_ENTITY): rr.SeriesLines(visible_series=shown)},
            )
        )
    events = rrb.TextLogView(name=EVENTS_PANEL, origin=entity_path("", EVENTS_ENTITY))
    return _layout(views, events, live=True)


def comparison(
    labels: Sequence[str],
    y_ranges: Mapping[str, tuple[float, float]] | None = None,
    legend_corners: Mapping[str, str] | None = None,
    volts_v: float = SEED_U_MAX_V,
    entities: Mapping[str, Sequence[Entity]] | None = None,
) -> rrb.Blueprint:
    """One panel per quantity with every run in ``labels`` (under ``/runs/<label>``) overlaid.

    ``y_ranges`` (entity sub-path → (lo, hi)) replaces a panel's range in the contract;
    ``legend_corners`` (sub-path → a key of :data:`CORNERS`) places its legend; the other
    voltage panels are scaled to the plants' largest limit ``volts_v`` [V]. ``entities``
    (label → the entities of that run's law; None: every entity for every run) decides which
    runs a panel shows: a panel no run has is left out, and a run's funnel is coloured only
    where it has one.
    """
    origin = entity_path("", RUNS_ROOT)
    y_ranges = y_ranges or {}
    legend_corners = legend_corners or {}
    of_run = {
        label: {e.path: e for e in (entities or {}).get(label, ENTITY_TABLE)} for label in labels
    }
    views = []
    for entity in ENTITY_TABLE:
        having = [label for label in labels if entity.path in of_run[label]]
        if not entity.compared or not having:
            continue
        funnels = [label for label in having if of_run[label][entity.path].funnel]
        views.append(
            _view(
                entity,
                name=entity.panel if funnels else of_run[having[0]][entity.path].panel,
                origin=origin,
                contents=[entity_path(run_root(label), entity.path) for label in having],
                axis_y=_axis(entity, volts_v, y_ranges.get(entity.path)),
                plot_legend=(
                    rrb.PlotLegend(corner=CORNERS[legend_corners[entity.path]])
                    if entity.path in legend_corners
                    else None
                ),
                time_ranges=_time_range(entity),
                overrides=_run_colors(labels, having, funnels, entity),
            )
        )
    events = rrb.TextLogView(
        name=EVENTS_PANEL,
        origin=origin,
        contents=[entity_path(run_root(label), EVENTS_ENTITY) for label in labels],
    )
    return _layout(views, events)
