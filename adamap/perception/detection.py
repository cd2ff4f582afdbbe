"""The detector interface and the default detector, which needs no training.

`ClusterDetector`: remove the ground and the static scenery (the source's HD map when given,
else a local lowest-point ground estimate), cluster what remains on a bird's-eye-view grid,
fit an oriented box with class size priors to each cluster, keep the clusters shaped like a
vehicle. Detections are in the LiDAR frame. With the HD map, a cluster may float higher above
the ground (`max_floating_mapped_m`: the trees are gone with the static scenery, so what floats
is the roof of a vehicle that shows over another vehicle).

Fragments: occlusion (a pole, a vehicle in front) and the wide spacing of far LiDAR rings split
one vehicle into several clusters. Clusters are fitted largest first; a smaller cluster whose
centroid falls in an accepted box, or whose points lie within JOIN_GAP_M of the box's points
with the two together no wider or longer than any vehicle, joins it (the box is re-fitted once
with all its points).
With `TrackPriors` (the tracker's predicted boxes moved into the scan's LiDAR frame) every
cluster inside a predicted box joins that track's group first, and the group's box takes the
L-shape axis nearest the track's heading (a moving track: its course, the velocity's
direction, which also overrules an L-shape far off it; see `prior_heading`), so that length
and width never swap while the box still turns with the vehicle, and the track's size and
body type.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from adamap.config import PerceptionConfig
from adamap.geometry import invert, wrap_angle
from adamap.perception.boxfit import FIT_POINTS, LARGEST_M, MAX_WIDTH_M, axis_ranges, fit_box_in_range, lshape_yaw
from adamap.perception.clustering import cluster_order, local_ground_z
from adamap.world.source import SensorFrame, StaticBackground


@dataclass
class Detection:
    """One detected vehicle, in the LiDAR frame of the scan it came from.

    `center_m` (3,) metres, `size_m` (3,) full length, width, height, `yaw_rad` heading of the
    length axis (modulo pi), `label` one of VEHICLE_TYPES, `confidence` in (0, 1),
    `point_indices` (K,) int64 rows of the frame's `points_in_lidar`, `visible_m` (3,) the
    extents of the points along the box's length, width and height (lower bounds of the
    vehicle's size; None: the whole box was seen).
    """

    center_m: np.ndarray
    size_m: np.ndarray
    yaw_rad: float
    label: str
    confidence: float
    point_indices: np.ndarray
    visible_m: np.ndarray | None = None


@dataclass
class TrackPriors:
    """Predicted track boxes in the LiDAR frame of the scan being detected in.

    `centers` (K, 3), `sizes` (K, 3) length, width, height, `yaws` (K,) length-axis headings,
    `labels` K body types, `headed` (K,) bool: the yaw is the track's course (a moving track's
    velocity direction), which overrules an L-shape axis far off it (see `prior_heading`).
    """

    centers: np.ndarray
    sizes: np.ndarray
    yaws: np.ndarray
    labels: list[str]
    headed: np.ndarray

    def __len__(self) -> int:
        return len(self.centers)


class Detector(Protocol):
    """Anything that finds vehicles in a scan."""

    def detect(self, frame: SensorFrame, *, background: StaticBackground | None = None) -> list[Detection]:
        """The vehicles of `frame`, in its LiDAR frame."""


@dataclass
class Foreground:
    """Points of a scan that may belong to vehicles.

    `indices` (F,) rows of the scan, `ground_z_of(xy, rows)` the ground height (C,) in the LiDAR
    frame under clusters with LiDAR-frame centroids `xy` (C, 2) and scan rows `rows` (C lists).
    """

    indices: np.ndarray
    ground_z_of: object


class ClusterDetector:
    """Ground/background removal, grid clustering and box fitting; see the module docstring."""

    def __init__(self, config: PerceptionConfig | None = None):
        self.config = config or PerceptionConfig()

    accepts_priors = True
    """`detect` takes `priors` (see TrackPriors)."""

    def detect(
        self, frame: SensorFrame, *, background: StaticBackground | None = None, priors: TrackPriors | None = None
    ) -> list[Detection]:
        foreground = self.foreground(frame, background=background)
        if len(foreground.indices) == 0:
            return []
        clusters = _Clusters.of(frame.points_in_lidar, foreground.indices, cell_m=self.config.cell_m)
        ground = foreground.ground_z_of(clusters.centroids, clusters.rows)
        groups = _group_by_priors(clusters.centroids, priors)
        floating_m = self.config.max_floating_m if background is None else self.config.max_floating_mapped_m
        return self._fit_groups(clusters, ground, groups, priors, floating_m)

    def _fit_groups(self, clusters: "_Clusters", ground, groups, priors, floating_m: float) -> list[Detection]:
        """Boxes of the cluster groups, largest first, smaller ones joining accepted boxes.

        A track's group whose box is no vehicle (the track's prior no longer fits what it
        covers: it drifted onto another vehicle, or learned a wrong heading) gives its clusters
        back, each fitted on its own as if no track had claimed it.
        """
        config = self.config
        rows, centroids, counts = clusters.rows, clusters.centroids, clusters.counts
        sizes = np.array([int(counts[g[1]].sum()) for g in groups])
        accepted = _AcceptedBoxes()
        fragments: list[int] = []

        def box(owner, members) -> Detection | None:
            points, indices, z_range = clusters.gather(members)
            return self._box(points, indices, float(np.min(ground[members])), owner, priors, floating_m, z_range)

        def fit(owner, members) -> bool:
            detection = box(owner, members)
            if detection is not None:
                accepted.append(_Accepted.of(detection, owner, list(members), clusters.xy_of(members)))
            return detection is not None

        def fit_alone(cluster: int) -> None:
            xy = clusters.xy_of([cluster])
            host = _host(centroids[cluster], xy, accepted)
            if host is not None:
                accepted.items[host].join(cluster, xy)
            elif counts[cluster] < config.min_cluster_points or not fit(None, [cluster]):
                fragments.append(cluster)

        for number in np.argsort(-sizes, kind="stable"):
            owner, members = groups[number]
            if owner is None:
                fit_alone(members[0])
            elif sizes[number] < config.min_cluster_points:
                fragments.extend(members)
            elif not fit(owner, members):
                for cluster in sorted(members, key=lambda c: -counts[c]):
                    fit_alone(cluster)
        detections = []
        for item in accepted.items:
            detection, owner, members = item.detection, item.owner, item.members
            if len(members) > 1 and len(detection.point_indices) < int(counts[members].sum()):
                detection = box(owner, members) or detection
            detections.append(detection)
        return _attach_fragments(detections, [rows[f] for f in fragments], centroids[fragments])

    def foreground(self, frame: SensorFrame, *, background: StaticBackground | None) -> Foreground:
        """The scan's points above the ground, off the static scenery and off the ego vehicle."""
        config = self.config
        points = frame.points_in_lidar[:, :3]
        world_from_lidar = frame.world_from_lidar.astype(np.float32)
        world = _world_points(points, world_from_lidar)
        if background is not None:
            keep = ~np.asarray(background.mask(world), dtype=bool)
            ground_z_of = _map_ground(frame.world_from_lidar, background)
        else:
            ground = local_ground_z(world[:, :2], world[:, 2], cell_m=config.ground_cell_m)
            above = world[:, 2] - ground
            keep = (above > config.ground_clearance_m) & (above < config.max_object_height_m)
            ground_z_of = _scan_ground(points[:, 2] - above)
        kept = np.flatnonzero(keep)
        near = frame.points_in_lidar.take(kept, axis=0)
        off_ego = (np.abs(near[:, 0]) > config.ego_half_length_m) | (np.abs(near[:, 1]) > config.ego_half_width_m)
        return Foreground(kept[off_ego], ground_z_of)

    def _box(
        self,
        points: np.ndarray,
        indices: np.ndarray,
        ground_z: float,
        owner: int | None,
        priors: TrackPriors | None,
        floating_m: float,
        z_range: tuple[float, float],
    ) -> Detection | None:
        """The detection of points (n, 3) (scan rows `indices`, lowest and highest z `z_range`),
        or None where they are no vehicle."""
        config = self.config
        lowest = z_range[0] - ground_z
        tallest = z_range[1] - ground_z
        if lowest > floating_m or tallest < config.min_object_height_m:
            return None
        if owner is None:
            box = fit_box_in_range(points, ground_z=ground_z, z_range=z_range)
        else:
            yaw = prior_heading(points, float(priors.yaws[owner]), headed=bool(priors.headed[owner]))
            box = fit_box_in_range(
                points, ground_z=ground_z, z_range=z_range, label=priors.labels[owner], yaw_rad=yaw, size_m=priors.sizes[owner]
            )
        if box.size_m[0] > config.max_length_m or box.size_m[1] > config.max_width_m:
            return None
        confidence = float(1.0 - np.exp(-len(points) / 40.0))
        return Detection(box.center_m, box.size_m, box.yaw_rad, box.label, confidence, indices, box.seen_share * box.size_m)


