"""Small hand-made scenes for perception tests: box vehicles on flat ground, ray cast.

`scan_boxes` casts a small LiDAR (Open3D `RaycastingScene`) at box-shaped vehicles on a flat
ground and returns a `SensorFrame` with its ground truth, so that detector, tracker and
localizer can be tested on scenes of known pose without the town.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from adamap.geometry import transform_points, world_from_lidar
from adamap.world.source import VEHICLE_TYPES, GroundTruthBoxes, SensorFrame


@dataclass
class FlatGround:
    """A static background of flat ground at height 0 and nothing else (an HD map)."""

    clearance_m: float = 0.2

    def mask(self, points_in_world: np.ndarray) -> np.ndarray:
        return np.asarray(points_in_world)[:, 2] < self.clearance_m

    def ground_height(self, xy: np.ndarray) -> np.ndarray:
        return np.zeros(len(xy))


def truth_boxes(centers_xy, sizes, yaws, *, velocities=None, type_codes=None) -> GroundTruthBoxes:
    """Ground truth of box vehicles standing on the ground (z = height / 2)."""
    sizes = np.asarray(sizes, dtype=np.float64).reshape(-1, 3)
    centers = np.column_stack([np.asarray(centers_xy, dtype=np.float64).reshape(-1, 2), sizes[:, 2] / 2])
    count = len(centers)
    velocities = np.zeros((count, 3)) if velocities is None else np.asarray(velocities, dtype=np.float64)
    codes = np.full(count, VEHICLE_TYPES.index("sedan")) if type_codes is None else np.asarray(type_codes)
    return GroundTruthBoxes(np.arange(count, dtype=np.int64), centers, sizes, np.asarray(yaws, float), velocities, codes)


def scan_boxes(
    truth: GroundTruthBoxes,
    *,
    sensor_xy=(0.0, 0.0),
    sensor_yaw: float = 0.0,
    sensor_height_m: float = 2.5,
    channels: int = 32,
    azimuth_steps: int = 1024,
    range_m: float = 50.0,
    frame: int = 0,
    rate_hz: float = 10.0,
) -> SensorFrame:
    """The scan a LiDAR at `sensor_xy` (world) makes of the `truth` boxes on flat ground."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    ground = o3d.geometry.TriangleMesh.create_box(400.0, 400.0, 0.01).translate((-200.0, -200.0, -0.01))
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(ground))
    for center, size, yaw in zip(truth.centers, truth.sizes, truth.yaws):
        box = o3d.geometry.TriangleMesh.create_box(*size).translate(-np.asarray(size) / 2)
        box.rotate(o3d.geometry.get_rotation_matrix_from_xyz((0.0, 0.0, yaw)), center=(0, 0, 0))
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(box.translate(center)))
    pose = world_from_lidar(sensor_xy[0], sensor_xy[1], sensor_height_m, roll=0.0, pitch=0.0, yaw=sensor_yaw)
    directions = _ray_directions(channels, azimuth_steps)
    origins = np.broadcast_to(pose[:3, 3], directions.shape)
    rays = np.hstack([origins, directions @ pose[:3, :3].T]).astype(np.float32)
    hits = scene.cast_rays(o3d.core.Tensor(rays))
    distance = hits["t_hit"].numpy()
    geometry = hits["geometry_ids"].numpy().astype(np.int64)
    valid = distance <= range_m
    points_in_lidar = directions[valid] * distance[valid, None]
    hit_vehicle = np.where(geometry[valid] >= 1, truth.vehicle_ids[np.maximum(geometry[valid] - 1, 0)], -1)
    points = np.column_stack([points_in_lidar, np.ones(len(points_in_lidar))]).astype(np.float32)
    return SensorFrame(
        vehicle_id=-1, frame=frame, stamp_ns=int(frame * 1e9 / rate_hz), points_in_lidar=points,
        world_from_lidar=pose, ego_velocity=np.zeros(3), truth=truth, hit_vehicle=hit_vehicle,
    )


