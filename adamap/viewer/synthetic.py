"""A small synthetic run for the viewer's tests, examples and docs picture (no fleet needed).

Cars drive along two crossing roads; the first few are CAVs that report the cars within their
LiDAR range; the edge-side messages are built from the same motion: a snapshot every
`snapshot_every` frames and deltas between, with cars that leave the area removed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from adamap.schema import MapObject, MapUpdate, ObjectDescriptor, VehicleReport, VehicleState
from adamap.viewer.town import StaticLayout

RFS = (4, 8, 16, 32, 64)


@dataclass
class SyntheticFrame:
    """One frame of a synthetic run: the edge's update, the CAVs' reports, the edge's frame record."""

    update: MapUpdate
    reports: list[VehicleReport]
    edge_row: dict


def car_cloud(rng: np.random.Generator, *, points: int = 256) -> np.ndarray:
    """(points, 3) float16 points on the sides and roof of a unit box (half-sizes 1), box frame."""
    faces = rng.integers(0, 3, points)
    cloud = rng.uniform(-1.0, 1.0, (points, 3))
    cloud[faces == 0, 0] = np.sign(cloud[faces == 0, 0])
    cloud[faces == 1, 1] = np.sign(cloud[faces == 1, 1])
    cloud[faces == 2, 2] = 1.0
    return cloud.astype(np.float16)


def synthetic_layout(*, half_extent_m: float = 120.0) -> StaticLayout:
    """Two crossing roads and four buildings around the crossing."""
    strips = [np.array([[-half_extent_m, 0.0, 0.02], [half_extent_m, 0.0, 0.02]]),
              np.array([[0.0, -half_extent_m, 0.02], [0.0, half_extent_m, 0.02]])]
    corners = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=float)
    centers = np.column_stack([corners * 40.0, np.full(4, 8.0)])
    halves = np.tile([20.0, 20.0, 8.0], (4, 1))
    return StaticLayout(strips, np.array([6.0, 6.0]), centers, halves, np.ones(4, bool))


def synthetic_run(*, frames: int = 6, cars: int = 8, cavs: int = 3, seed: int = 0, snapshot_every: int = 10,
                  area_m: float = 100.0, rate_hz: float = 10.0) -> list[SyntheticFrame]:
    """`frames` frames of `cars` cars (object ids 100 + k), of which the first `cavs` are CAVs (vehicle ids k)."""
    rng = np.random.default_rng(seed)
    along_x = np.arange(cars) % 2 == 0
    start = rng.uniform(-area_m * 0.8, area_m * 0.5, cars)
    speed = rng.uniform(6.0, 14.0, cars) * np.where(rng.uniform(size=cars) < 0.5, -1.0, 1.0)
    speed[:cavs] = np.abs(speed[:cavs])
    start[cavs] = area_m - 3.0  # leaves the area in the first frames: a removal
    speed[cavs] = 15.0
    lane = np.where(speed > 0, -1.75, 1.75)
    sizes = np.column_stack([rng.uniform(4.2, 5.2, cars), rng.uniform(1.7, 2.0, cars), rng.uniform(1.4, 1.8, cars)])
    clouds = [car_cloud(rng) for _ in range(cars)]
    present = np.ones(cars, bool)
    run = []
    for frame in range(frames):
        t_s = frame / rate_hz
        s = start + speed * t_s
        centers = np.where(along_x[:, None], np.column_stack([s, lane, sizes[:, 2] / 2]),
                           np.column_stack([lane, s, sizes[:, 2] / 2]))
        yaws = np.where(along_x, np.where(speed > 0, 0.0, np.pi), np.where(speed > 0, np.pi / 2, -np.pi / 2))
        inside = np.abs(s) <= area_m
        removed = [100 + int(k) for k in np.flatnonzero(present & ~inside)]
        present &= inside
        stamp_ns = int(round(frame * 1e9 / rate_hz))
        reports = [_report(rng, k, frame, stamp_ns, centers, yaws, sizes, present) for k in range(cavs) if present[k]]
        snapshot = frame % snapshot_every == 0
        objects = [_object(k, centers, yaws, sizes, clouds, reports, full=snapshot or frame == 0 or frame % 5 == 0)
                   for k in np.flatnonzero(present)]
        if not snapshot:
            objects = [_delta(obj) for obj in objects]
        vehicles = [VehicleState(vehicle_id=int(k), pose=np.array([*centers[k, :2], 1.6 + sizes[k, 2], 0.0, 0.0, yaws[k]]),
                                 frame=frame, transmission_ms=float(rng.uniform(8, 40)), edge_ms=float(rng.uniform(2, 6)),
                                 size_bytes=len(r.encode()), rate_bps=float(rng.uniform(3e5, 1.4e6)))
                    for k, r in zip([r.vehicle_id for r in reports], reports)]
        update = MapUpdate(frame=frame, stamp_ns=stamp_ns, kind="snapshot" if snapshot else "delta", cell_id=0,
                           objects=objects, removed=[] if snapshot else removed, vehicles=vehicles, edge_ms=4.0)
        totals = [v.transmission_ms + v.edge_ms + r.timings_ms["compute_ms"] for v, r in zip(vehicles, reports)]
        edge_row = {"frame": frame, "reports": len(reports), "lost": 0, "total_ms": totals,
                    "bytes": sum(v.size_bytes for v in vehicles), "edge_ms": 4.0, "decode_ms": 1.5, "match_ms": 2.5}
        run.append(SyntheticFrame(update, reports, edge_row))
    return run


