"""Oriented box fitting of a vehicle's points, with class size priors for partly seen vehicles.

A LiDAR sees a vehicle from one side: the points lie on the one or two faces that face the
sensor. The heading comes from L-shape fitting (the closeness criterion of Zhang et al., 2017:
the best of all candidate angles, found exactly while scoring about a third of them, see
`coarse_closeness`); the visible extents along the two box axes then say how much of the
vehicle was seen. Where an extent is clearly shorter than the size prior of the vehicle's
class, the face nearest the sensor is kept and the box is grown away from the sensor, so that
the centre of a half-seen car lands where the car's centre is.

Everything here works in the LiDAR frame with the sensor at the origin, z up.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from adamap.world.source import VEHICLE_TYPES

SIZE_PRIORS_M: dict[str, tuple[float, float, float]] = {
    "sedan": (4.65, 1.82, 1.46),
    "suv": (4.7, 1.92, 1.75),
    "van": (5.2, 1.98, 2.12),
    "truck": (6.4, 2.22, 2.6),
    "bus": (11.0, 2.52, 3.1),
}
"""Typical full length, width, height of each body type in VEHICLE_TYPES, metres."""

PICKUP_SIZE_M = (5.6, 2.1, 1.9)
"""Typical size of a low truck (a pickup: seen no taller than PICKUP_HEIGHT_M), metres."""

TALL_TRUCK_SIZE_M = (6.8, 2.3, 2.6)
"""Typical size of a truck taller than PICKUP_HEIGHT_M (a box truck), metres."""

PICKUP_HEIGHT_M = 2.0
"""A truck no taller than this is a pickup, shorter than a box truck, metres."""


def typical_size(label: str, height_m: float) -> np.ndarray:
    """(3,) the size a partly seen vehicle of body type `label` is grown to; a truck's depends
    on its seen height `height_m` (a low one is a pickup)."""
    if label == "truck":
        return np.array(PICKUP_SIZE_M if height_m <= PICKUP_HEIGHT_M else TALL_TRUCK_SIZE_M)
    return np.array(SIZE_PRIORS_M[label])


SIZE_LIMITS_M: dict[str, tuple[float, float, float]] = {
    "sedan": (5.1, 1.95, 1.56),
    "suv": (5.1, 2.05, 1.9),
    "van": (5.7, 2.1, 2.35),
    "truck": (7.7, 2.47, 3.25),
    "bus": (12.5, 2.7, 3.4),
}
"""Largest full length, width, height of each body type, metres: no vehicle of the type is
bigger. A track never learns a longer side than its type's limit (a longer cluster is two
vehicles, or a vehicle and scenery, fused)."""

BUS_MIN_HEIGHT_M = 2.5
"""A vehicle seen lower than this is no bus (a bus is over 3 m tall; any other type wider than a
truck is not): a side wider than any truck's, on a lower vehicle, is its length (the box's axes
were swapped) or the width of a box at a wrong heading, metres."""

NON_BUS_WIDTH_M = SIZE_LIMITS_M["truck"][1]
"""The widest a vehicle other than a bus is, metres."""

MAX_WIDTH_M = 2.8
"""No vehicle is wider than this: a longer visible side is the vehicle's length."""

COMPLETE_SHARE = 0.92
"""A visible extent at least this share of the prior counts as fully seen."""

HIDDEN_BELOW_M = 0.6
"""A vehicle whose lowest seen point is higher above the ground than this is seen over
something in front of it: what shows is its roof, the middle of its length."""

FACE_DEPTH_M = 0.5
"""Seen over something in front of it, a vehicle whose points spread less than this along a box
axis shows a face across that axis (the top of its near end), not its roof: the box grows away
from the sensor along that axis, as for a vehicle seen whole."""

FIT_POINTS = 256
"""Points used for the heading search (a strided subset of larger clusters)."""


@dataclass
class FittedBox:
    """An oriented box in the LiDAR frame.

    `center_m` (3,) metres, `size_m` (3,) full length, width, height, `yaw_rad` heading of the
    length axis (modulo pi: a box has no front), `label` one of VEHICLE_TYPES, `seen_share` (3,)
    visible extent over fitted size per axis (1 = fully seen).
    """

    center_m: np.ndarray
    size_m: np.ndarray
    yaw_rad: float
    label: str
    seen_share: np.ndarray


