"""The detector interface and the default detector, which needs no training.

`ClusterDetector`: remove the ground and the static scenery (the source's HD map when given,
else a local lowest-point ground estimate), cluster what remains on a bird's-eye-view grid,
fit an oriented box with class size priors to each cluster, keep the clusters shaped like a
vehicle. Detections are in the LiDAR frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from adamap.config import PerceptionConfig
from adamap.geometry import invert
from adamap.perception.boxfit import fit_box
from adamap.perception.clustering import cluster_bev, local_ground_z
from adamap.world.source import SensorFrame, StaticBackground


@dataclass
class Detection:
    """One detected vehicle, in the LiDAR frame of the scan it came from.

    `center_m` (3,) metres, `size_m` (3,) full length, width, height, `yaw_rad` heading of the
    length axis (modulo pi), `label` one of VEHICLE_TYPES, `confidence` in (0, 1),
    `point_indices` (K,) int64 rows of the frame's `points_in_lidar`.
    """

    center_m: np.ndarray
    size_m: np.ndarray
    yaw_rad: float
    label: str
    confidence: float
    point_indices: np.ndarray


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

    def detect(self, frame: SensorFrame, *, background: StaticBackground | None = None) -> list[Detection]:
        points = frame.points_in_lidar[:, :3]
        foreground = self.foreground(frame, background=background)
        xy = points[foreground.indices, :2]
        clusters = cluster_bev(xy, cell_m=self.config.cell_m, min_points=1)
        if not clusters:
            return []
        centroids = np.array([xy[c].mean(axis=0) for c in clusters])
        rows = [foreground.indices[c] for c in clusters]
        ground = foreground.ground_z_of(centroids, rows)
        detections, fragments = [], []
        for number, (indices, ground_z) in enumerate(zip(rows, ground)):
            detection = None
            if len(indices) >= self.config.min_cluster_points:
                detection = self._box(points[indices], indices, float(ground_z))
            if detection is None:
                fragments.append(number)
            else:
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

    def _box(self, points: np.ndarray, indices: np.ndarray, ground_z: float) -> Detection | None:
        config = self.config
        lowest = float(points[:, 2].min()) - ground_z
        tallest = float(points[:, 2].max()) - ground_z
        if lowest > config.max_floating_m or tallest < config.min_object_height_m:
            return None
        box = fit_box(points, ground_z=ground_z)
        if box.size_m[0] > config.max_length_m or box.size_m[1] > config.max_width_m:
            return None
        confidence = float(1.0 - np.exp(-len(points) / 40.0))
        return Detection(box.center_m, box.size_m, box.yaw_rad, box.label, confidence, indices)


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
    offset = centroids[:, None, :] - centers[None, :, :]
    along = offset[..., 0] * np.cos(yaws) + offset[..., 1] * np.sin(yaws)
    across = -offset[..., 0] * np.sin(yaws) + offset[..., 1] * np.cos(yaws)
    inside = (np.abs(along) <= half[:, 0]) & (np.abs(across) <= half[:, 1])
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
