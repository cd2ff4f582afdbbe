"""The viewer's own copy of the map: objects by id, the CAVs, and each object's recent centres.

`MapState.apply(update)` follows the wire rules of `MapUpdate`: a snapshot replaces every
object, a delta sets only the fields it carries over the stored object, and removed ids leave.
It returns what changed, so that the logger logs only that.
"""

from __future__ import annotations

import collections
import dataclasses
from dataclasses import dataclass, field

import numpy as np

from adamap.schema import MapObject, MapUpdate, VehicleState


@dataclass
class Changes:
    """What one or more applied updates changed: object ids set or removed, CAVs with a new report.

    `frame` and `stamp_ns` are those of the newest update applied.
    """

    frame: int = -1
    stamp_ns: int = 0
    changed: set[int] = field(default_factory=set)
    shape_changed: set[int] = field(default_factory=set)
    removed: set[int] = field(default_factory=set)
    vehicles: set[int] = field(default_factory=set)
    vehicles_gone: set[int] = field(default_factory=set)
    snapshot: bool = False

    def merge(self, later: Changes) -> None:
        """Fold `later` (applied after this) into this."""
        self.frame, self.stamp_ns = later.frame, later.stamp_ns
        self.removed = (self.removed - later.changed) | later.removed
        self.changed = (self.changed - later.removed) | later.changed
        self.shape_changed = (self.shape_changed - later.removed) | later.shape_changed
        self.vehicles = (self.vehicles - later.vehicles_gone) | later.vehicles
        self.vehicles_gone = (self.vehicles_gone - later.vehicles) | later.vehicles_gone
        self.snapshot = self.snapshot or later.snapshot


class MapState:
    """Objects by id, CAVs by id, and the last `trail_length` centres of each object."""

    def __init__(self, *, trail_length: int = 30):
        self.objects: dict[int, MapObject] = {}
        self.vehicles: dict[int, VehicleState] = {}
        self.trails: dict[int, collections.deque] = {}
        self.trail_length = trail_length
        self.frame = -1
        self.stamp_ns = 0

    def apply(self, update: MapUpdate) -> Changes:
        """Apply one update; what it changed."""
        changes = Changes(frame=update.frame, stamp_ns=update.stamp_ns, snapshot=update.kind == "snapshot")
        if update.kind == "snapshot":
            incoming = {obj.object_id for obj in update.objects}
            changes.removed = set(self.objects) - incoming
            for object_id in changes.removed:
                self._drop(object_id)
        before = self.objects
        if update.kind == "snapshot":
            self.objects = {}
        for obj in update.objects:
            self._set(obj, changes, before.get(obj.object_id))
        for object_id in update.removed:
            if object_id in self.objects:
                self._drop(object_id)
                changes.removed.add(object_id)
                changes.changed.discard(object_id)
                changes.shape_changed.discard(object_id)
        self._set_vehicles(update, changes)
        self.frame, self.stamp_ns = update.frame, update.stamp_ns
        return changes

    def _set(self, obj: MapObject, changes: Changes, before: MapObject | None) -> None:
        """Set `obj`'s fields over the stored object (a snapshot's objects start afresh)."""
        old_shape = None if before is None else before.shape_points
        fields = obj.changed_fields()
        stored = dataclasses.replace(self.objects.get(obj.object_id) or MapObject(object_id=obj.object_id), **fields)
        self.objects[obj.object_id] = stored
        changes.changed.add(obj.object_id)
        if "shape_points" in fields and (old_shape is None or not np.array_equal(old_shape, fields["shape_points"])):
            changes.shape_changed.add(obj.object_id)
        if "center_m" in fields:
            trail = self.trails.setdefault(obj.object_id, collections.deque(maxlen=self.trail_length))
            centre = np.asarray(stored.center_m, dtype=np.float64)
            if not trail or not np.allclose(trail[-1], centre):
                trail.append(centre)

    def _drop(self, object_id: int) -> None:
        self.objects.pop(object_id, None)
        self.trails.pop(object_id, None)

    def _set_vehicles(self, update: MapUpdate, changes: Changes) -> None:
        incoming = {state.vehicle_id: state for state in update.vehicles}
        if update.kind == "snapshot":
            changes.vehicles_gone = set(self.vehicles) - set(incoming)
            for vehicle_id in changes.vehicles_gone:
                del self.vehicles[vehicle_id]
        for vehicle_id, state in incoming.items():
            old = self.vehicles.get(vehicle_id)
            if old is None or old.frame != state.frame or not np.array_equal(old.pose, state.pose):
                changes.vehicles.add(vehicle_id)
            self.vehicles[vehicle_id] = state

    def trail(self, object_id: int) -> np.ndarray:
        """(K, 3) the object's recent centres, oldest first."""
        return np.array(self.trails.get(object_id, ()), dtype=np.float64).reshape(-1, 3)