@dataclass
class _Clusters:
    """A scan's foreground clusters (see `cluster_order`), their points side by side.

    Cluster k is rows `bounds[k]:bounds[k + 1]` of `points` (F, 4) (the scan's rows, cluster by
    cluster, each in scan order), `rows` its scan rows (C arrays), `counts` (C,) its sizes,
    `centroids` (C, 2) float32 its mean xy (as `xy[c].mean(axis=0)`), `z_low`, `z_high` (C,)
    its lowest and highest z.
    """

    points: np.ndarray
    bounds: np.ndarray
    rows: list[np.ndarray]
    counts: np.ndarray
    centroids: np.ndarray
    z_low: np.ndarray
    z_high: np.ndarray

    @classmethod
    def of(cls, cloud: np.ndarray, indices: np.ndarray, *, cell_m: float) -> "_Clusters":
        """The clusters of the scan rows `indices` (F >= 1) of `cloud` (N, 4)."""
        foreground = cloud.take(indices, axis=0)
        order, bounds = cluster_order(foreground[:, :2], cell_m=cell_m)
        points = foreground.take(order, axis=0)
        sorted_rows = indices[order]
        rows = [sorted_rows[bounds[k] : bounds[k + 1]] for k in range(len(bounds) - 1)]
        counts = np.diff(bounds)
        x, y, z = (np.ascontiguousarray(points[:, axis]) for axis in range(3))
        centroids = np.column_stack([_segment_means(x, bounds), _segment_means(y, bounds)])
        starts = bounds[:-1]
        return cls(points, bounds, rows, counts, centroids, np.minimum.reduceat(z, starts), np.maximum.reduceat(z, starts))

    def gather(self, members: list[int]) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
        """Points (n, 3), scan rows (n,) and z range of clusters `members`, in that order."""
        indices = np.concatenate([self.rows[c] for c in members])
        z_range = (float(np.min(self.z_low[members])), float(np.max(self.z_high[members])))
        return self._stack(members)[:, :3], indices, z_range

    def xy_of(self, members: list[int]) -> np.ndarray:
        """(n, 2) float32 xy of clusters `members`, in that order."""
        return self._stack(members)[:, :2]

    def _stack(self, members: list[int]) -> np.ndarray:
        b = self.bounds
        if len(members) == 1:
            return self.points[b[members[0]] : b[members[0] + 1]]
        return np.concatenate([self.points[b[c] : b[c + 1]] for c in members])


