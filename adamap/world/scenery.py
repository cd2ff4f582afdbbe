"""Static scenery of the town: ground, buildings, walls, poles and trees, and its HD map.

Every static object is an axis-aligned box in the world (`StaticBoxes`); trees are a trunk box and
an octahedral crown whose bounding box is also listed, so that the HD map (`TownBackground`) can
tell any point on static scenery from one on a vehicle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from adamap.world.layout import SIDEWALK_M, Layout
from adamap.world.meshes import Mesh, box, diamond, merge

KINDS = ("building", "wall", "pole", "trunk", "crown")
"""Kinds of static objects; the index is the kind code."""
_REFLECTIVITY = {"building": 0.45, "wall": 0.4, "pole": 0.55, "trunk": 0.3, "crown": 0.25}
GROUND_REFLECTIVITY = 0.2
"""Reflectivity of the road and ground."""


@dataclass
class StaticBoxes:
    """Static objects: `lows` (M, 3) and `highs` (M, 3) box corners in metres, `kinds` (M,) codes."""

    lows: np.ndarray
    highs: np.ndarray
    kinds: np.ndarray

    def __len__(self) -> int:
        return len(self.kinds)


class _Collector:
    def __init__(self, layout: Layout):
        self.ground = layout.ground
        self.lows, self.highs, self.kinds = [], [], []

    def add(self, kind: str, x0, x1, y0, y1, height_m, *, base_m=None):
        corners = np.array([[x0, y0], [x0, y1], [x1, y0], [x1, y1]])
        ground = self.ground.height(corners)
        z0 = ground.min() - 0.3 if base_m is None else base_m
        z1 = (ground.max() if base_m is None else base_m) + height_m
        self.lows.append([x0, y0, z0])
        self.highs.append([x1, y1, z1])
        self.kinds.append(KINDS.index(kind))

    def boxes(self) -> StaticBoxes:
        return StaticBoxes(np.array(self.lows, float).reshape(-1, 3), np.array(self.highs, float).reshape(-1, 3),
                           np.array(self.kinds, np.int64))


def _split_lots(rng, x0, x1, y0, y1, *, smallest_m=14.0, largest_m=34.0):
    """Recursive split of a block into lots."""
    w, h = x1 - x0, y1 - y0
    if max(w, h) <= largest_m or min(w, h) < smallest_m:
        return [(x0, x1, y0, y1)]
    if w >= h:
        cut = rng.uniform(x0 + smallest_m, x1 - smallest_m) if w > 2 * smallest_m else (x0 + x1) / 2
        return _split_lots(rng, x0, cut, y0, y1) + _split_lots(rng, cut, x1, y0, y1)
    cut = rng.uniform(y0 + smallest_m, y1 - smallest_m) if h > 2 * smallest_m else (y0 + y1) / 2
    return _split_lots(rng, x0, x1, y0, cut) + _split_lots(rng, x0, x1, cut, y1)


def _blocks(layout: Layout) -> list[tuple[float, float, float, float]]:
    """Building areas between the roads (inside the sidewalks), including the rim outside the ring."""
    xs, ys = layout.xs, layout.ys
    hx = [road.half_width_m + SIDEWALK_M for road in layout.ns_roads]
    hy = [road.half_width_m + SIDEWALK_M for road in layout.ew_roads]
    half = layout.size_m / 2
    edges_x = [(-half, xs[0] - hx[0])] + [(xs[i] + hx[i], xs[i + 1] - hx[i + 1]) for i in range(len(xs) - 1)]
    edges_x += [(xs[-1] + hx[-1], half)]
    edges_y = [(-half, ys[0] - hy[0])] + [(ys[j] + hy[j], ys[j + 1] - hy[j + 1]) for j in range(len(ys) - 1)]
    edges_y += [(ys[-1] + hy[-1], half)]
    return [(a, b, c, d) for a, b in edges_x for c, d in edges_y if b - a > 3 and d - c > 3]


def _buildings(rng, collector: _Collector, layout: Layout) -> None:
    for x0, x1, y0, y1 in _blocks(layout):
        if rng.random() < 0.12 and min(x1 - x0, y1 - y0) > 30:
            _park(rng, collector, x0, x1, y0, y1)
            continue
        for lx0, lx1, ly0, ly1 in _split_lots(rng, x0, x1, y0, y1):
            if rng.random() < 0.1:
                continue  # an empty lot: a plaza
            inset = rng.uniform(0.0, 2.0, 4)
            height = float(rng.choice([rng.uniform(6, 14), rng.uniform(14, 30), rng.uniform(30, 50)], p=[0.5, 0.35, 0.15]))
            collector.add("building", lx0 + inset[0], lx1 - inset[1], ly0 + inset[2], ly1 - inset[3], height)


def _park(rng, collector: _Collector, x0, x1, y0, y1) -> None:
    """A walled park with trees."""
    height = float(rng.uniform(1.2, 2.4))
    for a0, a1, b0, b1 in ((x0, x1, y0, y0 + 0.3), (x0, x1, y1 - 0.3, y1), (x0, x0 + 0.3, y0, y1), (x1 - 0.3, x1, y0, y1)):
        collector.add("wall", a0, a1, b0, b1, height)
    for _ in range(int((x1 - x0) * (y1 - y0) / 250)):
        _tree(rng, collector, rng.uniform(x0 + 3, x1 - 3), rng.uniform(y0 + 3, y1 - 3))


def _tree(rng, collector: _Collector, x: float, y: float, *, crown_max_m: float = 2.8) -> None:
    trunk_m = float(rng.uniform(2.2, 3.5))
    crown_m = float(rng.uniform(1.4, crown_max_m))
    base = float(collector.ground.height(np.array([[x, y]]))[0])
    collector.add("trunk", x - 0.18, x + 0.18, y - 0.18, y + 0.18, trunk_m + 0.3, base_m=base - 0.3)
    collector.add("crown", x - crown_m, x + crown_m, y - crown_m, y + crown_m, 2.4 * crown_m,
                  base_m=base + trunk_m - 0.2)


def _street_furniture(rng, collector: _Collector, layout: Layout) -> None:
    """Poles and trees along the sidewalks of every road segment."""
    xs, ys = layout.xs, layout.ys
    for i, road in enumerate(layout.ns_roads):
        for j in range(len(ys) - 1):
            if layout.ns_segment[i, j]:
                y0 = ys[j] + layout.ew_roads[j].half_width_m + 4
                y1 = ys[j + 1] - layout.ew_roads[j + 1].half_width_m - 4
                for side in (1, -1):
                    kerb = xs[i] + side * road.half_width_m
                    _along(rng, collector, axis=0, kerb=kerb, side=side, a0=y0, a1=y1)
    for j, road in enumerate(layout.ew_roads):
        for i in range(len(xs) - 1):
            if layout.ew_segment[j, i]:
                x0 = xs[i] + layout.ns_roads[i].half_width_m + 4
                x1 = xs[i + 1] - layout.ns_roads[i + 1].half_width_m - 4
                for side in (1, -1):
                    kerb = ys[j] + side * road.half_width_m
                    _along(rng, collector, axis=1, kerb=kerb, side=side, a0=x0, a1=x1)


def _along(rng, collector: _Collector, *, axis: int, kerb: float, side: int, a0: float, a1: float) -> None:
    spacing = float(rng.uniform(22, 36))
    for k, a in enumerate(np.arange(a0 + rng.uniform(0, spacing / 2), a1, spacing / 2)):
        if k % 2 == 0:
            c = kerb + side * 0.5
            pole_m = float(rng.uniform(5, 8))
            x0, x1, y0, y1 = (c - 0.12, c + 0.12, a - 0.12, a + 0.12) if axis == 0 else (a - 0.12, a + 0.12, c - 0.12, c + 0.12)
            collector.add("pole", x0, x1, y0, y1, pole_m + 0.3)
        elif rng.random() < 0.5:
            c = kerb + side * 2.3
            x, y = (c, a) if axis == 0 else (a, c)
            _tree(rng, collector, x, y, crown_max_m=2.2)


def _removed_segments_as_parks(rng, collector: _Collector, layout: Layout) -> None:
    """Where a road segment was dropped, its strip holds trees."""
    xs, ys = layout.xs, layout.ys
    for axis, fixed, index in sorted(layout.parks):  # a set of tuples with strings: its order changes per process
        if axis == "ns":
            x, lo, hi = xs[fixed], ys[index], ys[index + 1]
            for t in np.arange(lo + 20, hi - 20, 12.0):
                _tree(rng, collector, x + rng.uniform(-3, 3), t)
        else:
            y, lo, hi = ys[fixed], xs[index], xs[index + 1]
            for t in np.arange(lo + 20, hi - 20, 12.0):
                _tree(rng, collector, t, y + rng.uniform(-3, 3))


def build_scenery(layout: Layout, *, seed: int) -> StaticBoxes:
    """Buildings, parks, poles and trees of the town for `seed`."""
    rng = np.random.default_rng([seed, 505])
    collector = _Collector(layout)
    _buildings(rng, collector, layout)
    _street_furniture(rng, collector, layout)
    _removed_segments_as_parks(rng, collector, layout)
    return collector.boxes()


def ground_mesh(layout: Layout, *, margin_m: float = 120.0, step_m: float = 8.0) -> Mesh:
    """The ground: 2 triangles when flat, else a height grid of `step_m`."""
    half = layout.size_m / 2 + margin_m
    flat = max(layout.ground.amplitudes_m) == 0.0
    n = 2 if flat else int(2 * half / step_m) + 1
    axis = np.linspace(-half, half, n)
    gx, gy = np.meshgrid(axis, axis, indexing="ij")
    xy = np.stack([gx.ravel(), gy.ravel()], 1)
    vertices = np.concatenate([xy, layout.ground.height(xy)[:, None]], 1)
    index = np.arange(n * n).reshape(n, n)
    a, b, c, d = index[:-1, :-1].ravel(), index[1:, :-1].ravel(), index[1:, 1:].ravel(), index[:-1, 1:].ravel()
    triangles = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return vertices, triangles, np.full(len(triangles), GROUND_REFLECTIVITY, np.float32)


def scenery_mesh(layout: Layout, boxes: StaticBoxes) -> Mesh:
    """Ground and every static object as one mesh (the ground first, then the objects in order)."""
    parts = [ground_mesh(layout)]
    for low, high, kind in zip(boxes.lows, boxes.highs, boxes.kinds):
        name = KINDS[kind]
        if name == "crown":
            centre = (low + high) / 2
            parts.append(diamond(centre, (high[0] - low[0]) / 2, (high[2] - low[2]) / 2, reflectivity=_REFLECTIVITY[name]))
        else:
            parts.append(box(low[0], high[0], low[1], high[1], low[2], high[2], reflectivity=_REFLECTIVITY[name]))
    return merge(parts)


def first_triangles(layout: Layout, boxes: StaticBoxes) -> np.ndarray:
    """(M,) index of each static object's first triangle in `scenery_mesh(layout, boxes)`."""
    sizes = np.where(boxes.kinds == KINDS.index("crown"), 8, 12)
    return len(ground_mesh(layout)[1]) + np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)


