"""The evaluation's baselines that are pure decisions: VIPS and Where2comm.

VIPS sends every detected object with its raw points (zstd-compressed float32). Where2comm sends
the raw points of what its neighbours cannot see:
- the areas: every point of the scan outside the detected objects that lies in a cell of
  `ControlConfig.blind_spot_cell_m` which some neighbour has within its LiDAR range but behind an
  occluder (`adamap.control.areas`), in one zstd-compressed float32 block of the report;
- the objects: an object is sent, with its raw points, when some other CAV whose LiDAR is within
  range of the object is predicted (`adamap.control.visibility`) to see fewer than
  `ControlConfig.blind_spot_points` points of it.
With no neighbour nothing is sent.
"""

from __future__ import annotations

import time

import numpy as np

from adamap.config import ControlConfig, LidarConfig
from adamap.control.areas import points_in_blind_cells
from adamap.control.visibility import predict_points
from adamap.policies.base import Decision, DecisionContext, PolicyBase, defaults, uniform_decision


class Vips(PolicyBase):
    """Every object, raw points with zstd."""

    name = "vips"

    def decide(self, context: DecisionContext) -> Decision:
        return uniform_decision(len(context.num_points), send=True, codec="zstd-float32")


class Where2comm(PolicyBase):
    """Raw points of the areas and objects that lie in a neighbour's blind spot."""

    name = "where2comm"
    wants_scan = True

    def decide(self, context: DecisionContext) -> Decision:
        control, lidar, _ = defaults(context, self.control, self.lidar)
        started = time.perf_counter()
        send = blind_spots(context, control=control, lidar=lidar)
        decision = uniform_decision(len(send), send=send, codec="zstd-float32")
        if context.scan_xy_m is not None:
            decision.send_scan = blind_areas(context, control=control, lidar=lidar)
        decision.select_ms = (time.perf_counter() - started) * 1e3
        return decision


def blind_areas(context: DecisionContext, *, control: ControlConfig, lidar: LidarConfig) -> np.ndarray:
    """(N,) which of the context's scan points (`scan_xy_m`) lie in a blind-spot cell of some neighbour whose
    LiDAR range reaches the ego's."""
    ego = context.viewers.get(context.vehicle_id)
    neighbours = np.array([np.asarray(position, dtype=np.float64)[:2] for vehicle_id, position in sorted(context.viewers.items())
                           if vehicle_id != context.vehicle_id]).reshape(-1, 2)
    if ego is not None:
        neighbours = neighbours[np.hypot(*(neighbours - np.asarray(ego)[:2]).T) <= 2 * lidar.range_m]
    return points_in_blind_cells(np.asarray(context.scan_xy_m).reshape(-1, 2), viewers_xy=neighbours,
                                 occluders=context.occluders, range_m=lidar.range_m, cell_m=control.blind_spot_cell_m)


def blind_spots(context: DecisionContext, *, control: ControlConfig, lidar: LidarConfig) -> np.ndarray:
    """(K,) whether some neighbour within range of the object would see too few of its points."""
    neighbours = sorted(vehicle_id for vehicle_id in context.viewers if vehicle_id != context.vehicle_id)
    if not neighbours or len(context.num_points) == 0:
        return np.zeros(len(context.num_points), dtype=bool)
    positions = np.array([context.viewers[vehicle_id] for vehicle_id in neighbours], dtype=np.float64)
    points = predict_points(
        objects=context.objects,
        viewers_m=positions,
        occluders=context.occluders,
        lidar=lidar,
        subspaces=control.subspaces,
        samples=control.face_samples,
    ).sum(axis=2)
    distance = np.linalg.norm(positions[None, :, :2] - context.objects.centers_m[:, None, :2], axis=2)
    in_range = distance <= lidar.range_m
    return (in_range & (points < control.blind_spot_points)).any(axis=1)
