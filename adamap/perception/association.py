"""Association of detections with tracks: Hungarian assignment on centre distance, gated."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist


@dataclass
class Association:
    """Which detection each track took.

    `pairs` (P, 2) rows (track, detection), `distances_m` (P,) their centre distances,
    `unmatched_tracks` and `unmatched_detections` the rows left over.
    """

    pairs: np.ndarray
    distances_m: np.ndarray
    unmatched_tracks: np.ndarray
    unmatched_detections: np.ndarray


def associate(track_xy: np.ndarray, detection_xy: np.ndarray, *, gate_m: float) -> Association:
    """The assignment of detections (M, 2) to tracks (K, 2) of least total distance, within `gate_m`."""
    track_xy = np.asarray(track_xy, dtype=np.float64).reshape(-1, 2)
    detection_xy = np.asarray(detection_xy, dtype=np.float64).reshape(-1, 2)
    if len(track_xy) == 0 or len(detection_xy) == 0:
        empty = np.zeros((0, 2), dtype=np.int64)
        return Association(empty, np.zeros(0), np.arange(len(track_xy)), np.arange(len(detection_xy)))
    distance = cdist(track_xy, detection_xy)
    cost = np.where(distance <= gate_m, distance, gate_m * 1e3)
    rows, cols = linear_sum_assignment(cost)
    inside = distance[rows, cols] <= gate_m
    rows, cols = rows[inside], cols[inside]
    track_free = np.ones(len(track_xy), dtype=bool)
    track_free[rows] = False
    detection_free = np.ones(len(detection_xy), dtype=bool)
    detection_free[cols] = False
    return Association(
        np.column_stack([rows, cols]).astype(np.int64),
        distance[rows, cols],
        np.flatnonzero(track_free),
        np.flatnonzero(detection_free),
    )