def _ray_directions(channels: int, azimuth_steps: int) -> np.ndarray:
    """Unit ray directions (channels * steps, 3) of a LiDAR from +2 to -24.8 degrees."""
    elevation = np.radians(np.linspace(2.0, -24.8, channels))
    azimuth = np.linspace(-np.pi, np.pi, azimuth_steps, endpoint=False)
    el, az = np.meshgrid(elevation, azimuth, indexing="ij")
    return np.column_stack([(np.cos(el) * np.cos(az)).ravel(), (np.cos(el) * np.sin(az)).ravel(), np.sin(el).ravel()])


def points_in_world(frame: SensorFrame) -> np.ndarray:
    """(N, 3) the frame's points in the world frame."""
    return transform_points(frame.world_from_lidar, frame.points_in_lidar[:, :3])


class BoxWorldSource:
    """A sensor source of box vehicles driving on flat ground, some turning, for tests.

    Vehicle i starts at a seeded position and heading with a speed of 3 to 15 m/s; a third of
    them turn at a constant yaw rate. The first `cavs` vehicles carry a LiDAR 1 m above their
    roof. `background()` returns the flat ground as an HD map.
    """

    def __init__(self, *, seed: int = 0, vehicles: int = 30, cavs: int = 4, frames: int = 20,
                 rate_hz: float = 10.0, half_extent_m: float = 40.0, channels: int = 32, azimuth_steps: int = 1024):
        rng = np.random.default_rng(seed)
        self._start = rng.uniform(-half_extent_m, half_extent_m, size=(vehicles, 2))
        self._heading = rng.uniform(-np.pi, np.pi, size=vehicles)
        self._speed = rng.uniform(3.0, 15.0, size=vehicles)
        self._turn = np.where(rng.random(vehicles) < 1 / 3, rng.uniform(-0.3, 0.3, size=vehicles), 0.0)
        self._sizes = np.column_stack(
            [rng.uniform(4.3, 5.0, vehicles), rng.uniform(1.75, 1.95, vehicles), rng.uniform(1.4, 1.8, vehicles)]
        )
        self._cavs, self._frames, self._rate_hz = cavs, frames, rate_hz
        self._channels, self._azimuth_steps = channels, azimuth_steps

    @property
    def cav_ids(self) -> list[int]:
        return list(range(self._cavs))

    @property
    def num_frames(self) -> int:
        return self._frames

    @property
    def rate_hz(self) -> float:
        return self._rate_hz

    def background(self) -> FlatGround:
        return FlatGround()

    def truth(self, index: int) -> GroundTruthBoxes:
        t = index / self._rate_hz
        turning = np.abs(self._turn) > 1e-9
        yaw = self._heading + self._turn * t
        safe_turn = np.where(turning, self._turn, 1.0)
        arc_x = self._speed / safe_turn * (np.sin(yaw) - np.sin(self._heading))
        arc_y = -self._speed / safe_turn * (np.cos(yaw) - np.cos(self._heading))
        dx = np.where(turning, arc_x, self._speed * t * np.cos(self._heading))
        dy = np.where(turning, arc_y, self._speed * t * np.sin(self._heading))
        velocity = np.column_stack([self._speed * np.cos(yaw), self._speed * np.sin(yaw), np.zeros(len(yaw))])
        return truth_boxes(self._start + np.column_stack([dx, dy]), self._sizes, yaw, velocities=velocity)

    def frame(self, vehicle_id: int, index: int) -> SensorFrame:
        truth = self.truth(index)
        others = truth.vehicle_ids != vehicle_id
        scene = GroundTruthBoxes(*(getattr(truth, f)[others] for f in
                                   ("vehicle_ids", "centers", "sizes", "yaws", "velocities", "type_codes")))
        row = truth.index_of(vehicle_id)
        scan = scan_boxes(
            scene, sensor_xy=truth.centers[row, :2], sensor_yaw=float(truth.yaws[row]),
            sensor_height_m=float(truth.sizes[row, 2] + 1.0), channels=self._channels,
            azimuth_steps=self._azimuth_steps, frame=index, rate_hz=self._rate_hz,
        )
        scan.vehicle_id, scan.truth, scan.ego_velocity = vehicle_id, truth, truth.velocities[row]
        return scan
