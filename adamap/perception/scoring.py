"""Scoring localization against ground truth.

A vehicle counts as visible to a CAV in a frame when at least `min_points` of the scan's
points hit it (the CAV itself never counts). Estimates and visible vehicles are matched one to
one (Hungarian on centre distance) within `match_radius_m`. Localization error: the 3D
Euclidean distance between an estimated and the true box centre, in metres, for matched
vehicles. Recall: matched visible vehicles over visible vehicles. Precision: estimates within
the radius of any vehicle of the scene (however few points hit it) over all estimates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import cdist

from adamap.perception.association import associate
from adamap.world.source import SensorFrame


@dataclass
class FrameScore:
    """One frame of one CAV.

    `errors_m` (P,) localization errors of the matched vehicles with >= `min_points` points,
    `visible` / `found` counts of those vehicles, `visible_50` / `found_50` the same for 50
    points, `estimates` / `true_estimates` the estimates and those near a real vehicle.
    """

    errors_m: np.ndarray
    visible: int
    found: int
    visible_50: int
    found_50: int
    estimates: int
    true_estimates: int


def score_frame(
    frame: SensorFrame, centers_m: np.ndarray, *, match_radius_m: float = 2.0, min_points: int = 20
) -> FrameScore:
    """Score estimated world-frame centres (M, 3) against the frame's ground truth."""
    centers_m = np.asarray(centers_m, dtype=np.float64).reshape(-1, 3)
    truth = frame.truth
    others = truth.vehicle_ids != frame.vehicle_id
    counts = np.bincount(frame.hit_vehicle[frame.hit_vehicle >= 0], minlength=int(truth.vehicle_ids.max(initial=0)) + 1)
    points = np.where(others, counts[truth.vehicle_ids], 0)
    visible = np.flatnonzero(points >= min_points)
    association = associate(truth.centers[visible, :2], centers_m[:, :2], gate_m=match_radius_m)
    rows, cols = association.pairs[:, 0], association.pairs[:, 1]
    errors = np.linalg.norm(truth.centers[visible[rows]] - centers_m[cols], axis=1)
    matched_points = points[visible[rows]]
    near_any = cdist(centers_m[:, :2], truth.centers[others, :2]).min(axis=1, initial=np.inf) <= match_radius_m
    return FrameScore(
        errors, len(visible), len(rows), int((points >= 50).sum()), int((matched_points >= 50).sum()),
        len(centers_m), int(near_any.sum()),
    )
