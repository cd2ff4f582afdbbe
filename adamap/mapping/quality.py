"""Map quality against ground truth: completeness, position error, identity switches, shape fidelity.

A ground-truth vehicle is *relevant* when it lies within `quality_range_m` (XY) of any CAV, and
*in the map* when a map object is assigned to it (Hungarian on XY centre distance) within
`quality_match_m`. Shape fidelity is the CD-L1 in metres, in true scale, between an object's
fused box-frame cloud placed in the world and the vehicle's true surface points:
(mean nearest distance cloud -> surface + mean nearest distance surface -> cloud) / 2. It is
given twice: with the cloud placed by the map's box (what a map user sees) and by the true box
(the shape alone).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from adamap.config import MappingConfig
from adamap.mapping.local_map import predicted_center
from adamap.schema import MapObject
from adamap.world.source import GroundTruthBoxes
from adamap.representation.frames import from_box_frame
from adamap.representation.losses import cd_l1

_INFEASIBLE = 1e9


class IdentityTracker:
    """Counts identity switches across frames: a vehicle matched to another object id than before."""

    def __init__(self):
        self._last: dict[int, int] = {}
        self.switches = 0

    def update(self, pairs: dict[int, int]) -> int:
        """Record this frame's vehicle id -> object id pairs; returns the switches in this frame."""
        switches = sum(1 for vid, oid in pairs.items() if vid in self._last and self._last[vid] != oid)
        self._last.update(pairs)
        self.switches += switches
        return switches


def match_truth(centers_xy: np.ndarray, truth_xy: np.ndarray, *, gate_m: float) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one pairs (map index (P,), truth index (P,)) within `gate_m`."""
    if len(centers_xy) == 0 or len(truth_xy) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    cost = np.linalg.norm(centers_xy[:, None, :] - truth_xy[None, :, :], axis=2)
    rows, cols = linear_sum_assignment(np.where(cost <= gate_m, cost, _INFEASIBLE))
    ok = cost[rows, cols] <= gate_m
    return rows[ok], cols[ok]


def box_to_world(cloud_box: np.ndarray, *, center_m: np.ndarray, yaw_rad: float, size_m: np.ndarray) -> np.ndarray:
    """(N, 3) world points of a box-frame cloud (unit half-sizes) placed in a box."""
    return from_box_frame(cloud_box, center=center_m, size=size_m, yaw=yaw_rad)


def map_quality(
    map_objects: list[MapObject],
    truth: GroundTruthBoxes,
    cav_positions: np.ndarray,
    *,
    config: MappingConfig | None = None,
    stamp_ns: int | None = None,
    tracker: IdentityTracker | None = None,
    true_surface: Callable[[int], np.ndarray] | None = None,
    exclude_vehicle_ids: np.ndarray | None = None,
) -> dict:
    """Quality of a map (full `MapObject`s) against the truth of one frame.

    `cav_positions` (M, 2+) world XY of the CAVs; `stamp_ns` dead-reckons objects to the truth's
    time (else their published centres); `tracker` carries identity switches across frames;
    `true_surface(vehicle_id)` gives (N, 3) world surface points for shape fidelity;
    `exclude_vehicle_ids` leaves vehicles (e.g. the CAVs themselves) out of the relevant set.
    """
    config = config or MappingConfig()
    objects = [obj for obj in map_objects if obj.center_m is not None]
    centers = np.array([obj.center_m if stamp_ns is None else predicted_center(obj, now_ns=stamp_ns)
                        for obj in objects]).reshape(-1, 3)
    relevant = _relevant(truth, np.asarray(cav_positions, np.float64), config.quality_range_m, exclude_vehicle_ids)
    map_index, truth_pos = match_truth(centers[:, :2], truth.centers[relevant, :2], gate_m=config.quality_match_m)
    truth_index = relevant[truth_pos]
    errors = np.linalg.norm(centers[map_index, :2] - truth.centers[truth_index, :2], axis=1)
    pairs = {int(truth.vehicle_ids[t]): objects[m].object_id for m, t in zip(map_index, truth_index)}
    result = {
        "relevant": int(len(relevant)),
        "in_map": int(len(map_index)),
        "completeness": len(map_index) / len(relevant) if len(relevant) else 1.0,
        "map_objects": len(objects),
        "unmatched_objects": len(objects) - len(map_index),
        "position_error_mean_m": float(errors.mean()) if len(errors) else None,
        "position_error_p95_m": float(np.percentile(errors, 95)) if len(errors) else None,
        "identity_switches": tracker.update(pairs) if tracker is not None else None,
        "identity_switches_total": tracker.switches if tracker is not None else None,
    }
    if true_surface is not None:
        result.update(_fidelity(objects, centers, map_index, truth_index, truth, true_surface))
    return result


def _relevant(truth: GroundTruthBoxes, cav_positions: np.ndarray, range_m: float, exclude) -> np.ndarray:
    if len(truth) == 0 or len(cav_positions) == 0:
        return np.zeros(0, np.int64)
    near = cKDTree(cav_positions[:, :2]).query(truth.centers[:, :2], distance_upper_bound=range_m)[0] <= range_m
    if exclude is not None:
        near &= ~np.isin(truth.vehicle_ids, np.asarray(exclude))
    return np.flatnonzero(near)


def _fidelity(objects, centers, map_index, truth_index, truth: GroundTruthBoxes, true_surface) -> dict:
    in_map_box, in_true_box = [], []
    for m, t in zip(map_index, truth_index):
        obj = objects[m]
        if obj.shape_points is None or len(obj.shape_points) == 0:
            continue
        surface = np.asarray(true_surface(int(truth.vehicle_ids[t])), np.float64)
        cloud = np.asarray(obj.shape_points, np.float64)
        placed = box_to_world(cloud, center_m=centers[m], yaw_rad=obj.yaw_rad, size_m=obj.size_m)
        true_placed = box_to_world(cloud, center_m=truth.centers[t], yaw_rad=float(truth.yaws[t]), size_m=truth.sizes[t])
        in_map_box.append(cd_l1(placed, surface))
        in_true_box.append(cd_l1(true_placed, surface))
    return {
        "shapes_scored": len(in_map_box),
        "shape_cd_l1_m_mean": float(np.mean(in_map_box)) if in_map_box else None,
        "shape_cd_l1_true_box_m_mean": float(np.mean(in_true_box)) if in_true_box else None,
    }
