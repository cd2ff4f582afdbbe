"""Extraction of each tracked object's points from a new scan, inside its predicted box.

A coarse bird's-eye-view lookup table marks the grid cells that any box covers, so only the
points in those cells are tested exactly against the boxes; the ground under a box (the
lowest `clearance_m` of it) is left out. The one pass over the whole scan is the table lookup.
For boxes near the origin (the sensor, in the LiDAR frame) the table is a fixed square of
+-TABLE_REACH_M: the lookup needs no clipping, since any point off the square (or wrapped
into a wrong row by an off-square coordinate) at worst becomes a candidate that the exact box
test then rejects, and a flat index off the table is clipped onto its never-marked border.
Boxes beyond the square get a table around themselves, with the coordinates clipped.
Each box then tests only the points of its own cells (and of cells it shares with another box).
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
    cell_m: float = 0.5,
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
    near_origin = float(np.abs(corners).max()) < TABLE_REACH_M - 2 * cell_m
    if near_origin:
        origin = np.full(2, -TABLE_REACH_M)
        shape = np.full(2, int(round(2 * TABLE_REACH_M / cell_m)), dtype=np.int64)
    else:
        origin = corners.min(axis=0) - cell_m
        shape = np.floor((corners.max(axis=0) - origin) / cell_m).astype(np.int64) + 2
    owner = np.full(shape, EMPTY, dtype=np.int16)
    for k, footprint in enumerate(footprints):
        lo = np.floor((footprint.min(axis=0) - origin) / cell_m).astype(np.int64)
        hi = np.floor((footprint.max(axis=0) - origin) / cell_m).astype(np.int64)
        window = owner[lo[0] : hi[0] + 1, lo[1] : hi[1] + 1]
        window[:] = np.where(window == EMPTY, k, SHARED)
    if near_origin:
        cell_owner = np.take(owner.ravel(), _cells_unclipped(points, shape, origin, cell_m), mode="clip")
    else:
        cell_owner = owner.ravel()[_cells(points, shape, origin, cell_m)]
    candidates = np.flatnonzero(cell_owner != EMPTY)
    lowest = float(np.min(centers[:, 2] - sizes[:, 2] / 2)) + clearance_m
    candidates = candidates[points[candidates, 2] >= lowest]
    owners = cell_owner[candidates]
    shared = candidates[owners == SHARED]
    order = np.argsort(owners, kind="stable")
    bounds = np.searchsorted(owners[order], np.arange(len(centers) + 1))
    result = []
    for k, (c, s, y) in enumerate(zip(centers, sizes, yaws)):
        rows = candidates[order[bounds[k] : bounds[k + 1]]]
        if len(shared):
            rows = np.sort(np.concatenate([rows, shared]))
        near = points[rows].astype(np.float64)
        result.append(rows[_inside(near, c, s, y, margin_m=margin_m, clearance_m=clearance_m)])
    return result


TABLE_REACH_M = 128.0
"""Half side of the fixed lookup table around the origin, metres (beyond any LiDAR's range)."""

EMPTY = -1
"""Owner-table cell that no box covers."""
SHARED = -2
"""Owner-table cell that several boxes cover: its points are tested against all of them."""


def _cells(points: np.ndarray, shape: tuple[int, int], origin: np.ndarray, cell_m: float) -> np.ndarray:
    """Flat table cell (N,) int32 of every point, clipped onto the table.

    The table's border ring is never covered by a box, so points off the table land in an
    empty cell.
    """
    nx, ny = shape
    scale = np.float32(1.0 / cell_m)
    cx = points[:, 0] - np.float32(origin[0])
    cx *= scale
    cy = points[:, 1] - np.float32(origin[1])
    cy *= scale
    np.clip(cx, 0, nx - 1, out=cx)
    np.clip(cy, 0, ny - 1, out=cy)
    flat = cx.astype(np.int32)
    flat *= ny
    flat += cy.astype(np.int32)
    return flat


def _cells_unclipped(points: np.ndarray, shape, origin: np.ndarray, cell_m: float) -> np.ndarray:
    """Flat table cell (N,) int32 of every point, unclipped: off-table points get any index
    (see the module docstring)."""
    ny = int(shape[1])
    scale = np.float32(1.0 / cell_m)
    cx = np.multiply(points[:, 0], scale)
    cx -= np.float32(origin[0] * scale)
    cy = np.multiply(points[:, 1], scale)
    cy -= np.float32(origin[1] * scale)
    flat = cx.astype(np.int32)
    flat *= ny
    flat += cy.astype(np.int32)
    return flat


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
