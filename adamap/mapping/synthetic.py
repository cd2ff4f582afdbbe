"""A synthetic traffic scene and CAV observations of it, for map benchmarks and tests.

Vehicles drive straight lanes of a Manhattan grid (streets every `block_m` both ways, one lane
each way, constant speed per lane, no overtaking) and wrap around the area. A CAV observes the
`per_cav` nearest other vehicles within `range_m`, with a per-CAV position bias and per-object
noise, and a box-frame "reconstruction": points on the faces of the unit box that face the CAV.
Deterministic from the seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from adamap.mapping.global_map import Observation
from adamap.schema import ObjectDescriptor
from adamap.world.source import VEHICLE_TYPES, GroundTruthBoxes

FRAME_NS = 100_000_000
RFS = (4, 8, 16, 32, 64)


@dataclass
class SyntheticTraffic:
    """`num_vehicles` vehicles on a grid of streets over [-area_m/2, area_m/2]^2."""

    num_vehicles: int = 300
    area_m: float = 300.0
    block_m: float = 50.0
    seed: int = 0

    def __post_init__(self):
        rng = np.random.default_rng(self.seed)
        streets = np.arange(-self.area_m / 2 + self.block_m / 2, self.area_m / 2, self.block_m)
        lanes = [(axis, offset + side * 1.75, side) for axis in (0, 1) for offset in streets for side in (-1, 1)]
        lane_of = rng.integers(0, len(lanes), self.num_vehicles)
        self._axis = np.array([lanes[i][0] for i in lane_of])
        self._cross = np.array([lanes[i][1] for i in lane_of])
        lane_speed = rng.uniform(4.0, 14.0, len(lanes)) * np.array([lane[2] for lane in lanes])
        self._speed = lane_speed[lane_of]
        self._along0 = np.zeros(self.num_vehicles)
        for lane in range(len(lanes)):  # evenly spaced along the lane, jittered: no overlaps
            members = np.flatnonzero(lane_of == lane)
            spacing = self.area_m / max(len(members), 1)
            self._along0[members] = -self.area_m / 2 + spacing * (np.arange(len(members)) + rng.uniform(0.3, 0.7, len(members)))
        self._type = rng.integers(0, 3, self.num_vehicles)
        base = np.array([[4.6, 1.9, 1.5], [4.9, 2.0, 1.8], [5.4, 2.1, 2.2]])
        self._size = base[self._type] * rng.uniform(0.93, 1.07, (self.num_vehicles, 3))

    def truth(self, frame: int) -> GroundTruthBoxes:
        """Every vehicle at `frame` (10 Hz)."""
        t = frame * FRAME_NS / 1e9
        along = (self._along0 + self._speed * t + self.area_m / 2) % self.area_m - self.area_m / 2
        centers = np.zeros((self.num_vehicles, 3))
        centers[:, 0] = np.where(self._axis == 0, along, self._cross)
        centers[:, 1] = np.where(self._axis == 0, self._cross, along)
        centers[:, 2] = self._size[:, 2] / 2
        velocities = np.zeros((self.num_vehicles, 3))
        velocities[self._axis == 0, 0] = self._speed[self._axis == 0]
        velocities[self._axis == 1, 1] = self._speed[self._axis == 1]
        yaws = np.arctan2(velocities[:, 1], velocities[:, 0])
        return GroundTruthBoxes(
            vehicle_ids=np.arange(self.num_vehicles, dtype=np.int64), centers=centers, sizes=self._size.copy(),
            yaws=yaws, velocities=velocities, type_codes=self._type.copy(),
        )


def box_surface_cloud(rng: np.random.Generator, *, viewpoint_box: np.ndarray | None, points: int = 1024,
                      noise: float = 0.02) -> np.ndarray:
    """(points, 3) float32 points on the faces of the unit box [-1, 1]^3 that face `viewpoint_box` (3,)
    (every face when None; the top face for a viewpoint inside the box)."""
    faces = [(axis, sign) for axis in range(3) for sign in (-1.0, 1.0)]
    if viewpoint_box is None:
        facing = faces
    else:
        facing = [(axis, sign) for axis, sign in faces if viewpoint_box[axis] * sign > 1.0] or [(2, 1.0)]
    face = rng.integers(0, len(facing), points)
    cloud = rng.uniform(-1.0, 1.0, (points, 3))
    for i, (axis, sign) in enumerate(facing):
        cloud[face == i, axis] = sign
    return (cloud + rng.normal(0.0, noise, cloud.shape)).astype(np.float32)


def box_frame_of(world_points: np.ndarray, *, center_m: np.ndarray, yaw_rad: float, size_m: np.ndarray) -> np.ndarray:
    """World points (N, 3) in a box's frame (centred, yaw-aligned, divided by the half-sizes)."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    local = np.asarray(world_points, np.float64) - center_m
    rotated = np.stack([c * local[:, 0] + s * local[:, 1], -s * local[:, 0] + c * local[:, 1], local[:, 2]], axis=1)
    return rotated / (np.asarray(size_m) / 2.0)


