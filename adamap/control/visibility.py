"""Predicted LiDAR points of each sub-space of each object box, for every viewing CAV.

A box (length along its heading, width, height) is split into a grid of sub-spaces (2 x 2 for
the paper's 4). Its outer surface is the four side faces, cut into pieces that each belong to
one sub-space, and the top, one cell per sub-space. A LiDAR ray cast covers the surface evenly
in azimuth and elevation, so a side piece facing the viewer gets about

    (azimuth it spans / azimuth step) x (elevation it spans / elevation step)

points, the elevation span clipped to the field of view and cut from below by occluders, and a
top cell gets (solid angle) / (cos(elevation) x azimuth step x elevation step). Pieces beyond the
range get none. An occluder (another box) that a ray from the LiDAR to a piece's centre crosses
hides every height of the piece that the ray could only reach through the occluder's volume: the
visible heights are those above z_min = z_v + (top - z_v) / t over the ray's stretch t inside
the occluder. A viewer's own box and the object's own box are not occluders.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from adamap.config import LidarConfig


@dataclass
class ObjectBoxes:
    """K boxes in the world frame: centers_m (K, 3) box centres, sizes_m (K, 3) length, width,
    height, yaws_rad (K,) headings of the length axis."""

    centers_m: np.ndarray
    sizes_m: np.ndarray
    yaws_rad: np.ndarray

    def __post_init__(self):
        self.centers_m = np.asarray(self.centers_m, dtype=np.float64).reshape(-1, 3)
        self.sizes_m = np.asarray(self.sizes_m, dtype=np.float64).reshape(-1, 3)
        self.yaws_rad = np.asarray(self.yaws_rad, dtype=np.float64).reshape(-1)
        if not (len(self.centers_m) == len(self.sizes_m) == len(self.yaws_rad)):
            raise ValueError("centers_m, sizes_m and yaws_rad must have the same length")

    def __len__(self) -> int:
        return len(self.yaws_rad)

    def take(self, indices) -> "ObjectBoxes":
        """The boxes at `indices` (an index array or a boolean mask)."""
        return ObjectBoxes(self.centers_m[indices], self.sizes_m[indices], self.yaws_rad[indices])


@dataclass(frozen=True)
class _Template:
    """Surface pieces of a unit box ([-1, 1]^2 footprint): G side pieces and Q top cells."""

    start: np.ndarray  # (G, 2)
    end: np.ndarray  # (G, 2)
    normal: np.ndarray  # (G, 2)
    owner: np.ndarray  # (G, Q) one-hot sub-space of each piece
    top: np.ndarray  # (Q, 2) top cell centres
    top_share: float  # area of a top cell over the footprint


def grid_shape(subspaces: int) -> tuple[int, int]:
    """Sub-spaces along the length and the width."""
    shapes = {1: (1, 1), 2: (2, 1), 4: (2, 2)}
    if subspaces not in shapes:
        raise ValueError(f"subspaces must be one of {sorted(shapes)}, got {subspaces}")
    return shapes[subspaces]


@lru_cache(maxsize=8)
def surface_template(subspaces: int, samples: int) -> _Template:
    """The pieces of a unit box split into `subspaces`, each side cell cut into `samples`."""
    cells_l, cells_w = grid_shape(subspaces)
    starts, ends, normals, owners = [], [], [], []
    for axis, sign in ((0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0)):
        along_cells = cells_w if axis == 0 else cells_l
        edges = np.linspace(-1.0, 1.0, along_cells * samples + 1)
        for piece in range(along_cells * samples):
            start, end, normal = np.zeros(2), np.zeros(2), np.zeros(2)
            start[axis] = end[axis] = normal[axis] = sign
            start[1 - axis], end[1 - axis] = edges[piece], edges[piece + 1]
            cell = piece // samples
            fixed = (cells_l - 1 if sign > 0 else 0) if axis == 0 else (cells_w - 1 if sign > 0 else 0)
            index_l, index_w = (fixed, cell) if axis == 0 else (cell, fixed)
            starts.append(start), ends.append(end), normals.append(normal)
            owners.append(index_l * cells_w + index_w)
    owner = np.zeros((len(owners), subspaces))
    owner[np.arange(len(owners)), owners] = 1.0
    top = np.array(
        [[(2 * i + 1) / cells_l - 1.0, (2 * j + 1) / cells_w - 1.0] for i in range(cells_l) for j in range(cells_w)]
    )
    return _Template(np.array(starts), np.array(ends), np.array(normals), owner, top, 1.0 / subspaces)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dot product over a last axis of 2 (faster than a reduction over so short an axis)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def _length(a: np.ndarray) -> np.ndarray:
    """Length over a last axis of 2."""
    return np.sqrt(_dot(a, a))


def _to_world(boxes: ObjectBoxes, unit: np.ndarray) -> np.ndarray:
    """(K, G, 2) world xy of unit-box points (G, 2)."""
    half = boxes.sizes_m[:, None, :2] / 2.0
    local = unit[None] * half
    cos, sin = np.cos(boxes.yaws_rad)[:, None], np.sin(boxes.yaws_rad)[:, None]
    x = cos * local[..., 0] - sin * local[..., 1]
    y = sin * local[..., 0] + cos * local[..., 1]
    return np.stack([x, y], axis=-1) + boxes.centers_m[:, None, :2]


def _rotate(boxes: ObjectBoxes, unit: np.ndarray) -> np.ndarray:
    """(K, G, 2) world directions of unit-box directions (G, 2)."""
    cos, sin = np.cos(boxes.yaws_rad)[:, None], np.sin(boxes.yaws_rad)[:, None]
    return np.stack([cos * unit[:, 0] - sin * unit[:, 1], sin * unit[:, 0] + cos * unit[:, 1]], axis=-1)


def _inside(boxes: ObjectBoxes, points_xy: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
    """(K, N) whether each point (N, 2) lies in each box's footprint."""
    delta = points_xy[None, :, :] - boxes.centers_m[:, None, :2]
    cos, sin = np.cos(boxes.yaws_rad)[:, None], np.sin(boxes.yaws_rad)[:, None]
    along = cos * delta[..., 0] + sin * delta[..., 1]
    across = -sin * delta[..., 0] + cos * delta[..., 1]
    return (np.abs(along) <= boxes.sizes_m[:, None, 0] / 2 + margin_m) & (np.abs(across) <= boxes.sizes_m[:, None, 1] / 2 + margin_m)


