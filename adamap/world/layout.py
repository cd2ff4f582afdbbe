"""The town's layout from a seed: a grid of two-way roads, intersections and the blocks between.

Roads run north-south (at x positions) and east-west (at y positions); the outermost ones form a
ring, so every road ends at an intersection. Traffic is right-handed. Each road has 1 or 2 lanes per
direction of `LANE_WIDTH_M` and a parking strip of `PARKING_M` on each side. Everything is in the
world frame (metres, z up), centred on (0, 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from adamap.config import TownConfig

LANE_WIDTH_M = 3.5
"""Width of a traffic lane."""
PARKING_M = 2.5
"""Width of the parking strip between the outer lane and the kerb."""
SIDEWALK_M = 3.5
"""Width of the sidewalk between the kerb and the building line."""
CROSSWALK_M = 3.0
"""Setback of the stop lines from the edge of the crossing road."""


@dataclass
class Road:
    """A straight two-way road: `axis` 0 runs along y at x = `offset_m`, axis 1 along x at y = `offset_m`."""

    road_id: int
    axis: int
    offset_m: float
    lanes: int

    @property
    def half_width_m(self) -> float:
        """Centre line to kerb."""
        return self.lanes * LANE_WIDTH_M + PARKING_M


@dataclass
class Ground:
    """Gently sloped ground z = sum of two long sine waves, with slope at most `slope_max`."""

    amplitudes_m: tuple[float, float]
    wavelengths_m: tuple[float, float]
    phases: tuple[float, float]

    def height(self, xy: np.ndarray) -> np.ndarray:
        """(N,) ground height at (N, 2) world positions."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        (ax, ay), (lx, ly), (px, py) = self.amplitudes_m, self.wavelengths_m, self.phases
        return ax * np.sin(2 * np.pi * xy[:, 0] / lx + px) + ay * np.sin(2 * np.pi * xy[:, 1] / ly + py)

    def gradient(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) slope dz/dx, dz/dy at (N, 2) world positions."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        (ax, ay), (lx, ly), (px, py) = self.amplitudes_m, self.wavelengths_m, self.phases
        gx = ax * 2 * np.pi / lx * np.cos(2 * np.pi * xy[:, 0] / lx + px)
        gy = ay * 2 * np.pi / ly * np.cos(2 * np.pi * xy[:, 1] / ly + py)
        return np.stack([gx, gy], axis=1)


