"""Dashboards for the Rerun viewer.

``single_run`` mirrors the seed's Figure 3, panels (a)-(d) (tracking, errors with their
funnel, v, U(v)), plus the NN weight norm, the adaptive estimates Ξ̂, Ψ, loop timing and the
event log. ``comparison`` overlays several runs recorded under ``/runs/<label>/`` per panel.
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun.blueprint as rrb

from heli_service.record.contract import PANELS


def _axis(y_range: tuple[float, float] | None) -> rrb.ScalarAxis | None:
    return rrb.ScalarAxis(range=y_range) if y_range else None


def single_run(prefix: str = "") -> rrb.Blueprint:
    """The dashboard of one run whose entities live under ``prefix`` ("" for a plain run)."""
    root = f"/{prefix.strip('/')}" if prefix.strip("/") else ""
    views = [
        rrb.TimeSeriesView(name=title, origin=f"{root}/{path}", axis_y=_axis(y_range))
        for title, path, y_range in PANELS
    ]
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Grid(*views, grid_columns=2),
            rrb.TextLogView(name="events", origin=f"{root}/events"),
            row_shares=[5, 1],
        ),
        rrb.TimePanel(state="collapsed"),
        collapse_panels=True,
    )


def comparison(labels: Sequence[str]) -> rrb.Blueprint:
    """One panel per quantity with every run in ``labels`` (under ``/runs/<label>``) overlaid."""
    views = [
        rrb.TimeSeriesView(
            name=title,
            origin="/runs",
            contents=[f"/runs/{label}/{path}" for label in labels],
            axis_y=_axis(y_range),
        )
        for title, path, y_range in PANELS
        if path != "timing"
    ]
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Grid(*views, grid_columns=2),
            rrb.TextLogView(
                name="events", origin="/runs", contents=[f"/runs/{lb}/events" for lb in labels]
            ),
            row_shares=[5, 1],
        ),
        rrb.TimePanel(state="collapsed"),
        collapse_panels=True,
    )
