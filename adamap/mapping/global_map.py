"""The edge's global map (paper Sec. 3.6): predictive matching, trajectory update, multi-view fusion.

Each frame, `GlobalMap.ingest` predicts every object's constant-velocity Kalman trajectory to the
frame's stamp, matches every received descriptor to the object whose *predicted* centre is
nearest within `match_gate_m` (several CAVs' descriptors merge into one object; unmatched ones
start new objects), updates the matched trajectories with all their descriptors at once, fuses
the reconstructed box-frame clouds into each object's shape, and runs the lifecycle
tentative -> confirmed (`confirm_hits` frames seen) -> lost (unseen `lost_after_s`) -> removed
(unseen `remove_after_s`; a tentative object unseen `lost_after_s` is removed at once).

`delta` and `snapshot` turn the map into `MapUpdate`s; the map keeps a mirror `LocalMap` of all
it published, against which deltas are computed and which equals any subscriber's local map.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from adamap.config import MappingConfig
from adamap.mapping import kalman
from adamap.mapping.fusion import ShapeGrids, choose_views, downsample
from adamap.mapping.local_map import LocalMap
from adamap.mapping.matching import cluster_unmatched, match_to_objects
from adamap.mapping.table import CONFIRMED, LOST, STATE_NAMES, TENTATIVE, ObjectTable
from adamap.mapping.updates import object_delta, vehicle_changed
from adamap.schema import LABELS, DescriptorColumns, MapObject, MapUpdate, ObjectDescriptor, VehicleState


ShapeSource = Callable[[np.ndarray, int, int], list]
"""decode_shapes(indices (V,), points_per_view, offset) -> V box-frame clouds (None where none)."""


@dataclass
class Observation:
    """One received descriptor with its decoded cloud.

    `cloud_box` (N, 3): the reconstruction in the object's box frame (centred, yaw-aligned,
    divided by the half-sizes), None for a box-only descriptor (codec "none").
    `vehicle_position_m` (3,) or (2,): where the reporting CAV was.
    With `GlobalMap.ingest(decode_shapes=...)`, `cloud_box` may stay None for a descriptor
    with a shape: the map decodes only the views it fuses.
    """

    vehicle_id: int
    descriptor: ObjectDescriptor
    cloud_box: np.ndarray | None
    vehicle_position_m: np.ndarray


@dataclass
class IngestStats:
    """What one `ingest` did and how long it took (thread CPU time of the calling thread, ms)."""

    frame: int
    descriptors: int
    matched: int
    new_objects: int
    merged: int
    removed: int
    objects: int
    clouds_fused: int
    match_ms: float
    fuse_ms: float
    decode_ms: float = 0.0


@dataclass
class _Batch:
    """A frame's descriptors as arrays: vehicle ids (K,), measurements z (K, 4) and R (K, 4, 4)
    at the frame stamp, heights, yaws, sizes (K, 3), existence, label index and probability."""

    vehicle_ids: np.ndarray
    z: np.ndarray
    R: np.ndarray
    height_m: np.ndarray
    yaw_rad: np.ndarray
    size_m: np.ndarray
    existence: np.ndarray
    label: np.ndarray
    label_probability: np.ndarray
    rf: np.ndarray
    has_shape: np.ndarray


class GlobalMap:
    """The edge's map of every object the CAVs report."""

    def __init__(self, config: MappingConfig):
        self.config = config
        self.table = ObjectTable()
        self.grids = ShapeGrids(grid=config.fuse_grid, budget_points=config.fused_points)
        self.published = LocalMap()
        self._next_object_id = 0
        self._removed: list[int] = []
        self._vehicles: dict[int, VehicleState] = {}
        self._downlink: dict[int, tuple[int, np.ndarray, int]] = {}
        self._fusions = 0
        self._fused_frame = -1
        self._fused_views: dict[int, int] = {}
        """Views fused per object id in `_fused_frame` (the per-frame budget spans micro-batches)."""

    # -- ingest ---------------------------------------------------------------------------------

    def ingest(self, *, frame: int, stamp_ns: int, observations: list[Observation],
               decode_shapes: ShapeSource | None = None) -> IngestStats:
        """Match, update, fuse and age the map with one frame's observations.

        At most `fuse_views_per_object` views of an object are fused per frame, over all the
        calls of that frame (lowest RF first, the CAVs taken in turns across frames). With `decode_shapes(indices,
        points_per_view, offset)` (box-frame clouds of `observations[indices]`, None where
        none), only those views are decoded; its time is `decode_ms`, apart from match and fuse.
        """
        start = time.thread_time()
        columns = DescriptorColumns.from_descriptors([obs.descriptor for obs in observations],
                                                     [obs.vehicle_id for obs in observations])
        clouds = [obs.cloud_box for obs in observations]
        setup_ms = (time.thread_time() - start) * 1e3
        stats = self._ingest(frame=frame, stamp_ns=stamp_ns, columns=columns, clouds=clouds, decode_shapes=decode_shapes)
        stats.match_ms += setup_ms
        return stats

    def ingest_columns(self, *, frame: int, stamp_ns: int, columns: DescriptorColumns,
                       decode_shapes: ShapeSource | None = None) -> IngestStats:
        """`ingest` for descriptors as columns (`columns.vehicle_id` the reporting CAVs), as the
        edge decodes them; shapes come only from `decode_shapes`."""
        return self._ingest(frame=frame, stamp_ns=stamp_ns, columns=columns, clouds=None, decode_shapes=decode_shapes)

    def _ingest(self, *, frame: int, stamp_ns: int, columns: DescriptorColumns, clouds: list | None,
                decode_shapes: ShapeSource | None) -> IngestStats:
        start = time.thread_time()
        batch = _batch(columns, stamp_ns=stamp_ns, config=self.config)
        rows, matched, new_objects = self._associate(batch, stamp_ns=stamp_ns)
        touched = self._update(rows, batch, stamp_ns=stamp_ns)
        fuse_start = time.thread_time()
        clouds_fused, decode_ms = self._fuse(rows, clouds, batch, frame=frame, stamp_ns=stamp_ns,
                                             decode_shapes=decode_shapes)
        fuse_ms = (time.thread_time() - fuse_start) * 1e3 - decode_ms
        merged = self._merge_duplicates(touched)
        removed = self._age(stamp_ns=stamp_ns)
        match_ms = (time.thread_time() - start) * 1e3 - fuse_ms - decode_ms
        return IngestStats(frame, len(columns), matched, new_objects, merged, removed, len(self.table),
                           clouds_fused, match_ms, fuse_ms, decode_ms)

    def mark_seen(self, object_ids, vehicle_ids, *, stamp_ns: int) -> int:
        """Objects CAVs saw where the map predicts them (AdaMap-Reuse's `seen` lists; `vehicle_ids`
        the CAV of each): each is seen at `stamp_ns` and its state predicted to it, with no
        measurement, so that its covariance grows as an unseen one's and the next measured row
        weighs in fully. Ids the map no longer holds are left out; returns how many it holds."""
        table = self.table
        rows = table.rows_of(object_ids)
        held = rows >= 0
        rows, vehicle_ids = rows[held], np.asarray(vehicle_ids, np.int64).reshape(-1)[held]
        if not len(rows):
            return 0
        touched, group = np.unique(rows, return_inverse=True)
        ahead = touched[table.updated_ns[touched] < stamp_ns]  # a report older than the state does not move it back
        table.x[ahead], table.P[ahead] = kalman.predict(table.x[ahead], table.P[ahead], (stamp_ns - table.updated_ns[ahead]) / 1e9,
                                                        accel_std_mps2=self.config.process_noise_mps2)
        table.updated_ns[ahead] = stamp_ns
        table.last_seen_ns[touched] = np.maximum(table.last_seen_ns[touched], stamp_ns)
        table.hits[touched] += 1
        for k, row in enumerate(touched.tolist()):
            table.viewers[row] = sorted(set(vehicle_ids[group == k].tolist()))
        return len(rows)

    def _associate(self, batch: _Batch, *, stamp_ns: int) -> tuple[np.ndarray, int, int]:
        """(K,) map row of each descriptor (new rows appended), matched count, new objects."""
        table = self.table
        x_pred, _ = kalman.predict(table.x, table.P, (stamp_ns - table.updated_ns) / 1e9,
                                   accel_std_mps2=self.config.process_noise_mps2)
        rows = match_to_objects(x_pred[:, :2], batch.z[:, :2], batch.vehicle_ids, gate_m=self.config.match_gate_m)
        matched = int(np.count_nonzero(rows >= 0))
        unmatched = np.flatnonzero(rows < 0)
        labels = cluster_unmatched(batch.z[unmatched, :2], batch.vehicle_ids[unmatched], gate_m=self.config.match_gate_m)
        new_count = int(labels.max(initial=-1)) + 1
        if new_count:
            new_rows = self._create(new_count, stamp_ns=stamp_ns)
            rows[unmatched] = new_rows[labels]
        return rows, matched, new_count

    def _create(self, count: int, *, stamp_ns: int) -> np.ndarray:
        table = self.table
        new_rows = table.append(count)
        table.object_id[new_rows] = np.arange(self._next_object_id, self._next_object_id + count)
        self._next_object_id += count
        table.first_seen_ns[new_rows] = stamp_ns
        table.updated_ns[new_rows] = stamp_ns
        table.P[new_rows] = np.eye(4) * 1e6
        table.slot[new_rows] = [self.grids.allocate() for _ in range(count)]
        return new_rows

    def _update(self, rows: np.ndarray, batch: _Batch, *, stamp_ns: int) -> np.ndarray:
        """Kalman update and attributes of every object seen this frame; returns their rows."""
        table, config = self.table, self.config
        touched, group = np.unique(rows, return_inverse=True)
        if len(touched) == 0:
            return touched
        z, R = kalman.fuse_measurements(batch.z, batch.R, group, num_groups=len(touched))
        fresh = table.hits[touched] == 0
        x_pred, P_pred = kalman.predict(table.x[touched], table.P[touched], (stamp_ns - table.updated_ns[touched]) / 1e9,
                                        accel_std_mps2=config.process_noise_mps2)
        x_post, P_post = kalman.update(x_pred, P_pred, z, R)
        x_post[fresh], P_post[fresh] = z[fresh], R[fresh]
        table.x[touched], table.P[touched], table.updated_ns[touched] = x_post, P_post, stamp_ns
        self._update_attributes(touched, group, fresh, batch)
        table.hits[touched] += 1
        table.last_seen_ns[touched] = stamp_ns
        order = np.lexsort((batch.vehicle_ids, group))
        splits = np.split(batch.vehicle_ids[order], np.cumsum(np.bincount(group, minlength=len(touched)))[:-1])
        for row, viewers in zip(touched.tolist(), splits):
            table.viewers[row] = viewers.tolist()
        return touched

    def _update_attributes(self, touched: np.ndarray, group: np.ndarray, fresh: np.ndarray, batch: _Batch) -> None:
        table, n = self.table, len(touched)
        views = np.bincount(group, minlength=n).astype(np.float64)

        def mean(values):
            return np.bincount(group, weights=values, minlength=n) / views

        alpha = np.where(fresh, 1.0, self.config.attribute_smoothing)
        table.z_m[touched] += alpha * (mean(batch.height_m) - table.z_m[touched])
        for axis in range(3):
            table.size_m[touched, axis] += alpha * (mean(batch.size_m[:, axis]) - table.size_m[touched, axis])
        heading = np.stack([mean(np.cos(batch.yaw_rad)), mean(np.sin(batch.yaw_rad))], axis=1)
        old = np.stack([np.cos(table.yaw_rad[touched]), np.sin(table.yaw_rad[touched])], axis=1)
        blended = old + alpha[:, None] * (heading - old)
        table.yaw_rad[touched] = np.arctan2(blended[:, 1], blended[:, 0])
        missed = np.exp(np.bincount(group, weights=np.log1p(-np.minimum(batch.existence, 0.999)), minlength=n))
        table.existence[touched] += alpha * ((1.0 - missed) - table.existence[touched])
        votes = np.zeros((n, len(LABELS)))
        np.add.at(votes, (group, batch.label), batch.label_probability)
        table.label_votes[touched] += votes

    def _fuse(self, rows: np.ndarray, given: list | None, batch: _Batch, *, frame: int, stamp_ns: int,
              decode_shapes: ShapeSource | None) -> tuple[int, float]:
        """Fuse the chosen views of each object; (views fused, ms spent decoding them).
        `given`: a box-frame cloud (or None) per descriptor, decoded beforehand."""
        count = len(rows)
        has_cloud = np.zeros(count, bool) if given is None else np.fromiter(
            (cloud is not None and len(cloud) > 0 for cloud in given), bool, count)
        candidates = np.flatnonzero(has_cloud | (batch.has_shape if decode_shapes is not None else False))
        if len(candidates) == 0:
            return 0, 0.0
        if frame != self._fused_frame:  # the budget of views is per object and frame, across micro-batches
            self._fused_frame, self._fused_views = frame, {}
        object_ids = self.table.object_id[rows[candidates]]
        already = np.fromiter((self._fused_views.get(i, 0) for i in object_ids.tolist()), np.int64, len(candidates))
        chosen = candidates[choose_views(rows[candidates], batch.rf[candidates], batch.vehicle_ids[candidates],
                                         frame=frame, per_object=self.config.fuse_views_per_object, already=already)]
        for object_id in self.table.object_id[rows[chosen]].tolist():
            self._fused_views[object_id] = self._fused_views.get(object_id, 0) + 1
        clouds: list = [None] * len(chosen) if given is None else [given[i] for i in chosen]
        decode_ms = 0.0
        pending = [k for k, cloud in enumerate(clouds) if cloud is None or not len(cloud)]
        if pending:
            start = time.thread_time()
            decoded = decode_shapes(chosen[pending], self.config.fuse_points_per_view, self._fusions)
            for k, cloud in zip(pending, decoded):
                clouds[k] = cloud
            decode_ms = (time.thread_time() - start) * 1e3
        keep = [k for k, cloud in enumerate(clouds) if cloud is not None and len(cloud)]
        if not keep:
            return 0, decode_ms
        cloud_rows = rows[chosen[keep]]
        self.grids.add(self.table.slot[cloud_rows], [clouds[k] for k in keep],
                       points_per_view=self.config.fuse_points_per_view, offset=self._fusions)
        self._fusions += 1
        self.table.shape_stamp_ns[np.unique(cloud_rows)] = stamp_ns
        return len(keep), decode_ms

    def _merge_duplicates(self, touched: np.ndarray) -> int:
        """Merge objects seen this frame whose centres came within `merge_distance_m`; the older stays."""
        if len(touched) < 2:
            return 0
        table = self.table
        pairs = cKDTree(table.x[touched, :2]).query_pairs(self.config.merge_distance_m, output_type="ndarray")
        if len(pairs) == 0:
            return 0
        gone = set()
        for a, b in touched[pairs]:
            older, younger = (a, b) if table.object_id[a] < table.object_id[b] else (b, a)
            if older in gone or younger in gone or not self._same_object(older, younger):
                continue
            self.grids.merge(int(table.slot[older]), int(table.slot[younger]))
            table.viewers[older] = sorted(set(table.viewers[older]) | set(table.viewers[younger]))
            table.shape_stamp_ns[older] = max(table.shape_stamp_ns[older], table.shape_stamp_ns[younger])
            gone.add(younger)
        self._drop(np.isin(np.arange(len(table)), list(gone)))
        return len(gone)

    def _same_object(self, a: int, b: int) -> bool:
        """Close objects are one when they move alike and no CAV reported both."""
        table = self.table
        speed_gap = np.linalg.norm(table.x[a, 2:] - table.x[b, 2:])
        return speed_gap <= self.config.merge_velocity_mps and not set(table.viewers[a]) & set(table.viewers[b])

    def _age(self, *, stamp_ns: int) -> int:
        table, config = self.table, self.config
        unseen_s = (stamp_ns - table.last_seen_ns) / 1e9
        seen = unseen_s <= 0
        table.state[seen & (table.hits >= config.confirm_hits)] = CONFIRMED
        table.state[(table.state == CONFIRMED) & (unseen_s > config.lost_after_s)] = LOST
        drop = ((table.state == TENTATIVE) & (unseen_s > config.lost_after_s)) | (
            (table.state == LOST) & (unseen_s > config.remove_after_s)
        )
        return self._drop(drop)

    def _drop(self, mask: np.ndarray) -> int:
        table = self.table
        for row in np.flatnonzero(mask):
            self.grids.release(int(table.slot[row]))
            object_id = int(table.object_id[row])
            self._downlink.pop(object_id, None)
            self._removed.append(object_id)
        table.keep(~mask)
        return int(np.count_nonzero(mask))

    # -- reading the map ------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.table)

    def object_ids(self) -> np.ndarray:
        return self.table.object_id.copy()

    def fused_cloud(self, object_id: int) -> np.ndarray:
        """(N, 3) float32 fused box-frame cloud of an object (N = its shape quality)."""
        return self.grids.cloud(int(self.table.slot[self.table.row_of(object_id)]))

    def map_objects(self, *, full_shapes: bool = False) -> list[MapObject]:
        """Every object with every attribute as published (float32 kinematics, float16 shape);
        `shape_points` is the downlink cloud and `shape_quality` the fused point count when it was
        made, or the whole fused cloud (float32) and its count now with `full_shapes`."""
        current = self._current(full_shapes=full_shapes)
        return [current.object(row, ALL_FIELDS) for row in range(len(self.table))]

    def _current(self, *, full_shapes: bool = False, resend: set[int] = frozenset()) -> _Current:
        """Every row's attributes as a subscriber receives them (making downlink shapes where due)."""
        table = self.table
        x, count = table.x, len(table)
        shapes, qualities = [], np.zeros(count, np.int64)
        for row in range(count):
            quality = self.grids.quality(int(table.slot[row]))
            if full_shapes:
                shape = self.grids.cloud(int(table.slot[row])) if quality else None
            else:
                shape = self._downlink_shape(row, quality, may_resend=row in resend)
                quality = self._downlink[int(table.object_id[row])][0] if shape is not None else 0
            shapes.append(shape)
            qualities[row] = quality
        return _Current(
            object_id=table.object_id.tolist(),
            center_m=np.column_stack([x[:, 0], x[:, 1], table.z_m]).astype(np.float32),
            yaw_rad=table.yaw_rad.tolist(),
            size_m=table.size_m.astype(np.float32),
            label=np.argmax(table.label_votes, axis=1) if count else np.zeros(0, np.int64),
            existence=np.clip(table.existence, 0.0, 1.0).tolist(),
            velocity_mps=np.column_stack([x[:, 2], x[:, 3], np.zeros(count)]).astype(np.float32),
            kalman_state=x.astype(np.float32),
            kalman_covariance=table.P.astype(np.float32),
            state=table.state.astype(np.int64),
            last_seen_ns=table.last_seen_ns.tolist(),
            viewers=table.viewers,
            shape_points=shapes,
            shape_quality=qualities,
            shape_stamp_ns=table.shape_stamp_ns.tolist(),
        )

    def _downlink_shape(self, row: int, quality: int, *, may_resend: bool = False) -> np.ndarray | None:
        """The float16 downlink cloud: made when an object first has a shape, re-made only where
        `may_resend` (the rows `_resend_rows` picks for a delta)."""
        table, config = self.table, self.config
        object_id = int(table.object_id[row])
        sent = self._downlink.get(object_id)
        if quality and (sent is None or may_resend):
            cloud = self.grids.cloud(int(table.slot[row]))
            points = downsample(cloud, points=config.shape_downlink_points, seed=object_id)
            sent = (quality, points.astype(np.float16), int(table.shape_stamp_ns[row]))
            self._downlink[object_id] = sent
        return None if sent is None else sent[1]

    def _resend_rows(self) -> set[int]:
        """Rows whose shape goes out again in this delta: the fused cloud grew by
        `shape_resend_growth` and the last one sent is `shape_resend_min_s` old; at most
        `shape_resends_per_delta`, the largest growth first."""
        table, config = self.table, self.config
        candidates, growth = [], []
        for row in range(len(table)):
            sent = self._downlink.get(int(table.object_id[row]))
            if sent is None:
                continue
            quality = self.grids.quality(int(table.slot[row]))
            ratio = quality / max(sent[0], 1)
            if ratio >= 1.0 + config.shape_resend_growth and table.shape_stamp_ns[row] - sent[2] >= config.shape_resend_min_s * 1e9:
                candidates.append(row)
                growth.append(ratio)
        order = np.argsort(-np.asarray(growth), kind="stable")[: config.shape_resends_per_delta]
        return {candidates[i] for i in order}

    # -- vehicles and updates -------------------------------------------------------------------

    def set_vehicles(self, states: list[VehicleState]) -> None:
        """Record the CAVs' feedback (pose, delays, bytes, rate) for the next update."""
        for state in states:
            self._vehicles[state.vehicle_id] = state

    def delta(self, frame: int, stamp_ns: int, *, edge_ms: float = 0.0, cell_id: int = 0) -> MapUpdate:
        """Only the changed attributes of changed objects, the removed ids and changed CAV states.

        The rules of `updates.object_delta`, applied to all objects at once: the published
        state of every object is read from the mirror into arrays and compared with the map's.
        """
        current = self._current(resend=self._resend_rows())
        changes = _changed_fields(current, [self.published.object(i) for i in current.object_id], now_ns=stamp_ns,
                                  config=self.config)
        objects = [current.object(row, names) for row, names in enumerate(changes) if names]
        vehicles = [s for vid, s in sorted(self._vehicles.items()) if vehicle_changed(s, self.published.vehicle(vid))]
        removed = sorted(set(self._removed))
        update = MapUpdate(frame=frame, stamp_ns=stamp_ns, kind="delta", cell_id=cell_id, objects=objects,
                           removed=removed, vehicles=vehicles, edge_ms=float(edge_ms))
        return self._published(update)

    def snapshot(self, frame: int, stamp_ns: int, *, edge_ms: float = 0.0, cell_id: int = 0) -> MapUpdate:
        """The full state: every object with every attribute, and every CAV."""
        update = MapUpdate(frame=frame, stamp_ns=stamp_ns, kind="snapshot", cell_id=cell_id,
                           objects=self.map_objects(), removed=[],
                           vehicles=[s for _, s in sorted(self._vehicles.items())], edge_ms=float(edge_ms))
        return self._published(update)

    def _published(self, update: MapUpdate) -> MapUpdate:
        self.published.apply(update)
        self._removed.clear()
        return update