def _object(k, centers, yaws, sizes, clouds, reports, *, full: bool) -> MapObject:
    viewers = [r.vehicle_id for r in reports if any(np.allclose(d.center_m, centers[k], atol=0.05) for d in r.objects)]
    return MapObject(
        object_id=100 + int(k), center_m=centers[k].copy(), yaw_rad=float(yaws[k]), size_m=sizes[k].copy(),
        label="sedan", existence_probability=0.9 if viewers else 0.6, state="confirmed" if viewers else "tentative",
        viewers=viewers, shape_points=clouds[k] if full else None,
    )


def _delta(obj: MapObject) -> MapObject:
    """Only the attributes that change every frame, plus the cloud when it was refreshed."""
    return MapObject(object_id=obj.object_id, center_m=obj.center_m, yaw_rad=obj.yaw_rad,
                     existence_probability=obj.existence_probability, state=obj.state, viewers=obj.viewers,
                     shape_points=obj.shape_points)


def _report(rng, k, frame, stamp_ns, centers, yaws, sizes, present) -> VehicleReport:
    seen = [j for j in np.flatnonzero(present) if j != k and np.hypot(*(centers[j, :2] - centers[k, :2])) <= 50.0]
    descriptors = []
    for j in seen:
        rf = int(rng.choice(RFS))
        codec = "none" if rng.uniform() < 0.2 else "vae-float16"
        descriptors.append(ObjectDescriptor(
            track_id=int(j), center_m=centers[j].copy(), yaw_rad=float(yaws[j]), size_m=sizes[j].copy(), label="sedan",
            label_probability=0.9, existence_probability=0.9, velocity_mps=np.zeros(3), kalman_covariance=np.eye(4) * 0.1,
            shape_codec=codec, rf=rf if codec != "none" else 0,
            shape=b"" if codec == "none" else np.zeros(1024 // rf, "<f2").tobytes(), num_points=400, stamp_ns=stamp_ns))
    return VehicleReport(
        vehicle_id=int(k), frame=frame, stamp_ns=stamp_ns,
        ego_pose=np.array([*centers[k, :2], 1.6 + sizes[k, 2], 0.0, 0.0, yaws[k]]), ego_velocity_mps=np.zeros(3),
        timings_ms={"compute_ms": float(rng.uniform(10, 30))}, compute_clock="thread_cpu", policy="adamap",
        objects=descriptors)