def lshape_yaw(xy: np.ndarray, *, steps: int = 90, floor_m: float = 0.02) -> float:
    """Heading in [0, pi/2) that best explains the points (n, 2) as a rectangle's L.

    The best of `steps` candidate angles (see `coarse_closeness`: the same best as scoring all of
    them) is refined at 1/10 of the step.
    """
    grid = _angle_grid(steps)
    x, y = np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1])
    closeness = _coarse_closeness(x, y, grid, floor_m)
    index = int(np.argmax(closeness))
    fine = grid.angles[index] + grid.fine_offsets
    return float(np.mod(fine[int(np.argmax(_fine_closeness(x, y, fine, grid, index, closeness[index], floor_m)))], np.pi / 2))


SAMPLED_EVERY = 5
"""The L-shape search first scores every fifth candidate angle (and the last), so that every
other angle lies at most 2 steps from a scored one."""

FULL_SEARCH_POINTS = 40
"""Fewer points than this: every candidate angle is scored (bounding costs more than it saves)."""

BOUND_SLACK = 1e-8
"""Relative slack on an angle's upper bound before it is ruled out: far above the rounding of
the sums (at most about n * 1.1e-16 for n terms)."""


@dataclass(frozen=True)
class _AngleGrid:
    """The candidate angles of `lshape_yaw` for one number of steps (made once per `steps`).

    `angles` (A,) as `lshape_yaw` computes them, `cos`, `sin` (A, 1) their cosines and sines as
    `np.cos(angles)`, `np.sin(angles)`; `sampled` (S,) the angles scored first; `skipped`
    (A - S,) the others; `below`, `above` (A - S,) the position in `sampled` of the nearest
    sampled angle below and above each (S: none within `turns` steps), `turns_below`,
    `turns_above` (A - S,) how many steps away it is (0: none); `turn_counts` (turns, 1, 1)
    1 to `turns`; `step` the angle step; `fine_offsets` (11,) the refinement's offsets and
    `fine_others` (10, 1) the refined angles other than the middle one.
    """

    angles: np.ndarray
    cos: np.ndarray
    sin: np.ndarray
    sampled: np.ndarray
    skipped: np.ndarray
    below: np.ndarray
    above: np.ndarray
    turns_below: np.ndarray
    turns_above: np.ndarray
    turn_counts: np.ndarray
    step: float
    fine_offsets: np.ndarray
    fine_others: np.ndarray


@functools.lru_cache(maxsize=8)
def _angle_grid(steps: int) -> _AngleGrid:
    angles = np.arange(steps) * (np.pi / 2 / steps)
    turns = SAMPLED_EVERY // 2
    sampled = np.arange(0, steps, SAMPLED_EVERY)
    if steps - 1 - sampled[-1] > turns:
        sampled = np.append(sampled, steps - 1)
    skipped = np.setdiff1d(np.arange(steps), sampled)
    lower = np.searchsorted(sampled, skipped) - 1  # sampled[lower] < skipped < sampled[lower + 1]
    turns_below = skipped - sampled[lower]
    turns_above = np.where(lower + 1 < len(sampled), sampled[np.minimum(lower + 1, len(sampled) - 1)] - skipped, 0)
    turns_below = np.where(turns_below <= turns, turns_below, 0)
    turns_above = np.where(turns_above <= turns, turns_above, 0)
    below = np.where(turns_below > 0, lower, len(sampled))
    above = np.where(turns_above > 0, lower + 1, len(sampled))
    fine_offsets = np.linspace(-0.5, 0.5, 11) * (np.pi / 2 / steps)
    grid = _AngleGrid(
        angles, np.cos(angles)[:, None], np.sin(angles)[:, None], sampled, skipped, below, above, turns_below,
        turns_above, np.arange(1, turns + 1, dtype=np.float64)[:, None, None], float(np.pi / 2 / steps),
        fine_offsets, np.flatnonzero(np.arange(len(fine_offsets)) != len(fine_offsets) // 2)[:, None],
    )
    for value in vars(grid).values():
        if isinstance(value, np.ndarray):
            value.setflags(write=False)
    return grid


def coarse_closeness(xy: np.ndarray, *, steps: int = 90, floor_m: float = 0.02) -> np.ndarray:
    """(steps,) the closeness of points (n, 2) at every candidate angle k * (pi / 2) / steps,
    exactly as scoring every angle would (sum of 1 / distance to the L), or -inf where the angle cannot be the best: the same
    argmax (the first best angle) with about a third of the work.

    The sampled angles (`_AngleGrid`) are scored first. A point's distance to a side of the
    rectangle is the largest difference of its projection and another point's, and turning the
    axes by an angle d changes each difference by at most the two points' separation times d:
    so each distance moves by at most D d, D the diagonal of the points' x-y bounding box. The
    sum of 1 / max(distance - D d, floor) at a sampled angle therefore bounds the closeness at
    the angles d away (D d grown for rounding, see `_turn_margin`), and such an angle is
    scored only where its bound reaches the best sampled closeness. With fewer than
    FULL_SEARCH_POINTS points, or points not finite, every angle is scored.
    """
    x, y = np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1])
    return _coarse_closeness(x, y, _angle_grid(steps), floor_m)


