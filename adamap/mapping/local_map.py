"""The vehicle side of the map: the state rebuilt from the edge's deltas and snapshots.

A `LocalMap` applies `MapUpdate`s in order. A snapshot replaces the whole state; a delta sets
the attributes it carries on the objects it names, adds objects it does not know yet (kept
partial until a snapshot fills them in, when a delta arrives before any snapshot) and drops the
removed ids. The edge keeps a `LocalMap` of everything it published, so a vehicle that applied
the same updates holds a map `state_equal` to the edge's.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import linear_sum_assignment

from adamap.schema import MapObject, MapUpdate, VehicleState

_INFEASIBLE = 1e9


class LocalMap:
    """Objects and vehicles as the edge's updates describe them."""

    def __init__(self):
        self._objects: dict[int, MapObject] = {}
        self._vehicles: dict[int, VehicleState] = {}
        self.frame = -1
        self.stamp_ns = 0
        self.has_snapshot = False
        self._columns: _Columns | None = None

    def apply(self, update: MapUpdate) -> None:
        """Apply a delta or a snapshot."""
        self._columns = None
        if update.kind == "snapshot":
            self._objects = {obj.object_id: _copy(obj) for obj in update.objects}
            self._vehicles = {state.vehicle_id: state for state in update.vehicles}
            self.has_snapshot = True
        else:
            for obj in update.objects:
                self._merge(obj)
            for object_id in update.removed:
                self._objects.pop(object_id, None)
            for state in update.vehicles:
                self._vehicles[state.vehicle_id] = state
        self.frame, self.stamp_ns = update.frame, update.stamp_ns

    def _merge(self, delta: MapObject) -> None:
        known = self._objects.get(delta.object_id)
        if known is None:
            self._objects[delta.object_id] = _copy(delta)
            return
        for name, value in delta.changed_fields().items():
            setattr(known, name, value)

    def objects(self) -> list[MapObject]:
        """Every object, by increasing object id (partial ones included)."""
        return [self._objects[key] for key in sorted(self._objects)]

    def object(self, object_id: int) -> MapObject | None:
        return self._objects.get(object_id)

    def vehicles(self) -> list[VehicleState]:
        """Every CAV's last state, by increasing vehicle id."""
        return [self._vehicles[key] for key in sorted(self._vehicles)]

    def vehicle(self, vehicle_id: int) -> VehicleState | None:
        return self._vehicles.get(vehicle_id)

    def predicted_centers(self, *, now_ns: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Object ids (M,) and their centres (M, 3) dead-reckoned to `now_ns` (default: the last update)."""
        now_ns = self.stamp_ns if now_ns is None else now_ns
        columns = self.columns()
        centers = columns.center_m.copy()
        moving = columns.moves
        dt_s = (now_ns - columns.last_seen_ns[moving]) / 1e9
        centers[moving, :2] = columns.kalman_state[moving, :2] + dt_s[:, None] * columns.kalman_state[moving, 2:]
        return columns.object_id.copy(), centers

    def columns(self) -> _Columns:
        """The objects with a centre as arrays, by increasing id (rebuilt after each update, then shared)."""
        if self._columns is None:
            self._columns = _Columns([obj for obj in self.objects() if obj.center_m is not None])
        return self._columns

    def match(self, centers_m: np.ndarray, *, gate_m: float, now_ns: int | None = None) -> np.ndarray:
        """(K,) object id of the predicted map object nearest each centre (K, 3), -1 beyond the gate.

        One-to-one (Hungarian on the XY distances), so two tracks never claim the same object.
        """
        centers_m = np.asarray(centers_m, np.float64).reshape(-1, 3)
        result = np.full(len(centers_m), -1, np.int64)
        ids, predicted = self.predicted_centers(now_ns=now_ns)
        if len(ids) == 0 or len(centers_m) == 0:
            return result
        cost = np.linalg.norm(centers_m[:, None, :2] - predicted[None, :, :2], axis=2)
        rows, cols = linear_sum_assignment(np.where(cost <= gate_m, cost, _INFEASIBLE))
        ok = cost[rows, cols] <= gate_m
        result[rows[ok]] = ids[cols[ok]]
        return result

    def has_good_shape(self, object_id: int, *, now_ns: int, max_age_s: float, min_points: int) -> bool:
        """Whether the edge holds a fused shape of `object_id` good enough to reuse (AdaMap-Reuse)."""
        obj = self._objects.get(object_id)
        if obj is None or obj.shape_quality is None or obj.shape_stamp_ns is None:
            return False
        age_s = (now_ns - obj.shape_stamp_ns) / 1e9
        return obj.shape_quality >= min_points and age_s <= max_age_s

    def state(self) -> dict:
        """The whole state as plain comparable values (arrays as dtype, shape and bytes)."""
        return {
            "objects": {key: _plain(obj) for key, obj in sorted(self._objects.items())},
            "vehicles": {key: _plain(state) for key, state in sorted(self._vehicles.items())},
        }

    def state_equal(self, other: LocalMap) -> bool:
        """Whether `other` holds exactly the same objects and vehicles."""
        return self.state() == other.state()


class _Columns:
    """Objects with a centre as arrays: `object_id` (M,), `center_m` (M, 3), `kalman_state` (M, 4)
    and `last_seen_ns` (M,) where `moves` (M,) (both known), `size_m` (M, 3) and `yaw_rad` (M,)
    where `has_box` (M,)."""

    def __init__(self, objects: list[MapObject]):
        count = len(objects)
        self.object_id = np.array([obj.object_id for obj in objects], np.int64)
        self.center_m = np.array([obj.center_m for obj in objects], np.float64).reshape(count, 3)
        self.moves = np.array([obj.kalman_state is not None and obj.last_seen_ns is not None for obj in objects], bool)
        self.kalman_state = np.zeros((count, 4))
        self.last_seen_ns = np.zeros(count, np.int64)
        if self.moves.any():
            moving = [obj for obj, moves in zip(objects, self.moves) if moves]
            self.kalman_state[self.moves] = np.array([obj.kalman_state for obj in moving], np.float64)
            self.last_seen_ns[self.moves] = [obj.last_seen_ns for obj in moving]
        self.has_box = np.array([obj.size_m is not None and obj.yaw_rad is not None for obj in objects], bool)
        self.size_m = np.zeros((count, 3))
        self.yaw_rad = np.zeros(count)
        if self.has_box.any():
            boxed = [obj for obj, has in zip(objects, self.has_box) if has]
            self.size_m[self.has_box] = np.array([obj.size_m for obj in boxed], np.float64)
            self.yaw_rad[self.has_box] = [obj.yaw_rad for obj in boxed]


def predicted_center(obj: MapObject, *, now_ns: int) -> np.ndarray:
    """(3,) centre of `obj` moved along its Kalman velocity from `last_seen_ns` to `now_ns`."""
    center = np.array(obj.center_m, np.float64)
    if obj.kalman_state is None or obj.last_seen_ns is None:
        return center
    dt_s = (now_ns - obj.last_seen_ns) / 1e9
    center[:2] = np.asarray(obj.kalman_state[:2], np.float64) + dt_s * np.asarray(obj.kalman_state[2:], np.float64)
    return center


def _copy(obj: MapObject) -> MapObject:
    return dataclasses.replace(obj, viewers=None if obj.viewers is None else list(obj.viewers))


def _plain(message) -> tuple:
    items = []
    for f in dataclasses.fields(message):
        value = getattr(message, f.name)
        if isinstance(value, np.ndarray):
            value = (value.dtype.str, value.shape, value.tobytes())
        elif isinstance(value, list):
            value = tuple(value)
        items.append((f.name, value))
    return tuple(items)
