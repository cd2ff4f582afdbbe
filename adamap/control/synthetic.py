"""Synthetic stand-ins for the control plane's inputs, for tests and benchmarks.

`synthetic_profile` is an `adamap.representation.profile.Profile` (levels RF x precision with
per-object losses: the loss falls with the raw point count and rises with RF) of made-up numbers,
never a measurement. `grid_town` places vehicles along a grid
of roads, for the selection's scenes when the real town is not at hand.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from adamap.control.selection import ObjectBoxes
from adamap.representation.codec import latent_size_bytes
from adamap.representation.profile import Profile, ProfileLevel

RFS = (4, 8, 16, 32, 64)
PRECISIONS = ("float16", "int8")
BODY_SIZES_M = np.array(
    [[4.5, 1.8, 1.5], [4.8, 1.9, 1.7], [5.2, 2.0, 2.2], [8.0, 2.5, 3.2], [12.0, 2.5, 3.2]]
)
"""Length, width, height of a sedan, SUV, van, truck, bus."""
BODY_SHARES = np.array([0.45, 0.25, 0.15, 0.1, 0.05])


def synthetic_profile(*, objects: int = 400, seed: int = 0, beta: float = 1e-4) -> Profile:
    """Losses CD + beta EMD of `objects` made-up objects at every level."""
    rng = np.random.default_rng(seed)
    num_points = np.exp(rng.uniform(np.log(20), np.log(5000), objects)).astype(np.int64)
    difficulty = np.exp(0.25 * rng.standard_normal(objects))
    levels = []
    for precision in PRECISIONS:
        for rf in RFS:
            penalty = 1.0 if precision == "float16" else 1.04
            cd = (0.01 + 0.4 / np.sqrt(num_points)) * (1.0 + 0.3 * np.log2(rf)) * difficulty * penalty
            cd = cd * np.exp(0.05 * rng.standard_normal(objects))
            emd = 3.0 * cd
            levels.append(
                ProfileLevel(
                    rf=rf,
                    precision=precision,
                    latent_bytes=latent_size_bytes(rf, precision),
                    num_points=num_points,
                    cd_m=cd,
                    emd_m=emd,
                    loss=cd + beta * emd,
                    encode_ms=0.2 + 0.02 * np.log2(rf),
                    decode_ms=0.15 + 0.01 * np.log2(rf),
                )
            )
    return Profile(levels=levels)


@dataclass
class TownScene:
    """Vehicles of a grid town: boxes (N,) and the LiDAR position (N, 3) of the CAVs (first ones)."""

    boxes: ObjectBoxes
    lidar_m: np.ndarray
    cav_ids: np.ndarray


def grid_town(*, vehicles: int = 150, cavs: int = 150, size_m: float = 400.0, block_m: float = 80.0, seed: int = 0) -> TownScene:
    """Vehicles placed at random along a grid of two-lane roads, without overlaps on a lane."""
    rng = np.random.default_rng(seed)
    roads = np.arange(-size_m / 2 + block_m / 2, size_m / 2, block_m)
    kinds = rng.choice(len(BODY_SIZES_M), size=vehicles, p=BODY_SHARES)
    sizes = BODY_SIZES_M[kinds] * rng.uniform(0.95, 1.05, (vehicles, 3))
    along = rng.uniform(-size_m / 2, size_m / 2, vehicles)
    road = rng.choice(roads, vehicles)
    lane = rng.choice([-1.75, 1.75], vehicles)
    vertical = rng.random(vehicles) < 0.5
    x = np.where(vertical, road + lane, along)
    y = np.where(vertical, along, road + lane)
    yaw = np.where(vertical, np.pi / 2, 0.0) + np.where(lane > 0, np.pi, 0.0)
    centers = np.stack([x, y, sizes[:, 2] / 2], axis=1)
    centers, sizes, yaw = _spread(centers, sizes, yaw)
    boxes = ObjectBoxes(centers_m=centers, sizes_m=sizes, yaws_rad=yaw)
    lidar = centers[:cavs].copy()
    lidar[:, 2] = sizes[:cavs, 2] + 1.0
    return TownScene(boxes=boxes, lidar_m=lidar, cav_ids=np.arange(cavs))


def _spread(centers, sizes, yaw):
    """Push vehicles apart along their lane until no two overlap (a few passes)."""
    for _ in range(20):
        delta = centers[:, None, :2] - centers[None, :, :2]
        distance = np.linalg.norm(delta, axis=2) + np.eye(len(centers)) * 1e9
        gap = (sizes[:, None, 0] + sizes[None, :, 0]) / 2 + 1.0
        first, second = np.nonzero(np.triu(distance < gap, 1))
        if len(first) == 0:
            break
        heading = np.stack([np.cos(yaw[second]), np.sin(yaw[second])], axis=1)
        centers[second, :2] += heading * (gap[first, second] - distance[first, second] + 0.5)[:, None]
    return centers, sizes, yaw