def predict_points(
    *,
    objects: ObjectBoxes,
    viewers_m: np.ndarray,
    occluders: ObjectBoxes,
    lidar: LidarConfig,
    subspaces: int = 4,
    samples: int = 2,
) -> np.ndarray:
    """(K, V, Q) predicted points of each object's sub-spaces from each viewer's LiDAR (V, 3)."""
    viewers_m = np.asarray(viewers_m, dtype=np.float64).reshape(-1, 3)
    template = surface_template(subspaces, samples)
    points = np.zeros((len(objects), len(viewers_m), subspaces))
    if len(objects) == 0 or len(viewers_m) == 0:
        return points
    obj, view = _pairs_in_range(objects, viewers_m, lidar.range_m)
    if len(obj) == 0:
        return points
    start = _to_world(objects, template.start)[obj]
    end = _to_world(objects, template.end)[obj]
    normal = _rotate(objects, template.normal)[obj]
    top = _to_world(objects, template.top)[obj]
    eye = viewers_m[view]
    targets = np.concatenate([(start + end) / 2.0, top], axis=1)
    floor = _occlusion_floor(objects, obj, eye, targets, occluders)
    side = _side_points(objects, obj, eye, start, end, normal, floor[:, : start.shape[1]], lidar)
    roof = _top_points(objects, obj, eye, top, floor[:, start.shape[1] :], template.top_share, lidar)
    points[obj, view] = side @ template.owner + roof
    return points


