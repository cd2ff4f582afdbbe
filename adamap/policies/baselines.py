"""The evaluation's baselines that are pure decisions: VIPS and Where2comm.

VIPS sends every detected object with its raw points (zstd-compressed float32). Where2comm sends
raw points only of what its neighbours cannot see: an object is sent when some other CAV whose
LiDAR is within range of the object is predicted (`adamap.control.visibility`) to see fewer
than `ControlConfig.blind_spot_points` points of it; with no such neighbour nothing is sent.
"""

from __future__ import annotations

import time

import numpy as np

from adamap.config import ControlConfig, LidarConfig
from adamap.control.visibility import predict_points
from adamap.policies.base import Decision, DecisionContext, PolicyBase, defaults, uniform_decision


class Vips(PolicyBase):
    """Every object, raw points with zstd."""

    name = "vips"

    def decide(self, context: DecisionContext) -> Decision:
        return uniform_decision(len(context.num_points), send=True, codec="zstd-float32")


class Where2comm(PolicyBase):
    """Raw points of the objects that lie in a neighbour's blind spot."""

    name = "where2comm"

    def decide(self, context: DecisionContext) -> Decision:
        control, lidar, _ = defaults(context, self.control, self.lidar)
        started = time.perf_counter()
        send = blind_spots(context, control=control, lidar=lidar)
        decision = uniform_decision(len(send), send=send, codec="zstd-float32")
        decision.select_ms = (time.perf_counter() - started) * 1e3
        return decision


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