def _coarse_closeness(x: np.ndarray, y: np.ndarray, grid: _AngleGrid, floor_m: float) -> np.ndarray:
    """`coarse_closeness` of the points x, y (n,)."""
    margin = _turn_margin(x, y, grid.step) if len(x) >= FULL_SEARCH_POINTS and floor_m > 0 else math.nan
    if not math.isfinite(margin):  # few points, no floor, or points not finite: score every angle
        return _sum_inverse(_distances(x, y, grid.cos, grid.sin), floor_m)
    closeness = np.full(len(grid.angles), -np.inf)
    distance = _distances(x, y, grid.cos[grid.sampled], grid.sin[grid.sampled])
    sampled = _sum_inverse(distance, floor_m)
    closeness[grid.sampled] = sampled
    loose = np.maximum(distance[None] - margin * grid.turn_counts, floor_m)
    bounds = np.full((len(grid.turn_counts) + 1, len(grid.sampled) + 1), np.inf)
    bounds[1:, :-1] = np.divide(1.0, loose, out=loose).sum(axis=2)
    bound = np.minimum(bounds[grid.turns_below, grid.below], bounds[grid.turns_above, grid.above])
    open_ = grid.skipped[bound * (1 + BOUND_SLACK) >= sampled.max()]
    if len(open_):
        closeness[open_] = _sum_inverse(_distances(x, y, grid.cos[open_], grid.sin[open_]), floor_m)
    return closeness


def _turn_margin(x: np.ndarray, y: np.ndarray, step: float) -> float:
    """How far any point's (x, y (n,)) distance to the nearest side can move when the axes turn
    by `step`: the diagonal of the points' bounding box times the step, grown for the rounding
    of the distances (far below 1e-9 m); nan or inf where a point is not finite."""
    x_lo, x_hi, y_lo, y_hi = float(x.min()), float(x.max()), float(y.min()), float(y.max())
    rounding_m = 1e-9 + 1e-12 * max(-x_lo, x_hi, -y_lo, y_hi)
    return math.hypot(x_hi - x_lo, y_hi - y_lo) * step * (1 + 1e-9) + 4 * rounding_m


def _fine_closeness(
    x: np.ndarray, y: np.ndarray, fine: np.ndarray, grid: _AngleGrid, index: int, best: float, floor_m: float
) -> np.ndarray:
    """The closeness of points x, y (n,) at the refined angles `fine` (11,), as scoring every
    angle would; the middle one is the coarse best (`grid` angle `index`, closeness `best`),
    not scored again where its cosine and sine are the same."""
    cos, sin = np.cos(fine), np.sin(fine)
    middle = len(fine) // 2
    if cos[middle] != grid.cos[index, 0] or sin[middle] != grid.sin[index, 0] or not math.isfinite(best):
        return _sum_inverse(_distances(x, y, cos[:, None], sin[:, None]), floor_m)
    others = grid.fine_others
    closeness = np.empty(len(fine))
    closeness[others[:, 0]] = _sum_inverse(_distances(x, y, cos[others], sin[others]), floor_m)
    closeness[middle] = best
    return closeness


def _distances(x: np.ndarray, y: np.ndarray, cos: np.ndarray, sin: np.ndarray) -> np.ndarray:
    """(A, n) each point's (x, y (n,)) distance to the nearest side of the points' bounding
    rectangle along the axes at each angle (cosines and sines (A, 1)).

    Along the axis x cos + y sin, across it y cos - x sin (the same values as -x sin + y cos),
    each rounded as numpy rounds the broadcast expressions; one angle per row, so that every
    operation runs along the points.
    """
    count = len(cos)
    projected = np.empty((2 * count, len(x)))
    along, across = projected[:count], projected[count:]
    np.multiply(x, cos, out=along)
    along += y * sin
    np.multiply(y, cos, out=across)
    across -= x * sin
    distance = projected - projected.min(axis=1, keepdims=True)
    np.subtract(projected.max(axis=1, keepdims=True), projected, out=projected)
    np.minimum(distance, projected, out=distance)
    return np.minimum(distance[:count], distance[count:], out=projected[:count])


