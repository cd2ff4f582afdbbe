"""The static scene the viewer draws once: roads (ribbons along their centre lines) and boxes.

`static_layout_of(source)` reads it from a sensor source that has a town layout (the built-in
synthetic town: `source.layout` with its roads and road segments, `source.scenery` with static
boxes); any other source (OPV2V, none) gives None, and the viewer draws no town.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BUILDING_KINDS = ("building", "wall")
"""Static box kinds drawn as buildings; the other kinds (poles, trees) are street furniture."""


@dataclass
class StaticLayout:
    """Roads and static boxes in the world frame (metres).

    `road_strips` is a list of (K, 3) centre-line polylines with `road_half_widths_m` (R,) the
    kerb distance of each; `box_centers_m` (M, 3), `box_half_sizes_m` (M, 3) axis-aligned static
    boxes with `box_is_building` (M,) bool.
    """

    road_strips: list[np.ndarray]
    road_half_widths_m: np.ndarray
    box_centers_m: np.ndarray
    box_half_sizes_m: np.ndarray
    box_is_building: np.ndarray


def static_layout_of(source, *, step_m: float = 10.0) -> StaticLayout | None:
    """The town's roads and static boxes when `source` has a town layout, else None."""
    layout = getattr(source, "layout", None)
    scenery = getattr(source, "scenery", None)
    if layout is None or not hasattr(layout, "ns_roads"):
        return None
    strips, widths = _road_strips(layout, step_m=step_m)
    if scenery is not None and len(scenery.kinds):
        lows, highs = np.asarray(scenery.lows, float), np.asarray(scenery.highs, float)
        centers, halves = (lows + highs) / 2.0, (highs - lows) / 2.0
        building = np.isin(np.asarray(scenery.kinds), [_kind_code(kind) for kind in BUILDING_KINDS])
    else:
        centers = halves = np.zeros((0, 3))
        building = np.zeros(0, bool)
    return StaticLayout(strips, np.asarray(widths, float), centers, halves, building)


def _kind_code(kind: str) -> int:
    from adamap.world.scenery import KINDS

    return KINDS.index(kind)


def _road_strips(layout, *, step_m: float) -> tuple[list[np.ndarray], list[float]]:
    """One polyline per existing grid segment of every road, on the ground."""
    strips, widths = [], []
    xs, ys = layout.xs, layout.ys
    for i, road in enumerate(layout.ns_roads):
        for j in range(len(ys) - 1):
            if layout.ns_segment[i, j]:
                strips.append(_on_ground(layout, np.full(2, road.offset_m), ys[j:j + 2], step_m))
                widths.append(road.half_width_m)
    for j, road in enumerate(layout.ew_roads):
        for i in range(len(xs) - 1):
            if layout.ew_segment[j, i]:
                strips.append(_on_ground(layout, xs[i:i + 2], np.full(2, road.offset_m), step_m))
                widths.append(road.half_width_m)
    return strips, widths


def _on_ground(layout, x_ends: np.ndarray, y_ends: np.ndarray, step_m: float) -> np.ndarray:
    length = float(np.hypot(x_ends[1] - x_ends[0], y_ends[1] - y_ends[0]))
    count = max(2, int(np.ceil(length / step_m)) + 1)
    xy = np.stack([np.linspace(*x_ends, count), np.linspace(*y_ends, count)], axis=1)
    return np.column_stack([xy, layout.ground.height(xy) + 0.02])
