"""The detector interface and the default detector, which needs no training.

`ClusterDetector`: remove the ground and the static scenery (the source's HD map when given,
else a local lowest-point ground estimate), cluster what remains on a bird's-eye-view grid,
fit an oriented box with class size priors to each cluster, keep the clusters shaped like a
vehicle. Detections are in the LiDAR frame. With the HD map, a cluster may float higher above
the ground (`max_floating_mapped_m`: the trees are gone with the static scenery, so what floats
is the roof of a vehicle that shows over another vehicle).

Fragments: occlusion (a pole, a vehicle in front) and the wide spacing of far LiDAR rings split
one vehicle into several clusters. Clusters are fitted largest first; a smaller cluster whose
centroid falls in an accepted box joins it (the box is re-fitted once with all its points).
With `TrackPriors` (the tracker's predicted boxes moved into the scan's LiDAR frame) every
cluster inside a predicted box joins that track's group first, and the group's box takes the
track's heading (a moving track: the velocity's direction; otherwise the L-shape axis nearest
the track's heading, so length and width never swap), its size and body type.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from adamap.config import PerceptionConfig
from adamap.geometry import invert, wrap_angle
from adamap.perception.boxfit import FIT_POINTS, fit_box, lshape_yaw
from adamap.perception.clustering import cluster_bev, local_ground_z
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
    `labels` K body types, `headed` (K,) bool: the heading is the track's (moving) direction and
    replaces the L-shape search.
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
        points = frame.points_in_lidar[:, :3]
        foreground = self.foreground(frame, background=background)
        xy = points[foreground.indices, :2]
        clusters = cluster_bev(xy, cell_m=self.config.cell_m, min_points=1)
        if not clusters:
            return []
        centroids = np.array([xy[c].mean(axis=0) for c in clusters])
        rows = [foreground.indices[c] for c in clusters]
        ground = foreground.ground_z_of(centroids, rows)
        groups = _group_by_priors(centroids, priors)
        floating_m = self.config.max_floating_m if background is None else self.config.max_floating_mapped_m
        return self._fit_groups(points, rows, centroids, ground, groups, priors, floating_m)

    def _fit_groups(self, points, rows, centroids, ground, groups, priors, floating_m: float) -> list[Detection]:
        """Boxes of the cluster groups, largest first, smaller ones joining accepted boxes."""
        config = self.config
        sizes = np.array([sum(len(rows[c]) for c in g[1]) for g in groups])
        accepted: list[tuple[Detection, int | None, list[int]]] = []
        fragments: list[int] = []
        for number in np.argsort(-sizes, kind="stable"):
            owner, members = groups[number]
            if owner is None and accepted:
                host = _host(centroids[members[0]], [a[0] for a in accepted])
                if host is not None:
                    accepted[host][2].extend(members)
                    continue
            if sizes[number] < config.min_cluster_points:
                fragments.extend(members)
                continue
            indices = np.concatenate([rows[c] for c in members])
            detection = self._box(points[indices], indices, float(np.min(ground[members])), owner, priors, floating_m)
            if detection is None:
                fragments.extend(members)
            else:
                accepted.append((detection, owner, list(members)))
        detections = []
        for detection, owner, members in accepted:
            if len(members) > 1 and len(detection.point_indices) < sum(len(rows[c]) for c in members):
                indices = np.concatenate([rows[c] for c in members])
                detection = self._box(points[indices], indices, float(np.min(ground[members])), owner, priors, floating_m) or detection
            detections.append(detection)
        return _attach_fragments(detections, [rows[f] for f in fragments], centroids[fragments])

    def foreground(self, frame: SensorFrame, *, background: StaticBackground | None) -> Foreground:
        """The scan's points above the ground, off the static scenery and off the ego vehicle."""
        config = self.config
        points = frame.points_in_lidar[:, :3]
        world_from_lidar = frame.world_from_lidar.astype(np.float32)
        world = points @ world_from_lidar[:3, :3].T + world_from_lidar[:3, 3]
        if background is not None:
            keep = ~np.asarray(background.mask(world), dtype=bool)
            ground_z_of = _map_ground(frame.world_from_lidar, background)
        else:
            ground = local_ground_z(world[:, :2], world[:, 2], cell_m=config.ground_cell_m)
            above = world[:, 2] - ground
            keep = (above > config.ground_clearance_m) & (above < config.max_object_height_m)
            ground_z_of = _scan_ground(points[:, 2] - above)
        off_ego = (np.abs(points[:, 0]) > config.ego_half_length_m) | (
            np.abs(points[:, 1]) > config.ego_half_width_m
        )
        return Foreground(np.flatnonzero(keep & off_ego), ground_z_of)

    def _box(
        self,
        points: np.ndarray,
        indices: np.ndarray,
        ground_z: float,
        owner: int | None,
        priors: TrackPriors | None,
        floating_m: float,
    ) -> Detection | None:
        config = self.config
        lowest = float(points[:, 2].min()) - ground_z
        tallest = float(points[:, 2].max()) - ground_z
        if lowest > floating_m or tallest < config.min_object_height_m:
            return None
        if owner is None:
            box = fit_box(points, ground_z=ground_z)
        else:
            yaw = float(priors.yaws[owner])
            if not priors.headed[owner]:
                yaw = nearest_axis(lshape_yaw(points[:: max(1, len(points) // FIT_POINTS), :2].astype(np.float64)), yaw)
            box = fit_box(points, ground_z=ground_z, label=priors.labels[owner], yaw_rad=yaw, size_m=priors.sizes[owner])
        if box.size_m[0] > config.max_length_m or box.size_m[1] > config.max_width_m:
            return None
        confidence = float(1.0 - np.exp(-len(points) / 40.0))
        return Detection(box.center_m, box.size_m, box.yaw_rad, box.label, confidence, indices, box.seen_share * box.size_m)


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


def _host(centroid: np.ndarray, detections: list[Detection], *, margin_m: float = 0.3) -> int | None:
    """The accepted detection whose footprint (grown by margin_m) holds a centroid (2,), if any."""
    centers = np.array([d.center_m[:2] for d in detections])
    half = np.array([d.size_m[:2] for d in detections]) / 2 + margin_m
    yaws = np.array([d.yaw_rad for d in detections])
    inside = _inside_footprints(centroid[None, :], centers, half, yaws)[0]
    return int(np.flatnonzero(inside)[0]) if inside.any() else None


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
