"""Map updates on the downlink: which attributes changed, and when a snapshot goes out.

A delta compares each object's current state with what was last published for it (the edge's
mirror `LocalMap`), with small tolerances, and carries only the attributes that changed.
Kinematics (centre, velocity, Kalman state, `last_seen_ns`) travel together and only when the
published state, dead-reckoned to now, has drifted from the current one by more than the
tolerance: an object driving at constant velocity costs nothing. The covariance travels on its
own, when its relative change passes `delta_covariance_rel`. The shape's quality and stamp go
with its points, or alone when the stamp has aged `delta_shape_stamp_s` (AdaMap-Reuse reads it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from adamap.config import MappingConfig
from adamap.mapping.local_map import predicted_center
from adamap.schema import MapObject, VehicleState

KINEMATICS = ("center_m", "velocity_mps", "kalman_state", "last_seen_ns")
OTHERS = ("kalman_covariance", "yaw_rad", "size_m", "label", "existence_probability", "state", "viewers",
          "shape_points")
SHAPE_TAGS = ("shape_quality", "shape_stamp_ns")


def object_delta(current: MapObject, published: MapObject | None, *, now_ns: int, config: MappingConfig) -> MapObject | None:
    """`current` reduced to the attributes that differ from `published`; None when nothing does."""
    if published is None:
        return current
    changed = {}
    if _kinematics_changed(current, published, now_ns=now_ns, config=config):
        changed.update({name: getattr(current, name) for name in KINEMATICS})
    for name in OTHERS:
        value = getattr(current, name)
        if value is not None and _differs(name, value, getattr(published, name), config):
            changed[name] = value
    if current.shape_stamp_ns is not None and (
        "shape_points" in changed or published.shape_stamp_ns is None
        or current.shape_stamp_ns - published.shape_stamp_ns >= config.delta_shape_stamp_s * 1e9
    ):
        changed.update({name: getattr(current, name) for name in SHAPE_TAGS if getattr(current, name) is not None})
    return MapObject(object_id=current.object_id, **changed) if changed else None


def _kinematics_changed(current: MapObject, published: MapObject, *, now_ns: int, config: MappingConfig) -> bool:
    if any(getattr(published, name) is None for name in KINEMATICS):
        return True
    predicted = predicted_center(published, now_ns=now_ns)
    now_center = predicted_center(current, now_ns=now_ns)
    if np.max(np.abs(predicted - now_center)) > config.delta_position_m:
        return True
    if current.last_seen_ns - published.last_seen_ns >= config.delta_seen_s * 1e9:
        return True
    return bool(np.max(np.abs(np.asarray(current.kalman_state[2:]) - published.kalman_state[2:])) > config.delta_velocity_mps)


def _differs(name: str, value, old, config: MappingConfig) -> bool:
    if old is None:
        return True
    if name == "yaw_rad":
        return abs(math.remainder(value - old, 2 * math.pi)) > config.delta_yaw_rad
    if name == "size_m":
        return float(np.max(np.abs(np.asarray(value) - old))) > config.delta_size_m
    if name == "existence_probability":
        return abs(value - old) > config.delta_probability
    if name == "kalman_covariance":
        reference = max(float(np.linalg.norm(old)), 1e-9)
        return float(np.linalg.norm(np.asarray(value) - old)) / reference > config.delta_covariance_rel
    if name == "shape_points":
        return value.shape != old.shape or not np.array_equal(value, old)
    return value != old


def vehicle_changed(current: VehicleState, published: VehicleState | None) -> bool:
    """Whether a CAV's state differs from the one last published."""
    if published is None:
        return True
    if (current.vehicle_id, current.frame, current.transmission_ms, current.edge_ms, current.size_bytes,
            current.rate_bps) != (published.vehicle_id, published.frame, published.transmission_ms, published.edge_ms,
                                  published.size_bytes, published.rate_bps):
        return True
    return not np.array_equal(current.pose, published.pose)


@dataclass
class UpdatePublisher:
    """Says which kind of update goes out each frame: a snapshot every `snapshot_every_frames`
    (the first frame included) and whenever one was requested (a late joiner), else a delta."""

    config: MappingConfig
    _requested: bool = True
    _last_snapshot_frame: int | None = None

    def request_snapshot(self) -> None:
        """Send a snapshot with the next update (e.g. a vehicle joined)."""
        self._requested = True

    def kind(self, frame: int) -> str:
        """"snapshot" or "delta" for `frame` (does not change the publisher)."""
        if self._requested or self._last_snapshot_frame is None:
            return "snapshot"
        return "snapshot" if frame - self._last_snapshot_frame >= self.config.snapshot_every_frames else "delta"

    def publish(self, global_map, *, frame: int, stamp_ns: int, edge_ms: float = 0.0):
        """The MapUpdate of `frame` from `global_map` (a `GlobalMap`), delta or snapshot."""
        if self.kind(frame) == "snapshot":
            self._requested = False
            self._last_snapshot_frame = frame
            return global_map.snapshot(frame, stamp_ns, edge_ms=edge_ms)
        return global_map.delta(frame, stamp_ns, edge_ms=edge_ms)
