"""The viewer's default layout: the 3D map beside the latency, bytes and edge plots."""

from __future__ import annotations

import rerun.blueprint as rrb


def default_blueprint() -> rrb.Blueprint:
    """3D map on the left (3/5 of the width), per-CAV latency, bytes and the edge's timings on the right."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="Map"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="metrics/latency_ms", name="End-to-end latency per CAV (ms)"),
                rrb.TimeSeriesView(origin="metrics/bytes", name="Report bytes per CAV"),
                rrb.TimeSeriesView(origin="metrics/edge", name="Edge per frame"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )
