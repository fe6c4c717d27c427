"""The default layout: the map large on the left, plots beside it, the event log below."""

from __future__ import annotations

import rerun.blueprint as rrb


def default_blueprint() -> rrb.Blueprint:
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
    top = rrb.Horizontal(rrb.Spatial2DView(origin="world", name="map"), plots,
                         column_shares=[3, 2])
    return rrb.Blueprint(
        rrb.Vertical(top, rrb.TextLogView(origin="events", name="events"), row_shares=[4, 1]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="step", state="expanded"),
    )