def _batch(columns: DescriptorColumns, *, stamp_ns: int, config: MappingConfig) -> _Batch:
    """The descriptors' arrays, their measurements propagated to the frame stamp."""
    floor = np.diag([config.min_position_std_m**2] * 2 + [config.min_velocity_std_mps**2] * 2)
    covariance = columns.covariance() + floor
    z = np.concatenate([columns.center_m[:, :2], columns.velocity_mps[:, :2]], axis=1)
    age_s = (stamp_ns - columns.stamp_ns) / 1e9
    if np.any(age_s != 0):
        z, covariance = kalman.predict(z, covariance, age_s, accel_std_mps2=config.process_noise_mps2)
    return _Batch(
        vehicle_ids=columns.vehicle_id,
        z=z,
        R=covariance,
        height_m=columns.center_m[:, 2],
        yaw_rad=columns.yaw_rad,
        size_m=columns.size_m,
        existence=columns.existence_probability,
        label=columns.label,
        label_probability=columns.label_probability,
        rf=columns.rf,
        has_shape=columns.has_shape,
    )



ALL_FIELDS = ("center_m", "yaw_rad", "size_m", "label", "existence_probability", "velocity_mps", "kalman_state",
              "kalman_covariance", "state", "last_seen_ns", "viewers", "shape_points", "shape_quality", "shape_stamp_ns")