def _sum_inverse(distance: np.ndarray, floor_m: float) -> np.ndarray:
    """(A,) the sum over points of 1 / max(distance, floor_m) of (A, n), point after point.

    The terms are laid out (n, A) in C order, which numpy sums over the first axis row after
    row when at least two wide (one column alone it would sum pairwise, with other roundings).
    """
    terms = np.maximum(distance.T, floor_m, order="C")
    np.divide(1.0, terms, out=terms)
    if terms.shape[1] == 1:
        return np.cumsum(terms[:, 0])[-1:]
    return terms.sum(axis=0)


def classify(length_m: float, width_m: float, height_m: float) -> str:
    """The smallest body type whose size limits hold the visible extents (each a lower bound).

    A vehicle lower than BUS_MIN_HEIGHT_M and no longer than a truck is no bus, however wide it
    seems: its width counts as at most NON_BUS_WIDTH_M.
    """
    if height_m < BUS_MIN_HEIGHT_M and length_m <= SIZE_LIMITS_M["truck"][0]:
        width_m = min(width_m, NON_BUS_WIDTH_M)
    for label in VEHICLE_TYPES:
        limit_l, limit_w, limit_h = SIZE_LIMITS_M[label]
        if length_m <= limit_l and width_m <= limit_w and height_m <= limit_h:
            return label
    return VEHICLE_TYPES[-1]


_LIMITS = np.array([SIZE_LIMITS_M[label] for label in VEHICLE_TYPES])
LARGEST_M = _LIMITS.max(axis=0)
"""(3,) the largest length, width and height of any vehicle type."""
_PRIORS = np.array([SIZE_PRIORS_M[label] for label in VEHICLE_TYPES])
_TRUCK = VEHICLE_TYPES.index("truck")


def classify_many(extents: np.ndarray) -> np.ndarray:
    """`classify` of many visible extents (K, 3) at once: (K,) indices into VEHICLE_TYPES."""
    extents = np.asarray(extents, dtype=np.float64).reshape(-1, 3)
    no_bus = (extents[:, 2] < BUS_MIN_HEIGHT_M) & (extents[:, 0] <= SIZE_LIMITS_M["truck"][0])
    extents = np.column_stack([extents[:, 0], np.where(no_bus, np.minimum(extents[:, 1], NON_BUS_WIDTH_M), extents[:, 1]), extents[:, 2]])
    fits = np.all(extents[:, None, :] <= _LIMITS[None, :, :], axis=2)
    return np.where(fits.any(axis=1), np.argmax(fits, axis=1), len(VEHICLE_TYPES) - 1)


def typical_sizes(codes: np.ndarray, height_m: np.ndarray) -> np.ndarray:
    """`typical_size` of many vehicles at once: (K, 3) for type indices (K,) and seen heights (K,)."""
    codes = np.asarray(codes, dtype=np.int64)
    sizes = _PRIORS[codes].copy()
    truck = codes == _TRUCK
    sizes[truck] = np.where((np.asarray(height_m)[truck] <= PICKUP_HEIGHT_M)[:, None], PICKUP_SIZE_M, TALL_TRUCK_SIZE_M)
    return sizes


def complete_extent(
    lo: float, hi: float, prior: float, *, sensor: float = 0.0, share: float = COMPLETE_SHARE, middle_seen: bool = False
) -> tuple[float, float]:
    """Interval [lo, hi] along one box axis, grown to `prior` if shorter than `share` of it.

    The face nearest the sensor (coordinate `sensor` on this axis) is the one that was seen;
    when the sensor lies within [lo, hi], or when `middle_seen` (the vehicle's lower part was
    hidden by something in front of it: what showed is its roof, the middle of its length),
    the interval is grown on both sides.
    """
    if hi - lo >= share * prior:
        return lo, hi
    middle = (lo + hi) / 2
    if middle_seen:
        return middle - prior / 2, middle + prior / 2
    if sensor <= lo:
        return lo, lo + prior
    if sensor >= hi:
        return hi - prior, hi
    return middle - prior / 2, middle + prior / 2


