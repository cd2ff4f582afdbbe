"""Object clouds in the box frame: centred on the box, yaw-aligned, scaled by the half-sizes.

In the box frame a point on the box surface has coordinates in [-1, 1]; x runs along the
vehicle's length, y across, z up. `to_box_frame` and `from_box_frame` are exact inverses.
"""

from __future__ import annotations

import numpy as np


def _rotation_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def to_box_frame(points_world: np.ndarray, *, center: np.ndarray, size: np.ndarray, yaw: float) -> np.ndarray:
    """World points (N, 3) as box-frame points (N, 3) of a box with full `size` (l, w, h) in metres."""
    half = np.asarray(size, dtype=np.float64) / 2.0
    if np.any(half <= 0):
        raise ValueError(f"box size must be positive, got {size!r}")
    local = (np.asarray(points_world, np.float64)[:, :3] - np.asarray(center, np.float64)) @ _rotation_z(yaw)
    return local / half


def from_box_frame(points_box: np.ndarray, *, center: np.ndarray, size: np.ndarray, yaw: float) -> np.ndarray:
    """Box-frame points (N, 3) back to world points (N, 3) in metres."""
    half = np.asarray(size, dtype=np.float64) / 2.0
    local = np.asarray(points_box, np.float64) * half
    return local @ _rotation_z(yaw).T + np.asarray(center, np.float64)


def to_metric_box_frame(points_box: np.ndarray, *, size: np.ndarray) -> np.ndarray:
    """Box-frame points (..., N, 3) in true scale (metres), still centred and yaw-aligned.

    `size` (..., 3) full sizes. Distances between such clouds are distances in the world.
    """
    half = np.asarray(size, dtype=np.float64)[..., None, :] / 2.0
    return np.asarray(points_box, np.float64) * half


def resample(points: np.ndarray, n: int, *, rng: np.random.Generator) -> np.ndarray:
    """Exactly `n` points (n, 3) drawn from `points` (M, 3), M >= 1.

    M >= n: a random subset without repetition. M < n: every point once, the rest drawn with
    repetition.
    """
    points = np.asarray(points)
    count = len(points)
    if count == 0:
        raise ValueError("cannot resample an empty cloud")
    if count >= n:
        index = rng.choice(count, size=n, replace=False)
    else:
        index = np.concatenate([np.arange(count), rng.integers(0, count, size=n - count)])
        rng.shuffle(index)
    return points[index]