"""A map object's attributes besides its id, in `MapObject`'s order."""


@dataclass
class _Current:
    """Every map row's attributes as published: arrays (M, ...) or lists (M,); `shape_points` the
    downlink cloud or None, `shape_quality` 0 where there is none."""

    object_id: list
    center_m: np.ndarray
    yaw_rad: list
    size_m: np.ndarray
    label: np.ndarray
    existence: list
    velocity_mps: np.ndarray
    kalman_state: np.ndarray
    kalman_covariance: np.ndarray
    state: np.ndarray
    last_seen_ns: list
    viewers: list
    shape_points: list
    shape_quality: np.ndarray
    shape_stamp_ns: list

    def object(self, row: int, names) -> MapObject:
        """The `MapObject` of `row` with the attributes `names` set (shape tags only with a shape)."""
        quality = int(self.shape_quality[row])
        values = {
            "center_m": self.center_m[row], "yaw_rad": self.yaw_rad[row], "size_m": self.size_m[row],
            "label": LABELS[int(self.label[row])], "existence_probability": self.existence[row],
            "velocity_mps": self.velocity_mps[row], "kalman_state": self.kalman_state[row],
            "kalman_covariance": self.kalman_covariance[row], "state": STATE_NAMES[int(self.state[row])],
            "last_seen_ns": self.last_seen_ns[row], "viewers": list(self.viewers[row]),
            "shape_points": self.shape_points[row], "shape_quality": quality or None,
            "shape_stamp_ns": self.shape_stamp_ns[row] if quality else None,
        }
        return MapObject(object_id=self.object_id[row], **{name: values[name] for name in names})