class TownBackground:
    """The town's HD map: ground heights and the static objects (a `StaticBackground`).

    The static boxes are rasterised once into a grid of `raster_m` cells holding, per cell, the
    lowest bottom and highest top of the boxes over it (grown by the tolerance), so that the
    mask of a whole scan is a few vectorised lookups.
    """

    def __init__(self, layout: Layout, boxes: StaticBoxes, *, tolerance_m: float = 0.25, raster_m: float = 0.2):
        self.layout, self.boxes = layout, boxes
        self.tolerance_m, self.raster_m = tolerance_m, raster_m
        lows = boxes.lows.reshape(-1, 3) - tolerance_m
        highs = boxes.highs.reshape(-1, 3) + tolerance_m
        self._origin = (lows[:, :2].min(axis=0) if len(lows) else np.zeros(2)) - raster_m
        extent = (highs[:, :2].max(axis=0) if len(highs) else np.zeros(2)) + raster_m - self._origin
        shape = np.maximum(np.ceil(extent / raster_m).astype(int), 1)
        self._bottom = np.full(shape, np.inf, dtype=np.float32)
        self._top = np.full(shape, -np.inf, dtype=np.float32)
        first = np.floor((lows[:, :2] - self._origin) / raster_m).astype(int)
        last = np.floor((highs[:, :2] - self._origin) / raster_m).astype(int)
        for k in range(len(lows)):
            window = (slice(first[k, 0], last[k, 0] + 1), slice(first[k, 1], last[k, 1] + 1))
            np.minimum(self._bottom[window], lows[k, 2], out=self._bottom[window])
            np.maximum(self._top[window], highs[k, 2], out=self._top[window])

    def ground_height(self, xy: np.ndarray) -> np.ndarray:
        """(N,) ground height in metres at world positions (N, 2)."""
        return self.layout.ground.height(xy)

    def mask(self, points_in_world: np.ndarray) -> np.ndarray:
        """(N,) True where a world point (N, 3) lies on the ground or on static scenery.

        The same answers as testing every point in float64, with less work: the ground test
        first (on flat ground in the points' own precision: float32 points are compared with
        the largest float32 within the tolerance, which decides exactly as in float64), then
        one lookup in the raster for the points off the ground only, their cell worked out in
        float64 (without a test per point where all of them lie on the raster). A column-major
        (N, 3) array (as the detector passes it) reads each coordinate from contiguous memory.
        """
        points = np.asarray(points_in_world)
        if points.dtype != np.float32:
            points = points.astype(np.float64, copy=False)
        points = points.reshape(-1, 3)
        on = self._on_ground(points)
        off = ~on
        x, y, z = (points[:, axis][off] for axis in range(3))
        cell, inside = self._cells(x, y)
        static = np.greater_equal(z, self._bottom.reshape(-1).take(cell))
        static &= z <= self._top.reshape(-1).take(cell)
        if inside is not None:
            static &= inside
        on[off] = static
        return on

    def _cells(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """The raster cell (flat index, (N,)) of every point (x, y (N,)), worked out in float64,
        and (N,) whether it lies on the raster (None: all do; a point off it gets cell 0)."""
        nx, ny = self._top.shape
        scale = 1.0 / self.raster_m
        fx = x.astype(np.float64)
        fy = y.astype(np.float64)
        np.multiply(np.subtract(fx, self._origin[0], out=fx), scale, out=fx)
        np.multiply(np.subtract(fy, self._origin[1], out=fy), scale, out=fy)
        index = np.int32 if nx * ny < 2**31 - 1 else np.int64
        inside = None if len(fx) and self._all_on_raster(x, y) else (fx >= 0) & (fx < nx) & (fy >= 0) & (fy < ny)
        with np.errstate(invalid="ignore"):  # off the raster: replaced below
            cell = fx.astype(index)
            cell *= index(ny)
            cell += fy.astype(index)
        return (cell, None) if inside is None else (np.where(inside, cell, index(0)), inside)

    def _all_on_raster(self, x: np.ndarray, y: np.ndarray) -> bool:
        """Whether every point (x, y (N >= 1,)) has its cell on the raster: the cell coordinate
        (v - origin) / raster_m in float64 only grows with v, so the extremes decide."""
        nx, ny = self._top.shape
        scale = 1.0 / self.raster_m
        low_x, high_x = ((np.float64(v) - self._origin[0]) * scale for v in (x.min(), x.max()))
        low_y, high_y = ((np.float64(v) - self._origin[1]) * scale for v in (y.min(), y.max()))
        return bool(low_x >= 0 and high_x < nx and low_y >= 0 and high_y < ny)

    def _on_ground(self, points: np.ndarray) -> np.ndarray:
        """(N,) whether points (N, 3) (float32 or float64) lie within the tolerance of the ground."""
        z = points[:, 2]
        if any(self.layout.ground.amplitudes_m):
            return np.abs(z - self.ground_height(points[:, :2])) <= self.tolerance_m
        if z.dtype == np.float32:
            return np.abs(z) <= _float32_at_most(self.tolerance_m)
        return np.abs(z) <= self.tolerance_m


def _float32_at_most(value: float) -> np.float32:
    """The largest float32 no greater than `value`: for a float32 v, v <= value exactly when v <=
    this (v converted to float64 is exact)."""
    candidate = np.float32(value)
    return candidate if float(candidate) <= value else np.nextafter(candidate, np.float32(-np.inf))
