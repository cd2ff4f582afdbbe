"""Extraction of each tracked object's points from a new scan, inside its predicted box.

A coarse bird's-eye-view lookup table marks the grid cells that any box covers, so only the
points in those cells are tested exactly against the boxes; the ground under a box (the
lowest `clearance_m` of it) is left out.
"""

from __future__ import annotations

import numpy as np

from adamap.geometry import box_corners_2d, yaw_rotation


def points_in_boxes(
    points: np.ndarray,
    centers: np.ndarray,
    sizes: np.ndarray,
    yaws: np.ndarray,
    *,
    margin_m: float,
    clearance_m: float = 0.25,
    cell_m: float = 1.0,
) -> list[np.ndarray]:
    """Rows of `points` (N, 3) inside each box (K boxes: centres (K, 3), sizes (K, 3), yaws (K,)).

    Boxes and points share one frame. A box is grown by `margin_m` on every side but its
    bottom, which is raised by `clearance_m` to leave the ground out.
    """
    if len(centers) == 0:
        return []
    footprints = [
        box_corners_2d(c, s[0] + 2 * margin_m, s[1] + 2 * margin_m, y) for c, s, y in zip(centers, sizes, yaws)
    ]
    corners = np.concatenate(footprints)
    origin = corners.min(axis=0)
    shape = np.floor((corners.max(axis=0) - origin) / cell_m).astype(np.int64) + 1
    table = np.zeros(shape, dtype=bool)
    for footprint in footprints:
        lo = np.floor((footprint.min(axis=0) - origin) / cell_m).astype(np.int64)
        hi = np.floor((footprint.max(axis=0) - origin) / cell_m).astype(np.int64)
        table[lo[0] : hi[0] + 1, lo[1] : hi[1] + 1] = True
    candidates = _candidates(points, table, origin, cell_m)
    near = points[candidates].astype(np.float64)
    return [
        candidates[_inside(near, c, s, y, margin_m=margin_m, clearance_m=clearance_m)]
        for c, s, y in zip(centers, sizes, yaws)
    ]


def _candidates(points: np.ndarray, table: np.ndarray, origin: np.ndarray, cell_m: float) -> np.ndarray:
    """Rows of the points whose cell the table marks."""
    cx = np.floor((points[:, 0] - origin[0]) / cell_m).astype(np.int64)
    cy = np.floor((points[:, 1] - origin[1]) / cell_m).astype(np.int64)
    valid = (cx >= 0) & (cx < table.shape[0]) & (cy >= 0) & (cy < table.shape[1])
    rows = np.flatnonzero(valid)
    return rows[table[cx[rows], cy[rows]]]


def _inside(points: np.ndarray, center, size, yaw: float, *, margin_m: float, clearance_m: float) -> np.ndarray:
    """(n,) bool: which points lie in the grown box."""
    local = (points[:, :2] - center[:2]) @ yaw_rotation(yaw)
    half = np.asarray(size[:2]) / 2 + margin_m
    bottom = center[2] - size[2] / 2 + clearance_m
    top = center[2] + size[2] / 2 + margin_m
    return (
        (np.abs(local[:, 0]) <= half[0])
        & (np.abs(local[:, 1]) <= half[1])
        & (points[:, 2] >= bottom)
        & (points[:, 2] <= top)
    )