def observe(truth: GroundTruthBoxes, cav_ids: np.ndarray, *, frame: int, seed: int = 0, per_cav: int = 15,
            range_m: float = 50.0, position_std_m: float = 0.15, with_clouds: bool = True) -> list[Observation]:
    """Every CAV's observations of the other vehicles at `frame` (descriptors with float16 latents)."""
    rng = np.random.default_rng([seed, frame])
    stamp_ns = (frame + 1) * FRAME_NS
    observations = []
    for cav in cav_ids:
        cav_row = truth.index_of(int(cav))
        position = truth.centers[cav_row]
        distance = np.linalg.norm(truth.centers[:, :2] - position[:2], axis=1)
        distance[cav_row] = np.inf
        seen = [int(i) for i in np.argsort(distance)[:per_cav] if distance[i] <= range_m]
        bias = np.random.default_rng([seed, int(cav)]).normal(0.0, position_std_m / 2, 2)
        for row in seen:
            descriptor = _descriptor(rng, truth, row, bias=bias, position_std_m=position_std_m, stamp_ns=stamp_ns)
            cloud = None
            if with_clouds:
                viewpoint = box_frame_of(position[None], center_m=truth.centers[row], yaw_rad=float(truth.yaws[row]),
                                         size_m=truth.sizes[row])[0]
                cloud = box_surface_cloud(rng, viewpoint_box=viewpoint)
            observations.append(Observation(int(cav), descriptor, cloud, position.copy()))
    return observations


def _descriptor(rng, truth: GroundTruthBoxes, row: int, *, bias, position_std_m: float, stamp_ns: int) -> ObjectDescriptor:
    center = truth.centers[row].copy()
    center[:2] += bias + rng.normal(0.0, position_std_m, 2)
    rf = int(rng.choice(RFS))
    return ObjectDescriptor(
        track_id=int(truth.vehicle_ids[row]),
        center_m=center,
        yaw_rad=float(truth.yaws[row] + rng.normal(0.0, 0.03)),
        size_m=truth.sizes[row] * rng.normal(1.0, 0.02, 3),
        label=VEHICLE_TYPES[int(truth.type_codes[row])],
        label_probability=0.9,
        existence_probability=0.9,
        velocity_mps=truth.velocities[row] + np.append(rng.normal(0.0, 0.3, 2), 0.0),
        kalman_covariance=np.diag([position_std_m**2] * 2 + [0.3**2] * 2),
        shape_codec="vae-float16",
        rf=rf,
        shape=rng.standard_normal(1024 // rf).astype("<f2").tobytes(),
        num_points=int(rng.integers(50, 2000)),
        stamp_ns=stamp_ns,
    )


def frame_stamp_ns(frame: int) -> int:
    """Sensing stamp of `frame` at 10 Hz (frame 0 at 0.1 s)."""
    return (frame + 1) * FRAME_NS


def descriptor_at(x: float, y: float, *, vx: float = 0.0, vy: float = 0.0, stamp_ns: int = FRAME_NS,
                  codec: str = "vae-float16", yaw_rad: float = 0.0, track_id: int = 1) -> ObjectDescriptor:
    """A sedan's descriptor at (x, y) moving at (vx, vy), with an RF 64 latent unless codec is "none"."""
    return ObjectDescriptor(
        track_id=track_id, center_m=np.array([x, y, 0.8]), yaw_rad=yaw_rad, size_m=np.array([4.5, 1.8, 1.5]),
        label="sedan", label_probability=0.9, existence_probability=0.9, velocity_mps=np.array([vx, vy, 0.0]),
        kalman_covariance=np.diag([0.04, 0.04, 0.25, 0.25]), shape_codec=codec, rf=0 if codec == "none" else 64,
        shape=b"" if codec == "none" else np.zeros(16, "<f2").tobytes(), num_points=300, stamp_ns=stamp_ns,
    )


def observation_at(vehicle_id: int, x: float, y: float, *, vx: float = 0.0, vy: float = 0.0, frame: int = 0,
                   cloud: np.ndarray | None = None) -> Observation:
    """CAV `vehicle_id`'s observation at `frame` of a sedan at (x, y) moving at (vx, vy)."""
    return Observation(vehicle_id, descriptor_at(x, y, vx=vx, vy=vy, stamp_ns=frame_stamp_ns(frame)), cloud, np.zeros(3))