def _length_axis_first(extents: np.ndarray, axes: np.ndarray, centroid_of, *, height_m: float) -> bool:
    """Whether the first of two box axes (rows of `axes` (2, 2)) is the vehicle's length axis.

    A visible side longer than any vehicle's width is the length, and so is a side wider than
    any truck on a vehicle seen lower (`height_m`) than a bus. Otherwise (a vehicle seen
    end-on) the vehicle extends away from the sensor: the axis nearer the viewing ray is the
    length, unless the view is diagonal, where the longer visible side is taken.
    The centroid comes from `centroid_of()`, called only when the viewing ray decides (the
    mean of a large cluster costs more than the rest of the fit).
    """
    if extents.max() >= MAX_WIDTH_M:
        return bool(extents[0] >= extents[1])
    if height_m < BUS_MIN_HEIGHT_M and extents.max() > NON_BUS_WIDTH_M:
        return bool(extents[0] >= extents[1])
    centroid_xy = centroid_of()
    ray = centroid_xy / max(float(np.linalg.norm(centroid_xy)), 1e-6)
    alignment = np.abs(axes @ ray)
    if alignment.max() > 0.8:
        return bool(alignment[0] >= alignment[1])
    return bool(extents[0] >= extents[1])


def fit_box(
    points: np.ndarray,
    *,
    ground_z: float,
    label: str | None = None,
    yaw_rad: float | None = None,
    size_m: np.ndarray | None = None,
) -> FittedBox:
    """The oriented box (LiDAR frame) of one vehicle's points (n, 3), ground at `ground_z`.

    `label` forces the body type (a tracker that knows it); otherwise it comes from the
    visible extents. `yaw_rad` (a track's heading, LiDAR frame) replaces the L-shape search:
    it is the length axis. `size_m` (3,) (a track's learned size) replaces the class prior as
    the size a partly seen vehicle is grown to, and then any shorter extent is grown to it.
    """
    z = points[:, 2]
    z_range = (float(z.min()), float(z.max()))
    return fit_box_in_range(points, ground_z=ground_z, z_range=z_range, label=label, yaw_rad=yaw_rad, size_m=size_m)


def fit_box_in_range(
    points: np.ndarray,
    *,
    ground_z: float,
    z_range: tuple[float, float],
    label: str | None = None,
    yaw_rad: float | None = None,
    size_m: np.ndarray | None = None,
) -> FittedBox:
    """`fit_box` of points (n, 3) whose lowest and highest z, `z_range`, the caller knows."""
    xy = points[:, :2].astype(np.float64)
    if yaw_rad is None:
        stride = max(1, len(xy) // FIT_POINTS)
        theta = lshape_yaw(xy[::stride])
        axes = np.array([[np.cos(theta), np.sin(theta)], [-np.sin(theta), np.cos(theta)]])
        lo, hi = axis_ranges(xy @ axes.T)
        height = z_range[1] - ground_z
        if not _length_axis_first(hi - lo, axes, lambda: xy.mean(axis=0), height_m=height):
            axes, lo, hi = axes[::-1] * [[1.0], [-1.0]], lo[::-1] * [1, -1], hi[::-1] * [1, -1]
            lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
    else:
        axes = np.array([[np.cos(yaw_rad), np.sin(yaw_rad)], [-np.sin(yaw_rad), np.cos(yaw_rad)]])
        lo, hi = axis_ranges(xy @ axes.T)
    top = z_range[1]
    visible = np.array([hi[0] - lo[0], hi[1] - lo[1], max(top - ground_z, 0.1)])
    label = label or classify(*visible)
    learned = size_m is not None
    prior = typical_size(label, visible[2]) if size_m is None else np.asarray(size_m, dtype=np.float64)
    share = 1.0 if learned else COMPLETE_SHARE
    hidden_below = z_range[0] - ground_z > HIDDEN_BELOW_M
    (l0, l1), (w0, w1) = (
        complete_extent(lo[i], hi[i], prior[i], share=share, middle_seen=hidden_below and hi[i] - lo[i] > FACE_DEPTH_M)
        for i in range(2)
    )
    height = visible[2] if visible[2] >= share * prior[2] else prior[2]
    size = np.array([l1 - l0, w1 - w0, height])
    center_xy = axes.T @ np.array([(l0 + l1) / 2, (w0 + w1) / 2])
    yaw = float(np.arctan2(axes[0, 1], axes[0, 0]))
    center = np.array([center_xy[0], center_xy[1], ground_z + height / 2])
    return FittedBox(center, size, yaw, label, visible / size)


def axis_ranges(projected: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (2,) each: `projected.min(axis=0)`, `projected.max(axis=0)` of points projected
    on two axes (n, 2), column by column (numpy reduces a two-wide array over axis 0 row by
    row, many times slower; a minimum or maximum is the same in any order)."""
    columns = projected.T
    return np.array([columns[0].min(), columns[1].min()]), np.array([columns[0].max(), columns[1].max()])