def _pairs_in_range(objects: ObjectBoxes, viewers_m: np.ndarray, range_m: float):
    """Object and viewer indices of the pairs within range, the viewer not riding the object."""
    delta = viewers_m[None, :, :2] - objects.centers_m[:, None, :2]
    reach = range_m + np.linalg.norm(objects.sizes_m[:, :2], axis=1)[:, None] / 2
    near = _dot(delta, delta) <= reach * reach
    near &= ~_inside(objects, viewers_m[:, :2], margin_m=0.1)
    return np.nonzero(near)


def _elevation_steps(lidar: LidarConfig) -> tuple[float, float]:
    azimuth = 2.0 * np.pi / lidar.azimuth_steps
    elevation = np.radians(lidar.fov_up_deg - lidar.fov_down_deg) / max(lidar.channels - 1, 1)
    return azimuth, elevation


def _side_points(objects, obj, eye, start, end, normal, floor, lidar) -> np.ndarray:
    """(P, G) points on each side piece."""
    azimuth_step, elevation_step = _elevation_steps(lidar)
    eye_xy = eye[:, None, :2]
    rel_start, rel_end = start - eye_xy, end - eye_xy
    mid = (start + end) / 2.0
    facing = _dot(eye_xy - mid, normal) > 0
    cross = rel_start[..., 0] * rel_end[..., 1] - rel_start[..., 1] * rel_end[..., 0]
    dot = _dot(rel_start, rel_end)
    azimuth = np.abs(np.arctan2(cross, dot))
    distance = _length(mid - eye_xy)
    z_center, height = objects.centers_m[obj, 2][:, None], objects.sizes_m[obj, 2][:, None]
    z_top, z_low = z_center + height / 2, np.maximum(z_center - height / 2, floor)
    eye_z = eye[:, 2:3]
    low, high = np.radians(lidar.fov_down_deg), np.radians(lidar.fov_up_deg)
    top_angle = np.clip(np.arctan2(z_top - eye_z, distance), low, high)
    low_angle = np.clip(np.arctan2(z_low - eye_z, distance), low, high)
    span = np.maximum(top_angle - low_angle, 0.0)
    in_range = np.hypot(distance, z_center - eye_z) <= lidar.range_m
    return np.where(facing & in_range, azimuth / azimuth_step * span / elevation_step, 0.0)


def _top_points(objects, obj, eye, top, floor, share, lidar) -> np.ndarray:
    """(P, Q) points on each top cell."""
    azimuth_step, elevation_step = _elevation_steps(lidar)
    z_top = (objects.centers_m[obj, 2] + objects.sizes_m[obj, 2] / 2)[:, None]
    drop = eye[:, 2:3] - z_top
    horizontal = _length(top - eye[:, None, :2])
    distance = np.hypot(horizontal, drop)
    elevation = -np.arctan2(drop, horizontal)
    area = (objects.sizes_m[obj, 0] * objects.sizes_m[obj, 1])[:, None] * share
    solid = area * np.maximum(drop, 0.0) / np.maximum(distance, 1e-3) ** 3
    points = solid / (np.cos(elevation) * azimuth_step * elevation_step)
    seen = (drop > 0) & (z_top > floor) & (distance <= lidar.range_m)
    seen &= (elevation >= np.radians(lidar.fov_down_deg)) & (elevation <= np.radians(lidar.fov_up_deg))
    return np.where(seen, points, 0.0)