@dataclass
class Layout:
    """Roads, which grid segments exist, and the ground.

    `xs` (I,) and `ys` (J,) are the offsets of the north-south and east-west roads;
    `ns_segment[i, j]` says whether road x = xs[i] runs between ys[j] and ys[j + 1], `ew_segment[j, i]`
    the same for road y = ys[j] between xs[i] and xs[i + 1].
    """

    size_m: float
    ns_roads: list[Road]
    ew_roads: list[Road]
    ns_segment: np.ndarray
    ew_segment: np.ndarray
    ground: Ground
    parks: set = field(default_factory=set)

    @property
    def xs(self) -> np.ndarray:
        return np.array([road.offset_m for road in self.ns_roads])

    @property
    def ys(self) -> np.ndarray:
        return np.array([road.offset_m for road in self.ew_roads])

    def node_degree(self, i: int, j: int) -> int:
        """Arms of intersection (i, j)."""
        arms = 0
        arms += j > 0 and self.ns_segment[i, j - 1]
        arms += j < len(self.ew_roads) - 1 and self.ns_segment[i, j]
        arms += i > 0 and self.ew_segment[j, i - 1]
        arms += i < len(self.ns_roads) - 1 and self.ew_segment[j, i]
        return int(arms)

    def on_road(self, xy: np.ndarray) -> np.ndarray:
        """(N,) True where a world position lies on a road surface (kerb to kerb)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        inside = np.zeros(len(xy), bool)
        ys, xs = self.ys, self.xs
        for i, road in enumerate(self.ns_roads):
            near = np.abs(xy[:, 0] - road.offset_m) <= road.half_width_m
            for j in range(len(ys) - 1):
                if self.ns_segment[i, j]:
                    inside |= near & (xy[:, 1] >= ys[j]) & (xy[:, 1] <= ys[j + 1])
        for j, road in enumerate(self.ew_roads):
            near = np.abs(xy[:, 1] - road.offset_m) <= road.half_width_m
            for i in range(len(xs) - 1):
                if self.ew_segment[j, i]:
                    inside |= near & (xy[:, 0] >= xs[i]) & (xy[:, 0] <= xs[i + 1])
        return inside


def _road_offsets(rng: np.random.Generator, half_m: float) -> np.ndarray:
    """Offsets of the parallel roads of one axis: a ring road at each edge and 2..4 inner roads."""
    edge = half_m - 18.0
    inner = int(rng.integers(2, 5))
    base = np.linspace(-edge, edge, inner + 2)
    spacing = base[1] - base[0]
    jitter = rng.uniform(-0.18, 0.18, inner) * spacing
    base[1:-1] += jitter
    return base


def _lanes(rng: np.random.Generator, count: int) -> list[int]:
    """Lanes per direction: ring roads 1, inner roads 1 or 2, at least one inner road with 2."""
    lanes = [1] + [int(rng.integers(1, 3)) for _ in range(count - 2)] + [1]
    if max(lanes[1:-1]) < 2:
        lanes[1 + int(rng.integers(0, count - 2))] = 2
    return lanes


def _ground(rng: np.random.Generator, slope_max: float) -> Ground:
    wavelengths = tuple(float(v) for v in rng.uniform(300.0, 700.0, 2))
    phases = tuple(float(v) for v in rng.uniform(0, 2 * np.pi, 2))
    # slope of each wave is amplitude * 2 pi / wavelength; the two together stay under slope_max
    amplitudes = tuple(0.5 * slope_max * wl / (2 * np.pi) for wl in wavelengths)
    return Ground(amplitudes, wavelengths, phases)


def _connected(layout: Layout) -> bool:
    """Every intersection with arms reaches every other one (roads are two-way)."""
    ni, nj = len(layout.ns_roads), len(layout.ew_roads)
    seen = {(0, 0)}
    todo = [(0, 0)]
    while todo:
        i, j = todo.pop()
        steps = []
        if j > 0 and layout.ns_segment[i, j - 1]:
            steps.append((i, j - 1))
        if j < nj - 1 and layout.ns_segment[i, j]:
            steps.append((i, j + 1))
        if i > 0 and layout.ew_segment[j, i - 1]:
            steps.append((i - 1, j))
        if i < ni - 1 and layout.ew_segment[j, i]:
            steps.append((i + 1, j))
        for step in steps:
            if step not in seen:
                seen.add(step)
                todo.append(step)
    nodes = {(i, j) for i in range(ni) for j in range(nj) if layout.node_degree(i, j) > 0}
    return nodes <= seen


def _remove_segments(rng: np.random.Generator, layout: Layout) -> None:
    """Drop up to 3 inner road segments (making T junctions and larger blocks), keeping arms >= 3 inside."""
    ni, nj = len(layout.ns_roads), len(layout.ew_roads)
    for _ in range(int(rng.integers(0, 4))):
        if rng.random() < 0.5:
            i, j = int(rng.integers(1, ni - 1)), int(rng.integers(0, nj - 1))
            grid, ends = layout.ns_segment, [(i, j), (i, j + 1)]
            key = ("ns", i, j)
            index = (i, j)
        else:
            j, i = int(rng.integers(1, nj - 1)), int(rng.integers(0, ni - 1))
            grid, ends = layout.ew_segment, [(i, j), (i + 1, j)]
            key = ("ew", j, i)
            index = (j, i)
        if not grid[index]:
            continue
        grid[index] = False
        ok = all(_degree_ok(layout, *end) for end in ends) and _connected(layout)
        if ok:
            layout.parks.add(key)
        else:
            grid[index] = True


def _degree_ok(layout: Layout, i: int, j: int) -> bool:
    ni, nj = len(layout.ns_roads), len(layout.ew_roads)
    ring = i in (0, ni - 1) or j in (0, nj - 1)
    return layout.node_degree(i, j) >= (2 if ring else 3)


def build_layout(config: TownConfig) -> Layout:
    """The road grid of the town for `config.seed` (different seeds give different layouts)."""
    rng = np.random.default_rng([config.seed, 101])
    half = config.size_m / 2
    xs, ys = _road_offsets(rng, half), _road_offsets(rng, half)
    ns = [Road(k, 0, float(x), n) for k, (x, n) in enumerate(zip(xs, _lanes(rng, len(xs))))]
    ew = [Road(len(ns) + k, 1, float(y), n) for k, (y, n) in enumerate(zip(ys, _lanes(rng, len(ys))))]
    layout = Layout(
        size_m=config.size_m,
        ns_roads=ns,
        ew_roads=ew,
        ns_segment=np.ones((len(xs), len(ys) - 1), bool),
        ew_segment=np.ones((len(ys), len(xs) - 1), bool),
        ground=_ground(rng, config.slope_max),
    )
    _remove_segments(rng, layout)
    return layout
