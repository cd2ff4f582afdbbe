"""The uplink of a fleet in the built-in town, as the edge receives it, for the edge benchmark.

Each CAV of the town reports the other vehicles within `range_m` (nearest first, at most
`per_cav`) as real `VehicleReport`s wrapped in `DeliveredReport`s: true boxes with a per-CAV
position bias and per-object noise, and real VAE latents at a mix of RFs and precisions. A
latent is the encoding of points on the faces of the vehicle's box that face the CAV (LiDAR
ray casting of 150 CAVs is about 0.25 s a scan, too slow to feed a benchmark); one latent is
encoded per vehicle and bearing sector (8 sectors), so that the VAE encoder runs a few
thousand times rather than once per descriptor. Deterministic from the seed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from adamap.mapping.synthetic import box_frame_of, box_surface_cloud, frame_stamp_ns
from adamap.representation.codec import encode_latent
from adamap.schema import DeliveredReport, DescriptorColumns, ObjectDescriptor, VehicleReport
from adamap.world.source import VEHICLE_TYPES, GroundTruthBoxes

SECTORS = 8
RFS = (4, 8, 16, 32, 64)
PRECISIONS = ("float16", "float16", "float16", "int8")


@dataclass
class LatentPool:
    """Latent bytes per (vehicle id, bearing sector): encoded on first use, in batches."""

    representation: object
    seed: int = 0
    _bytes: dict = field(default_factory=dict)
    _clouds: dict = field(default_factory=dict)

    def key(self, truth: GroundTruthBoxes, row: int, viewer_xy: np.ndarray) -> tuple[int, int]:
        """(vehicle id, sector of the viewer's bearing in the vehicle's frame)."""
        offset = viewer_xy[:2] - truth.centers[row, :2]
        bearing = np.arctan2(offset[1], offset[0]) - truth.yaws[row]
        sector = int(np.floor((bearing % (2 * np.pi)) / (2 * np.pi) * SECTORS)) % SECTORS
        return int(truth.vehicle_ids[row]), sector

    def fill(self, truth: GroundTruthBoxes, wanted: list[tuple[tuple[int, int], int]]) -> None:
        """Encode the keys of `wanted` ((key, truth row) pairs) not yet in the pool."""
        missing = {}
        for key, row in wanted:
            if key not in self._bytes and key not in missing:
                missing[key] = row
        if not missing:
            return
        clouds, codes = [], []
        for (vehicle_id, sector), row in missing.items():
            rng = np.random.default_rng([self.seed, vehicle_id, sector])
            angle = truth.yaws[row] + (sector + 0.5) * 2 * np.pi / SECTORS
            viewer = truth.centers[row] + 10.0 * np.array([np.cos(angle), np.sin(angle), 0.0])
            viewpoint = box_frame_of(viewer[None], center_m=truth.centers[row], yaw_rad=float(truth.yaws[row]),
                                     size_m=truth.sizes[row])[0]
            clouds.append(box_surface_cloud(rng, viewpoint_box=viewpoint, points=self.representation.num_points))
            codes.append((int(rng.choice(RFS)), str(rng.choice(PRECISIONS))))
        latents = self.representation.encode(np.stack(clouds), [rf for rf, _ in codes])
        for key, mu, (rf, precision), cloud in zip(missing, latents, codes, clouds):
            latent = encode_latent(mu, precision=precision)
            self._bytes[key] = (rf, f"vae-{precision}", latent)
            self._clouds[latent] = cloud

    def cloud_of(self, latent: bytes) -> np.ndarray | None:
        """(N, 3) box-frame cloud a latent was encoded from (None for bytes not from this pool)."""
        return self._clouds.get(bytes(latent))

    def get(self, key: tuple[int, int]) -> tuple[int, str, bytes]:
        """(rf, shape codec, latent bytes) of `key`."""
        return self._bytes[key]


def frame_reports(truth: GroundTruthBoxes, cav_ids: list[int], *, frame: int, pool: LatentPool, seed: int = 0,
                  per_cav: int = 15, range_m: float = 50.0, position_std_m: float = 0.15,
                  arrival_spread_ms: float = 0.0) -> list[DeliveredReport]:
    """Every CAV's delivered report of `frame`; uplink delays uniform in [5, 5 + arrival_spread_ms] ms."""
    rng = np.random.default_rng([seed, frame, 1])
    stamp_ns = frame_stamp_ns(frame)
    seen_by = {}
    for cav in cav_ids:
        row = truth.index_of(int(cav))
        distance = np.linalg.norm(truth.centers[:, :2] - truth.centers[row, :2], axis=1)
        distance[row] = np.inf
        near = [int(i) for i in np.argsort(distance)[:per_cav] if distance[i] <= range_m]
        seen_by[int(cav)] = (row, near)
    wanted = [(pool.key(truth, r, truth.centers[row]), r) for row, near in seen_by.values() for r in near]
    pool.fill(truth, wanted)
    delivered = []
    for cav, (row, near) in seen_by.items():
        bias = np.random.default_rng([seed, cav]).normal(0.0, position_std_m / 2, 2)
        objects = [_descriptor(rng, truth, r, pool.get(pool.key(truth, r, truth.centers[row])), bias=bias,
                               position_std_m=position_std_m, stamp_ns=stamp_ns) for r in near]
        report = VehicleReport(
            vehicle_id=cav, frame=frame, stamp_ns=stamp_ns,
            ego_pose=np.array([*truth.centers[row, :2], truth.centers[row, 2] + truth.sizes[row, 2] / 2 + 1.0,
                               0.0, 0.0, truth.yaws[row]]),
            ego_velocity_mps=truth.velocities[row].astype(np.float64), timings_ms={"compute_ms": 0.0},
            compute_clock="thread_cpu", policy="adamap", objects=objects,
        )
        payload = report.encode()
        delivered.append(DeliveredReport(
            vehicle_id=cav, frame=frame, size_bytes=len(payload), delay_ms=float(5.0 + rng.uniform(0.0, arrival_spread_ms)),
            delay_parts_ms={}, sinr_db=10.0, rate_bps=1e6, lost=False, report=payload,
        ))
    return delivered