def _segment_means(values: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """(C,) the mean of each segment `values[bounds[k]:bounds[k + 1]]` of (F,), as numpy's `mean`
    of it along an axis other than the last computes it: a running sum in the values' dtype,
    element by element (`cumsum`), then divided by the count."""
    sums = np.array([np.cumsum(values[bounds[k] : bounds[k + 1]])[-1] for k in range(len(bounds) - 1)], dtype=values.dtype)
    return np.true_divide(sums, np.diff(bounds)).astype(values.dtype)


HEADING_TOLERANCE_RAD = np.radians(25.0)
"""A moving track's box takes the L-shape axis nearest its course when within this of it; an
L-shape further off (a few points, a face seen at a slant) gives way to the course."""


def prior_heading(points: np.ndarray, yaw: float, *, headed: bool) -> float:
    """The length-axis heading of a track's points (n, 3) given the track's `yaw` (its course
    where `headed`, else its running heading): the L-shape axis nearest it, so that the box
    follows a turning vehicle while length and width never swap; for a headed track, an
    L-shape more than HEADING_TOLERANCE_RAD off the course is overruled by the course.

    The points overrule the track where they are unambiguous: a visible side longer than any
    vehicle's width (MAX_WIDTH_M) is the length, whatever the track says (a track born from a
    few points of a vehicle seen end-on can hold its axes swapped)."""
    xy = points[:: max(1, len(points) // FIT_POINTS), :2].astype(np.float64)
    theta = nearest_axis(lshape_yaw(xy), yaw)
    axes = np.array([[np.cos(theta), np.sin(theta)], [-np.sin(theta), np.cos(theta)]])
    lo, hi = axis_ranges(xy @ axes.T)
    extents = hi - lo  # of the strided subset: within centimetres
    if extents[1] >= MAX_WIDTH_M and extents[1] > extents[0]:
        return _turned(theta, yaw)
    if headed and extents[0] < MAX_WIDTH_M and abs(float(wrap_angle(theta - yaw))) > HEADING_TOLERANCE_RAD:
        return yaw
    return theta


def _turned(theta: float, yaw: float) -> float:
    """theta + pi/2 or theta - pi/2, whichever is nearer `yaw` modulo 2 pi."""
    candidates = np.array([theta + np.pi / 2, theta - np.pi / 2])
    return float(candidates[int(np.argmin(np.abs(wrap_angle(candidates - yaw))))])


def nearest_axis(theta: float, yaw: float) -> float:
    """Of the two box axes theta and theta + pi/2 (an L-shape heading), the one nearest `yaw`
    modulo pi, returned as the angle nearest `yaw`."""
    candidates = np.array([theta, theta + np.pi / 2, theta + np.pi, theta - np.pi / 2])
    offsets = np.abs(wrap_angle(candidates - yaw))
    return float(yaw + wrap_angle(candidates[int(np.argmin(offsets))] - yaw))


def _group_by_priors(centroids: np.ndarray, priors: TrackPriors | None, *, margin_m: float = 0.5) -> list:
    """Groups (owner prior or None, cluster numbers): clusters inside one predicted box join."""
    if priors is None or len(priors) == 0:
        return [(None, [c]) for c in range(len(centroids))]
    inside = _inside_footprints(centroids, priors.centers[:, :2], priors.sizes[:, :2] / 2 + margin_m, priors.yaws)
    distance = np.linalg.norm(centroids[:, None, :] - priors.centers[None, :, :2], axis=2)
    distance = np.where(inside, distance, np.inf)
    owner = np.argmin(distance, axis=1)
    owned = np.isfinite(distance[np.arange(len(centroids)), owner])
    groups: dict[int, list[int]] = {}
    for c in np.flatnonzero(owned):
        groups.setdefault(int(owner[c]), []).append(int(c))
    return [(k, v) for k, v in groups.items()] + [(None, [int(c)]) for c in np.flatnonzero(~owned)]


def _inside_footprints(xy: np.ndarray, centers: np.ndarray, half: np.ndarray, yaws: np.ndarray) -> np.ndarray:
    """(n, K) bool: which points (n, 2) lie in which oriented footprints (centres (K, 2), half sizes (K, 2))."""
    offset = xy[:, None, :] - centers[None, :, :]
    along = offset[..., 0] * np.cos(yaws) + offset[..., 1] * np.sin(yaws)
    across = -offset[..., 0] * np.sin(yaws) + offset[..., 1] * np.cos(yaws)
    return (np.abs(along) <= half[:, 0]) & (np.abs(across) <= half[:, 1])


JOIN_GAP_M = 0.8
"""A cluster this close to an accepted box's points (along its axes) joins it, when the two
together still have a vehicle's width and length: the hood, windscreen and roof of one vehicle
often come apart on the grid where the LiDAR's rings lie far apart, metres."""

"""(3,) the largest length, width and height of any body type, metres."""


@dataclass
class _Accepted:
    """An accepted box while the detector works: its clusters, and the rectangle its points
    cover along its axes (`axes` (2, 2) rows length and width directions, `lo`, `hi` (2,)),
    worked out from `xy` the first time a cluster is tested against it."""

    detection: Detection
    owner: int | None
    members: list[int]
    axes: np.ndarray
    xy: list[np.ndarray]
    lo: np.ndarray | None = None
    hi: np.ndarray | None = None

    @classmethod
    def of(cls, detection: Detection, owner: int | None, members: list[int], xy: np.ndarray) -> "_Accepted":
        yaw = detection.yaw_rad
        axes = np.array([[np.cos(yaw), np.sin(yaw)], [-np.sin(yaw), np.cos(yaw)]])
        return cls(detection, owner, members, axes, [xy])

    def join(self, cluster: int, xy: np.ndarray) -> None:
        self.members.append(cluster)
        self.xy.append(xy)
        if self.lo is not None:
            self._extend(xy)

    def _extend(self, xy: np.ndarray) -> None:
        lo, hi = axis_ranges(xy.astype(np.float64) @ self.axes.T)
        self.lo = lo if self.lo is None else np.minimum(self.lo, lo)
        self.hi = hi if self.hi is None else np.maximum(self.hi, hi)

    def takes(self, xy: np.ndarray) -> bool:
        """Whether points (n, 2) lie within JOIN_GAP_M of this box's points and the union is no
        wider or longer than any vehicle."""
        if self.lo is None:
            for part in self.xy:
                self._extend(part)
        lo, hi = axis_ranges(xy.astype(np.float64) @ self.axes.T)
        gap = np.maximum(np.maximum(lo - self.hi, self.lo - hi), 0.0)
        union = np.maximum(hi, self.hi) - np.minimum(lo, self.lo)
        return bool(np.all(gap <= JOIN_GAP_M) and union[0] <= LARGEST_M[0] and union[1] <= LARGEST_M[1])


class _AcceptedBoxes:
    """The accepted boxes while the detector works (`items`, in order of acceptance), with
    their footprints, made again only after a box is added."""

    def __init__(self):
        self.items: list[_Accepted] = []
        self._footprints = None

    def append(self, item: _Accepted) -> None:
        self.items.append(item)
        self._footprints = None

    def footprints(self, margin_m: float) -> list[tuple[float, float, float, float, float, float]]:
        """Per box (centre x, y, half length and width grown by `margin_m`, cos and sin of the
        yaw), as `_inside_footprints` computes them for all the boxes."""
        if self._footprints is None or self._footprints[0] != margin_m:
            detections = [a.detection for a in self.items]
            centers = np.array([d.center_m[:2] for d in detections])
            half = np.array([d.size_m[:2] for d in detections]) / 2 + margin_m
            yaws = np.array([d.yaw_rad for d in detections])
            rows = np.column_stack([centers, half, np.cos(yaws), np.sin(yaws)])
            self._footprints = (margin_m, [tuple(row) for row in rows.tolist()])
        return self._footprints[1]


def _host(centroid: np.ndarray, xy: np.ndarray, accepted: _AcceptedBoxes, *, margin_m: float = 0.3) -> int | None:
    """The accepted box a cluster (centroid (2,), points (n, 2)) joins, if any: the first whose
    footprint (grown by margin_m) holds the centroid, else the first within reach that `takes`
    its points.

    One centroid against a few boxes: Python floats, the same operations and roundings as
    `_inside_footprints` and `np.linalg.norm` (a product, a sum, a square root each).
    """
    if not accepted.items:
        return None
    boxes = accepted.footprints(margin_m)
    x, y = float(centroid[0]), float(centroid[1])
    for k, (cx, cy, half_length, half_width, cos, sin) in enumerate(boxes):
        dx, dy = x - cx, y - cy
        if abs(dx * cos + dy * sin) <= half_length and abs(-dx * sin + dy * cos) <= half_width:
            return k
    for k, (cx, cy, *_) in enumerate(boxes):
        dx, dy = cx - x, cy - y
        if math.sqrt(dx * dx + dy * dy) <= _REACH_M and accepted.items[k].takes(xy):
            return k
    return None


_REACH_M = float(LARGEST_M[0] / 2 + JOIN_GAP_M)
"""A cluster whose centroid is further than this from an accepted box's centre cannot join it."""


def _attach_fragments(
    detections: list[Detection], fragments: list[np.ndarray], centroids: np.ndarray, *, margin_m: float = 0.3
) -> list[Detection]:
    """Give each detection the left-over clusters whose centroid lies in its footprint.

    From a roof-mounted LiDAR, the rings on a vehicle's roof lie a metre or more apart in the
    bird's-eye view beyond about 10 m, so they come out as clusters of their own, too high off
    the ground to be a vehicle; they belong to the vehicle whose box holds them.
    """
    if not detections or not fragments:
        return detections
    centers = np.array([d.center_m[:2] for d in detections])
    yaws = np.array([d.yaw_rad for d in detections])
    half = np.array([d.size_m[:2] for d in detections]) / 2 + margin_m
    inside = _inside_footprints(centroids, centers, half, yaws)
    extra: dict[int, list[np.ndarray]] = {}
    for fragment in np.flatnonzero(inside.any(axis=1)):
        extra.setdefault(int(np.argmax(inside[fragment])), []).append(fragments[fragment])
    for owner, parts in extra.items():
        detections[owner].point_indices = np.concatenate([detections[owner].point_indices, *parts])
    return detections


def _world_points(points: np.ndarray, world_from_lidar: np.ndarray) -> np.ndarray:
    """(N, 3) the world coordinates of LiDAR points (N, 3), `points @ R.T + t` with R, t of the
    float32 transform `world_from_lidar`: the same values (BLAS computes R @ points.T with the
    same products and sums, transposed), laid out coordinate by coordinate (a column-major
    (N, 3) view), so that adding t and reading a coordinate run along contiguous memory."""
    world = world_from_lidar[:3, :3] @ points.T
    world += world_from_lidar[:3, 3:4]
    return world.T


def _map_ground(world_from_lidar: np.ndarray, background: StaticBackground):
    """Ground height in the LiDAR frame from the HD map's ground at LiDAR-frame xy."""
    lidar_from_world = invert(world_from_lidar)

    def ground_z_of(xy_lidar: np.ndarray, rows: list[np.ndarray]) -> np.ndarray:
        level = np.column_stack([xy_lidar, np.zeros(len(xy_lidar))])
        world = level @ world_from_lidar[:3, :3].T + world_from_lidar[:3, 3]
        world[:, 2] = background.ground_height(world[:, :2])
        return (world @ lidar_from_world[:3, :3].T + lidar_from_world[:3, 3])[:, 2]

    return ground_z_of


def _scan_ground(ground_z: np.ndarray):
    """Ground height in the LiDAR frame under a cluster: the lowest local ground of its points."""

    def ground_z_of(xy_lidar: np.ndarray, rows: list[np.ndarray]) -> np.ndarray:
        return np.array([float(ground_z[r].min()) for r in rows])

    return ground_z_of