def _changed_fields(current: _Current, published: list, *, now_ns: int, config: MappingConfig) -> list[tuple]:
    """Per row, the attributes a delta carries (`updates.object_delta`'s rules); all for a new object."""
    count = len(current.object_id)
    known = np.array([obj is not None for obj in published], bool)
    if not known.any():
        return [ALL_FIELDS] * count

    def gather(name, width, default=np.nan):
        values = [getattr(obj, name) if obj is not None else None for obj in published]
        present = np.array([value is not None for value in values], bool)
        out = np.full((count, width) if width else count, default, np.float64)
        if present.any():
            out[present] = np.array([value for value in values if value is not None], np.float64).reshape(out[present].shape)
        return out, present

    pub_center, has_center = gather("center_m", 3)
    pub_state, has_kstate = gather("kalman_state", 4)
    has_seen = np.array([obj is not None and obj.last_seen_ns is not None for obj in published], bool)
    pub_seen = np.array([obj.last_seen_ns if seen else now_ns for obj, seen in zip(published, has_seen)], np.int64)
    _, has_velocity = gather("velocity_mps", 3)
    kinematics = ~(has_center & has_kstate & has_seen & has_velocity)
    cur_state = current.kalman_state.astype(np.float64)
    cur_seen = np.asarray(current.last_seen_ns, np.int64)
    with np.errstate(invalid="ignore"):
        drift_pub = pub_state[:, :2] + ((now_ns - pub_seen) / 1e9)[:, None] * pub_state[:, 2:]
        drift_cur = cur_state[:, :2] + ((now_ns - cur_seen) / 1e9)[:, None] * cur_state[:, 2:]
        position = np.maximum(np.abs(drift_pub - drift_cur).max(axis=1),
                              np.abs(pub_center[:, 2] - current.center_m[:, 2].astype(np.float64)))
        velocity = np.abs(cur_state[:, 2:] - pub_state[:, 2:]).max(axis=1)
        kinematics |= (position > config.delta_position_m) | (velocity > config.delta_velocity_mps) \
            | (cur_seen - pub_seen >= config.delta_seen_s * 1e9)

        changed = {}
        pub_cov, has_cov = gather("kalman_covariance", 16)
        cur_cov = current.kalman_covariance.reshape(count, 16)
        gap = np.linalg.norm((cur_cov - pub_cov.astype(np.float32)).astype(np.float64), axis=1)
        changed["kalman_covariance"] = ~has_cov | (gap / np.maximum(np.linalg.norm(pub_cov, axis=1), 1e-9) > config.delta_covariance_rel)
        pub_yaw, has_yaw = gather("yaw_rad", 0)
        turn = np.abs(np.remainder(np.asarray(current.yaw_rad) - pub_yaw + np.pi, 2 * np.pi) - np.pi)
        changed["yaw_rad"] = ~has_yaw | (turn > config.delta_yaw_rad)
        pub_size, has_size = gather("size_m", 3)
        changed["size_m"] = ~has_size | (np.abs(current.size_m.astype(np.float64) - pub_size).max(axis=1) > config.delta_size_m)
        pub_existence, has_existence = gather("existence_probability", 0)
        changed["existence_probability"] = ~has_existence | (np.abs(np.asarray(current.existence) - pub_existence) > config.delta_probability)
    changed["label"] = np.array([obj is None or obj.label != LABELS[int(label)] for obj, label in zip(published, current.label)], bool)
    changed["state"] = np.array([obj is None or obj.state != STATE_NAMES[int(state)] for obj, state in zip(published, current.state)], bool)
    changed["viewers"] = np.array([obj is None or obj.viewers is None or list(obj.viewers) != list(viewers)
                                   for obj, viewers in zip(published, current.viewers)], bool)
    changed["shape_points"] = np.array([shape is not None and _shape_changed(shape, obj) for obj, shape in zip(published, current.shape_points)], bool)
    out = []
    for row in range(count):
        obj = published[row]
        if obj is None:
            out.append(ALL_FIELDS)
            continue
        names = [name for name in ALL_FIELDS[:12] if name in changed and changed[name][row]]
        if kinematics[row]:
            names += ["center_m", "velocity_mps", "kalman_state", "last_seen_ns"]
        if current.shape_quality[row] and ("shape_points" in names or obj.shape_stamp_ns is None
                                           or current.shape_stamp_ns[row] - obj.shape_stamp_ns >= config.delta_shape_stamp_s * 1e9):
            names += ["shape_quality", "shape_stamp_ns"]
        out.append(tuple(name for name in ALL_FIELDS if name in names))
    return out


def _shape_changed(shape: np.ndarray, published: MapObject | None) -> bool:
    old = None if published is None else published.shape_points
    if old is shape:
        return False
    return old is None or old.shape != shape.shape or not np.array_equal(old, shape)
