"""Blind-spot areas of the neighbours, for the Where2comm baseline.

Where2comm shares the parts of a scene that a neighbour cannot perceive itself. Here the scene is
the ego's LiDAR scan on a bird's-eye-view grid of square cells: a cell is a blind spot of a
neighbour when it lies within that neighbour's LiDAR range and an occluder (a box: a vehicle of
the map, or an unmatched detection) stands between the neighbour and the cell. The ego sends the
points of every cell that is a blind spot of at least one neighbour.

Occlusion is read off a shadow profile per neighbour: the azimuth around the neighbour is cut
into `AZIMUTH_BINS` bins, and each bin holds the distance at which the nearest occluder covering
it begins. A cell whose centre lies beyond that distance in its bin is hidden. Static scenery
(buildings) is not an occluder here, as in the object selection (`adamap.control.visibility`),
so the blind areas are if anything too small.
"""

from __future__ import annotations

import numpy as np

from adamap.control.visibility import ObjectBoxes

AZIMUTH_BINS = 1440
"""Bins of the shadow profile around a neighbour (0.25 degrees each)."""
_CORNERS = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], dtype=np.float64)


def shadow_profiles(viewers_xy: np.ndarray, occluders: ObjectBoxes, *, range_m: float, bins: int = AZIMUTH_BINS) -> np.ndarray:
    """(V, bins) per neighbour and azimuth bin, the distance (m) from which an occluder hides
    the ground (inf where nothing does). A box whose footprint holds the neighbour (its own
    body) casts no shadow; nor does one beyond `range_m`."""
    viewers_xy = np.asarray(viewers_xy, dtype=np.float64).reshape(-1, 2)
    shadow = np.full((len(viewers_xy), bins), np.inf)
    if len(viewers_xy) == 0 or len(occluders) == 0:
        return shadow
    cos, sin = np.cos(occluders.yaws_rad), np.sin(occluders.yaws_rad)
    half = occluders.sizes_m[:, :2] / 2
    local = _CORNERS[None] * half[:, None]  # (M, 4, 2)
    corners = occluders.centers_m[:, None, :2] + np.stack(
        [local[..., 0] * cos[:, None] - local[..., 1] * sin[:, None], local[..., 0] * sin[:, None] + local[..., 1] * cos[:, None]],
        axis=-1)
    to_center = occluders.centers_m[None, :, :2] - viewers_xy[:, None, :]  # (V, M, 2)
    along = -(to_center[..., 0] * cos + to_center[..., 1] * sin)  # the viewer in each box's frame
    across = -(-to_center[..., 0] * sin + to_center[..., 1] * cos)
    inside = (np.abs(along) <= half[:, 0]) & (np.abs(across) <= half[:, 1])
    to_corners = corners[None] - viewers_xy[:, None, None, :]  # (V, M, 4, 2)
    near = np.linalg.norm(to_corners, axis=-1).min(axis=2)
    casts = ~inside & (near < range_m)
    viewer, box = np.nonzero(casts)
    if len(viewer) == 0:
        return shadow
    bearing = np.arctan2(to_center[viewer, box, 1], to_center[viewer, box, 0])
    corner_angles = np.arctan2(to_corners[viewer, box, :, 1], to_corners[viewer, box, :, 0])
    relative = np.angle(np.exp(1j * (corner_angles - bearing[:, None])))
    width = 2 * np.pi / bins
    first = np.floor((bearing + relative.min(axis=1)) / width).astype(np.int64)
    last = np.floor((bearing + relative.max(axis=1)) / width).astype(np.int64)
    counts = last - first + 1
    distance = near[viewer, box]
    owner = np.repeat(np.arange(len(first)), counts)
    offset = np.arange(len(owner)) - np.repeat(np.cumsum(counts) - counts, counts)
    np.minimum.at(shadow, (viewer[owner], (first[owner] + offset) % bins), distance[owner])  # the nearest occluder wins
    return shadow


def points_in_blind_cells(points_xy: np.ndarray, *, viewers_xy: np.ndarray, occluders: ObjectBoxes, range_m: float,
                          cell_m: float, bins: int = AZIMUTH_BINS) -> np.ndarray:
    """(N,) whether each of the ego's points lies in a cell that is a blind spot of some neighbour.

    points_xy (N, 2) world frame; viewers_xy (V, 2) the neighbours' LiDAR positions.
    """
    points_xy = np.asarray(points_xy).reshape(-1, 2)
    viewers_xy = np.asarray(viewers_xy, dtype=np.float64).reshape(-1, 2)
    if len(points_xy) == 0 or len(viewers_xy) == 0:
        return np.zeros(len(points_xy), dtype=bool)
    index = np.floor(points_xy * (1.0 / cell_m)).astype(np.int64)
    low = index.min(axis=0)
    index -= low
    columns = int(index[:, 1].max()) + 1
    flat = index[:, 0] * columns + index[:, 1]
    occupied = np.flatnonzero(np.bincount(flat))
    centers = (np.stack([occupied // columns, occupied % columns], axis=1) + low + 0.5) * cell_m
    shadow = shadow_profiles(viewers_xy, occluders, range_m=range_m, bins=bins)
    width = 2 * np.pi / bins
    offset = centers[None] - viewers_xy[:, None]  # (V, C, 2)
    distance = np.hypot(offset[..., 0], offset[..., 1])
    azimuth_bin = np.floor(np.arctan2(offset[..., 1], offset[..., 0]) * (1.0 / width)).astype(np.int64) % bins
    hidden = distance > np.take_along_axis(shadow, azimuth_bin, axis=1)
    blind = ((distance <= range_m) & hidden).any(axis=0)
    grid = np.zeros(int(flat.max()) + 1, dtype=bool)
    grid[occupied] = blind
    return grid[flat]
