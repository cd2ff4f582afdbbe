"""The sensor-source interface that vehicle agents, benchmarks and evaluation consume.

A source serves, for a CAV and a frame index, what that CAV's LiDAR saw and the ground truth
of the scene. Frames are computed on demand and are identical in any process for the same
source settings (seed), so that every process can read the same world without sharing it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

VEHICLE_TYPES = ("sedan", "suv", "van", "truck", "bus")
"""Body types of the vehicles; the index in this tuple is the type code."""


@dataclass
class GroundTruthBoxes:
    """Every vehicle of the scene at one frame, in the world frame.

    Arrays have one row per vehicle: `vehicle_ids` (N,) int64, `centers` (N, 3) box centres in
    metres, `sizes` (N, 3) full length, width, height in metres, `yaws` (N,) radians,
    `velocities` (N, 3) m/s, `type_codes` (N,) index into VEHICLE_TYPES.
    """

    vehicle_ids: np.ndarray
    centers: np.ndarray
    sizes: np.ndarray
    yaws: np.ndarray
    velocities: np.ndarray
    type_codes: np.ndarray

    def __len__(self) -> int:
        return len(self.vehicle_ids)

    def index_of(self, vehicle_id: int) -> int:
        hits = np.flatnonzero(self.vehicle_ids == vehicle_id)
        if len(hits) == 0:
            raise KeyError(f"vehicle {vehicle_id} is not in this frame")
        return int(hits[0])


@dataclass
class SensorFrame:
    """One CAV's LiDAR scan at one frame, with the ground truth of the scene.

    `points_in_lidar` (N, 4) float32: x, y, z in the LiDAR frame (metres) and intensity.
    `world_from_lidar` (4, 4): the paper's T_l2g. `hit_vehicle` (N,) int64: the id of the vehicle
    each point hit, -1 for static scenery and ground.
    """

    vehicle_id: int
    frame: int
    stamp_ns: int
    points_in_lidar: np.ndarray
    world_from_lidar: np.ndarray
    ego_velocity: np.ndarray
    truth: GroundTruthBoxes
    hit_vehicle: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    def points_of(self, vehicle_id: int) -> np.ndarray:
        """Indices of the points that hit vehicle `vehicle_id`."""
        return np.flatnonzero(self.hit_vehicle == vehicle_id)


class SensorSource(Protocol):
    """What a vehicle agent reads its sensor data from."""

    @property
    def cav_ids(self) -> list[int]:
        """Vehicle ids of the connected vehicles, in order."""

    @property
    def num_frames(self) -> int:
        """Frames the source can serve."""

    @property
    def rate_hz(self) -> float:
        """Frames per second."""

    def frame(self, vehicle_id: int, index: int) -> SensorFrame:
        """The scan of CAV `vehicle_id` at frame `index`."""

    def truth(self, index: int) -> GroundTruthBoxes:
        """Every vehicle of the scene at frame `index`."""


class StaticBackground(Protocol):
    """The static part of a scene (ground, buildings, poles, trees), known to vehicles as an HD map."""

    def mask(self, points_in_world: np.ndarray) -> np.ndarray:
        """(N,) bool: True where a world point (N, 3) lies on the ground or on static scenery."""

    def ground_height(self, xy: np.ndarray) -> np.ndarray:
        """(N,) ground height in metres at world positions (N, 2)."""


def background_of(source) -> StaticBackground | None:
    """The source's static background (HD map) when it has one, else None."""
    getter = getattr(source, "background", None)
    return getter() if callable(getter) else None