def _descriptor(rng, truth: GroundTruthBoxes, row: int, shape: tuple[int, str, bytes], *, bias, position_std_m: float,
                stamp_ns: int) -> ObjectDescriptor:
    rf, codec, latent = shape
    center = truth.centers[row].copy()
    center[:2] += bias + rng.normal(0.0, position_std_m, 2)
    return ObjectDescriptor(
        track_id=int(truth.vehicle_ids[row]), center_m=center, yaw_rad=float(truth.yaws[row] + rng.normal(0.0, 0.03)),
        size_m=truth.sizes[row] * rng.normal(1.0, 0.02, 3), label=VEHICLE_TYPES[int(truth.type_codes[row])],
        label_probability=0.9, existence_probability=0.9,
        velocity_mps=truth.velocities[row] + np.append(rng.normal(0.0, 0.3, 2), 0.0),
        kalman_covariance=np.diag([position_std_m**2] * 2 + [0.3**2] * 2), shape_codec=codec, rf=rf, shape=latent,
        num_points=int(rng.integers(50, 2000)), stamp_ns=stamp_ns,
    )


class SurfaceDecoder:
    """A stand-in for `ShapeDecoder` that returns the clouds the pool's latents were encoded
    from: the map then fuses real box surfaces, so that the downlink's shape sizes are what a
    trained VAE would give while the weights are untrained. Not a decoder: its time is not the VAE's."""

    def __init__(self, pool: LatentPool):
        self.pool = pool

    def decode(self, columns: DescriptorColumns, indices, *, points: int | None = None, offset: int = 0) -> list:
        out = []
        for row in np.asarray(indices).tolist():
            cloud = self.pool.cloud_of(columns.shapes[row])
            if cloud is not None and points is not None:
                stride = max(1, -(-len(cloud) // points))
                cloud = cloud[offset % stride :: stride]
            out.append(cloud)
        return out
