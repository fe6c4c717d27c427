"""The default layout: the map large on the left, plots beside it, the event log below."""

from __future__ import annotations

import rerun.blueprint as rrb

from .geometry import view_bounds


def default_blueprint(bounds=None) -> rrb.Blueprint:
    """`bounds` ((x0, x1), (y0, y1)) frames the map; None lets the viewer fit the data.

    The map view is rooted at "/" and shows only world/**: a view's own origin is its frame,
    so the mirror that puts y up (geometry.MAP_MIRROR, logged on "world") would not apply
    in a view rooted at "world"."""
    plots = rrb.Vertical(
        rrb.TimeSeriesView(origin="plots", contents=["plots/trace", "plots/robot_trace/**"],
                           name="trace (team, per robot)"),
        rrb.TimeSeriesView(origin="plots", contents=["plots/mse"], name="MSE"),
        rrb.Tabs(
            rrb.TimeSeriesView(origin="plots", contents=["plots/nees"], name="NEES"),
            rrb.TimeSeriesView(origin="plots/mode", name="mode (0 nominal … 5 dead)"),
            rrb.TimeSeriesView(origin="plots/solve_ms", name="solve ms"),
            rrb.TimeSeriesView(origin="plots/plan_age", name="plan age"),
        ),
    )
    framing = None
    if bounds is not None:
        (x0, x1), (y0, y1) = view_bounds(bounds)
        pad = 0.04 * max(x1 - x0, y1 - y0)
        framing = rrb.VisualBounds2D(x_range=[x0 - pad, x1 + pad], y_range=[y0 - pad, y1 + pad])
    top = rrb.Horizontal(rrb.Spatial2DView(origin="/", contents=["/world/**"], name="map",
                                           visual_bounds=framing,
                                           background=(250, 250, 250)), plots,
                         column_shares=[3, 2])
    return rrb.Blueprint(
        rrb.Vertical(top, rrb.TextLogView(origin="events", name="events"), row_shares=[4, 1]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="step", state="expanded"),
    )