def _occlusion_floor(objects, obj, eye, targets, occluders: ObjectBoxes) -> np.ndarray:
    """(P, T) lowest visible height at each target, -inf where no occluder is in the way."""
    floor = np.full(targets.shape[:2], -np.inf)
    if len(occluders) == 0:
        return floor
    pair, occ = _candidates(objects, obj, eye, occluders)
    if len(pair) == 0:
        return floor
    cos, sin = np.cos(occluders.yaws_rad[occ])[:, None], np.sin(occluders.yaws_rad[occ])[:, None]
    center = occluders.centers_m[occ, None, :2]
    half = occluders.sizes_m[occ, None, :2] / 2.0
    a = eye[pair, None, :2] - center
    b = targets[pair] - center
    a = np.stack([cos * a[..., 0] + sin * a[..., 1], -sin * a[..., 0] + cos * a[..., 1]], axis=-1)
    b = np.stack([cos * b[..., 0] + sin * b[..., 1], -sin * b[..., 0] + cos * b[..., 1]], axis=-1)
    direction = b - a
    with np.errstate(divide="ignore", invalid="ignore"):
        first = (-half - a) / direction
        second = (half - a) / direction
    parallel = direction == 0
    outside = parallel & (np.abs(a) > half)
    first = np.where(parallel, np.where(outside, np.inf, -np.inf), first)
    second = np.where(parallel, np.where(outside, -np.inf, np.inf), second)
    low, high = np.minimum(first, second), np.maximum(first, second)
    enter = np.maximum(low[..., 0], low[..., 1])
    leave = np.minimum(high[..., 0], high[..., 1])
    hit = (enter < leave) & (leave > 0) & (enter < 1)
    enter, leave = np.clip(enter, 1e-3, 1.0), np.clip(leave, 1e-3, 1.0)
    eye_z = eye[pair, 2:3]
    occ_top = (occluders.centers_m[occ, 2] + occluders.sizes_m[occ, 2] / 2)[:, None]
    need = np.maximum(eye_z + (occ_top - eye_z) / enter, eye_z + (occ_top - eye_z) / leave)
    need = np.where(hit, need, -np.inf)
    starts = np.flatnonzero(np.r_[True, pair[1:] != pair[:-1]])
    floor[pair[starts]] = np.maximum.reduceat(need, starts, axis=0)
    return floor


def _candidates(objects, obj, eye, occluders: ObjectBoxes):
    """(pair, occluder) index pairs whose occluder may cross the pair's line of sight.

    Only occluders near an object can be in the way of a viewer within range, so the pairs are
    first joined with the occluders of their object's neighbourhood, then tested one by one.
    """
    reach_obj = np.linalg.norm(objects.sizes_m[:, :2], axis=1) / 2
    reach_occ = np.linalg.norm(occluders.sizes_m[:, :2], axis=1) / 2
    delta = occluders.centers_m[None, :, :2] - objects.centers_m[:, None, :2]
    farthest = float(_length(eye[:, :2] - objects.centers_m[obj, :2]).max())
    near_object = _dot(delta, delta) <= (farthest + reach_occ[None, :]) ** 2
    near_object &= np.abs(delta[..., 0]) + np.abs(delta[..., 1]) >= 0.3
    pair, occ = np.nonzero(near_object[obj])
    origin = eye[pair, :2]
    line = objects.centers_m[obj[pair], :2] - origin
    length2 = np.maximum(_dot(line, line), 1e-9)
    rel = occluders.centers_m[occ, :2] - origin
    t = np.clip(_dot(rel, line) / length2, 0.0, 1.0)
    gap = rel - t[:, None] * line
    reach = reach_occ[occ] + reach_obj[obj[pair]]
    near = _dot(gap, gap) <= reach * reach
    pair, occ = pair[near], occ[near]
    rider = _inside_pairs(occluders, occ, eye[pair, :2], margin_m=0.1)
    return pair[~rider], occ[~rider]


def _inside_pairs(boxes: ObjectBoxes, index: np.ndarray, points_xy: np.ndarray, margin_m: float) -> np.ndarray:
    """(N,) whether point n (N, 2) lies in the footprint of box index[n]."""
    delta = points_xy - boxes.centers_m[index, :2]
    cos, sin = np.cos(boxes.yaws_rad[index]), np.sin(boxes.yaws_rad[index])
    along = cos * delta[:, 0] + sin * delta[:, 1]
    across = -sin * delta[:, 0] + cos * delta[:, 1]
    return (np.abs(along) <= boxes.sizes_m[index, 0] / 2 + margin_m) & (np.abs(across) <= boxes.sizes_m[index, 1] / 2 + margin_m)
