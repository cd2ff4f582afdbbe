"""Foreground selection and Euclidean clustering of a LiDAR scan, without learning.

Clustering is connected components on a bird's-eye-view occupancy grid (`scipy.ndimage.label`,
8-connected): two points share a cluster when a chain of occupied cells joins them, so points
closer than one cell always join and points more than two cells apart never do directly. On
a scan with the ground and static scenery removed this separates vehicles in about a
millisecond, far faster than DBSCAN on the same points.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

EIGHT_CONNECTED = np.ones((3, 3), dtype=bool)


def grid_cells(xy: np.ndarray, *, cell_m: float) -> tuple[np.ndarray, tuple[int, int], np.ndarray]:
    """Cell of every point (n, 2) on a grid covering them.

    Returns (cells (n, 2) int64, grid shape, origin (2,) in metres).
    """
    origin = xy.min(axis=0) - cell_m
    cells = np.floor((xy - origin) / cell_m).astype(np.int64)
    shape = (int(cells[:, 0].max()) + 2, int(cells[:, 1].max()) + 2)
    return cells, shape, origin


def cluster_bev(xy: np.ndarray, *, cell_m: float, min_points: int) -> list[np.ndarray]:
    """Clusters of points (n, 2) as index arrays into `xy`, each with at least `min_points`."""
    if len(xy) < min_points or len(xy) == 0:
        return []
    order, bounds = cluster_order(xy, cell_m=cell_m)
    sizes = np.diff(bounds)
    return [order[bounds[i] : bounds[i + 1]] for i in np.flatnonzero(sizes >= min_points)]


def cluster_order(xy: np.ndarray, *, cell_m: float) -> tuple[np.ndarray, np.ndarray]:
    """All clusters of points (n >= 1, 2) at once: cluster k is `order[bounds[k]:bounds[k + 1]]`
    (ascending indices into `xy`), clusters numbered as `cluster_bev` lists them.

    Column by column, the same arithmetic as `grid_cells` (the same cells); the grid is one flat
    array, and the sort by cluster is a stable sort of 8- or 16-bit labels where they fit
    (numpy's radix sort; a stable sort's result does not depend on its algorithm). Every point's
    cell is occupied, so labels run from 1 to the count and `bounds` are the labels' running
    counts.
    """
    x, y = xy[:, 0], xy[:, 1]
    origin_x, origin_y = x.min() - cell_m, y.min() - cell_m
    cx = np.floor((x - origin_x) / cell_m).astype(np.int64)
    cy = np.floor((y - origin_y) / cell_m).astype(np.int64)
    nx, ny = int(cx.max()) + 2, int(cy.max()) + 2
    flat = cx * ny + cy
    occupied = np.zeros(nx * ny, dtype=bool)
    occupied[flat] = True
    labels, count = ndimage.label(occupied.reshape(nx, ny), structure=EIGHT_CONNECTED)
    point_labels = labels.reshape(-1)[flat]
    for narrow in (np.uint8, np.uint16):
        if count <= np.iinfo(narrow).max:
            point_labels = point_labels.astype(narrow)
            break
    order = np.argsort(point_labels, kind="stable")
    bounds = np.zeros(count + 1, dtype=np.int64)
    np.cumsum(np.bincount(point_labels, minlength=count + 1)[1:], out=bounds[1:])
    return order, bounds


def local_ground_z(xy: np.ndarray, z: np.ndarray, *, cell_m: float) -> np.ndarray:
    """Ground height under every point (n,), estimated without a map.

    The ground of a cell is the lowest point in the cell and its 8 neighbours (cells of
    `cell_m`, a few metres, so that some ground shows around any vehicle).
    """
    cells, shape, _ = grid_cells(xy, cell_m=cell_m)
    lowest = np.full(shape, np.inf)
    np.minimum.at(lowest, (cells[:, 0], cells[:, 1]), z)
    lowest = ndimage.minimum_filter(lowest, size=3, mode="nearest")
    return lowest[cells[:, 0], cells[:, 1]]
