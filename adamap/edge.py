"""The edge's work on one frame: decode the reports, batch-decode the shapes it fuses, update the map.

`EdgeRuntime.process_frame` takes the frame's delivered reports and returns the map update to
publish and one `LatencyRecord` per CAV. The edge is emulated as one server that processes
reports in their order of arrival, in micro-batches: a batch holds every report that has arrived
by the time the server is free; its shapes are decoded in one forward pass and matched into the
map together (only the views the map fuses, at most `fuse_views_per_object` per object, are
decoded, and only the points it fuses). Each CAV's edge time is the measured (thread CPU) time of its batch, and its queue
time the wait from its arrival to the batch's start, so that
total = vehicle compute + transmission + edge queue + edge compute.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from adamap import keys
from adamap.config import AdaMapConfig
from adamap.geometry import world_from_lidar
from adamap.mapping.global_map import GlobalMap
from adamap.mapping.local_map import LocalMap
from adamap.mapping.synthetic import descriptor_at
from adamap.mapping.table import STATE_NAMES
from adamap.records import LatencyRecord
from adamap.refusals import Refusals
from adamap.representation.codec import latent_size_bytes
from adamap.representation.scan import lidar_from_boxes, snap_box_clouds
from adamap.schema import (LABELS, ROW_ID_MODULUS, SHAPE_CODECS, DeliveredReport, DescriptorColumns, EgoStates, MapUpdate,
                           SchemaError, VehicleReport, VehicleState, unpack_keep_alives, unpack_row_shapes, unpack_seen)
from adamap.shapes import MAX_AREA_POINTS, ShapeDecoder, ShapeError, decode_raw


VAE_CODECS = np.array([code for code, name in enumerate(SHAPE_CODECS) if name.startswith("vae")])
"""The shape codecs whose clouds the VAE decodes."""


def _world_from_pose(pose) -> np.ndarray:
    """T_l2g (4, 4) of an ego pose [x, y, z, roll, pitch, yaw]."""
    x, y, z, roll, pitch, yaw = (float(v) for v in pose)
    return world_from_lidar(x, y, z, roll=roll, pitch=pitch, yaw=yaw)


@dataclass
class Arrival:
    """One CAV's report of a frame at the edge: arrival in ms after the frame's sensing stamp."""

    delivered: DeliveredReport
    report: VehicleReport | None
    arrival_ms: float
    decode_ms: float = 0.0
    columns: DescriptorColumns | None = None
    """The report's descriptors (the report's own `objects` stays empty at the edge)."""
    area_points: int = 0
    """Points of the report's `area_points` (Where2comm's blind-spot areas; 0 when absent or refused)."""
    keep_alive: np.ndarray | None = None
    """The report's keep-alive rows (`adamap.schema.ROW_DTYPE`, world centres; None when absent or refused)."""
    seen: np.ndarray | None = None
    """The map object ids of the report's `seen` list (None when absent or refused)."""
    row_shapes: tuple | None = None
    """The report's `row_shapes` as `unpack_row_shapes` gives them (None when absent, refused or
    without their rows)."""


@dataclass
class EdgeFrame:
    """What the edge produced for one frame."""

    updates: list[MapUpdate]
    records: list[LatencyRecord]
    edge_ms: float
    decode_ms: float
    match_ms: float
    batches: int
    quality: dict | None = None
    extra: dict = field(default_factory=dict)


class EdgeRuntime:
    """The global map of one cell and the per-frame processing around it."""

    def __init__(self, config: AdaMapConfig, *, decoder: ShapeDecoder, cell_id: int = 0, refusals: Refusals | None = None):
        self.config = config
        self.cell_id = cell_id
        self.decoder = decoder
        self.map = GlobalMap(config.mapping)
        self.refusals = refusals or Refusals("edge")
        self.vehicles: dict[int, VehicleState] = {}
        self.egos = EgoStates()
        """Each vehicle's last ego pose and velocity, for the reports that leave them to dead reckoning."""
        self.frames_done = 0
        self.resumed = False
        """True from a restore (`restore_map`) until the next frame's updates went out with a snapshot."""
        self._ingested_live = 0

    def warm_up(self, *, frames: int = 3, vehicles: int = 8) -> None:
        """Pay what the first frames would otherwise pay for (first calls into the decoder at
        every RF and precision, the matching, fusion and the map's publishing) without touching
        this runtime's state: a scratch runtime sharing the decoder processes a few frames of
        made-up reports and is dropped; the map's shape grids are written once (`ShapeGrids.prefault`);
        and a decoder that has a `warm_up` builds its kernels for every batch size (`ShapeDecoder.warm_up`)."""
        self.map.grids.prefault()
        prepare = getattr(self.decoder, "warm_up", None)
        if prepare is not None:
            prepare(points=self.config.mapping.fuse_points_per_view)
        scratch = EdgeRuntime(self.config, decoder=self.decoder, cell_id=self.cell_id, refusals=Refusals("edge-warm-up"))
        for frame in range(frames):
            stamp_ns = (frame + 1) * 100_000_000
            delivered = [_warm_up_report(vehicle, frame, stamp_ns) for vehicle in range(vehicles)]
            scratch.process_frame(frame=frame, stamp_ns=stamp_ns, delivered=delivered)

    def arrival(self, message: DeliveredReport) -> Arrival | None:
        """Decode a delivered report's inner report (timed: it is edge work); None after refusing it."""
        report, columns = None, None
        start = time.thread_time()
        if not message.lost:
            key = keys.delivered_uplink(self.cell_id, message.vehicle_id)
            decoded = self.refusals.decode(VehicleReport, key, message.report, columns=True)
            if decoded is None:
                return None
            report, columns = decoded
            if report.vehicle_id != message.vehicle_id or report.frame != message.frame:
                self.refusals.refuse(key, "delivered envelope and inner report disagree on vehicle or frame")
                return None
            try:
                pose, velocity = self.egos.resolve(report.vehicle_id, report.stamp_ns, report.ego_pose, report.ego_velocity_mps)
                if report.reckoned:
                    report.ego_pose, report.ego_velocity_mps = np.array(pose), np.array(velocity)
            except SchemaError as error:  # counted; the boxes stand in the world frame all the same
                self.refusals.refuse(key, f"{error}; the report counts without its keep-alive rows")
        area_points = self._area_points(report, key) if report is not None and report.area_points is not None else 0
        keep_alive = self._keep_alive(report, key) if report is not None and report.keep_alive and not report.reckoned else None
        seen = self._seen(report, key) if report is not None and report.seen else None
        row_shapes = self._row_shapes(report, key, rows=len(keep_alive)) if keep_alive is not None and report.row_shapes else None
        compute_ms = report.timings_ms.get("compute_ms", 0.0) if report else 0.0
        return Arrival(message, report, compute_ms + message.delay_ms, (time.thread_time() - start) * 1e3, columns, area_points,
                       keep_alive, seen, row_shapes)

    def _row_shapes(self, report: VehicleReport, key: str, *, rows: int) -> tuple | None:
        """A report's `row_shapes` for its `rows` keep-alive rows; refused (counted, the rows
        kept without shapes) when malformed."""
        try:
            return unpack_row_shapes(report.row_shapes, rows=rows)
        except SchemaError as error:
            self.refusals.refuse(key, str(error))
            return None

    def _seen(self, report: VehicleReport, key: str) -> np.ndarray | None:
        """A report's `seen` ids; refused (counted, the report kept) when malformed."""
        try:
            return unpack_seen(report.seen)
        except SchemaError as error:
            self.refusals.refuse(key, str(error))
            return None

    def _keep_alive(self, report: VehicleReport, key: str) -> np.ndarray | None:
        """A report's keep-alive rows; refused (counted, the report kept) when malformed."""
        try:
            return unpack_keep_alives(report.keep_alive, origin_m=report.ego_pose)
        except SchemaError as error:
            self.refusals.refuse(key, str(error))
            return None

    def _keep_alive_columns(self, rows: np.ndarray, *, stamp_ns: int, shapes: tuple | None = None) -> DescriptorColumns:
        """Descriptors of keep-alive rows: the CAV's centre, yaw, velocity and deviations, and the
        shapes `row_shapes` gives some of them (`unpack_row_shapes`), the rest (height, size,
        label, existence) as the map holds the object; rows of objects the map no longer holds
        are left out."""
        table = self.map.table
        map_rows = table.resolve(rows["object_id"], rows["center_m"], modulus=ROW_ID_MODULUS)
        codec, rf, num_points = (np.zeros(len(rows), np.int64) for _ in range(3))
        blobs = [b""] * len(rows)
        if shapes is not None:
            indices, codecs, rfs, points, payloads = shapes
            codec[indices], rf[indices], num_points[indices] = codecs, rfs, points
            for index, blob in zip(indices.tolist(), payloads):
                blobs[index] = blob
        held = map_rows >= 0
        rows, map_rows, codec, rf, num_points = rows[held], map_rows[held], codec[held], rf[held], num_points[held]
        blobs = [blob for blob, keep in zip(blobs, held.tolist()) if keep]
        count = len(rows)
        attributes = np.zeros((count, 19))
        attributes[:, 0] = rows["yaw_rad"]
        attributes[:, 1:4] = table.size_m[map_rows]
        attributes[:, 4:6] = rows["velocity_mps"]
        attributes[:, 7] = attributes[:, 8] = table.existence[map_rows]
        position_var, velocity_var = rows["position_std_m"] ** 2, rows["velocity_std_mps"] ** 2
        attributes[:, 9], attributes[:, 13] = position_var, position_var  # the diagonal of the covariance's upper triangle
        attributes[:, 16], attributes[:, 18] = velocity_var, velocity_var
        ints = np.zeros(count, np.int64)
        return DescriptorColumns(
            track_id=ints, center_m=np.column_stack([rows["center_m"], table.z_m[map_rows]]),
            attributes=attributes, label=np.argmax(table.label_votes[map_rows], axis=1) if count else ints, codec=codec, rf=rf,
            num_points=num_points, stamp_ns=np.full(count, stamp_ns, np.int64), shapes=blobs, vehicle_id=np.full(count, -1, np.int64),
        )

    def _area_points(self, report: VehicleReport, key: str) -> int:
        """Decode a report's area points (Where2comm's blind-spot areas) and count them; the
        object map does not take them. Refused (counted, the report kept) when malformed."""
        try:
            return len(decode_raw(report.area_points, center=np.zeros(3), codec="zstd-float32", max_points=MAX_AREA_POINTS))
        except ShapeError as error:
            self.refusals.refuse(key, f"area points: {error}")
            return 0

    def arrivals(self, delivered: list) -> list[Arrival]:
        """Arrivals of delivered reports (or arrivals already made), in emulated arrival order."""
        out = [item if isinstance(item, Arrival) else self.arrival(item) for item in delivered]
        return sorted((a for a in out if a is not None), key=lambda a: (a.arrival_ms, a.delivered.vehicle_id))

    def process_frame(self, *, frame: int, stamp_ns: int, delivered: list) -> EdgeFrame:
        """Process one frame's reports (emulated arrival order) and build its map update."""
        arrivals = self.arrivals(delivered)
        received = [a for a in arrivals if a.report is not None]
        records: list[LatencyRecord] = []
        edge_free_ms, batches, decode_total, match_total = 0.0, 0, 0.0, 0.0
        fuse_total, report_decode_total, descriptors, decoded = 0.0, 0.0, 0, 0
        i = 0
        while i < len(received):
            start_ms = max(edge_free_ms, received[i].arrival_ms)
            j = i
            while j < len(received) and received[j].arrival_ms <= start_ms:
                j += 1
            batch = received[i:j]
            decode_ms, match_ms, stats = self._ingest(batch, stamp_ns=stamp_ns)
            fuse_total += stats.fuse_ms
            descriptors += stats.descriptors
            decoded += stats.clouds_fused
            report_decode_ms = sum(a.decode_ms for a in batch)  # the reports' own decoding is edge work too
            report_decode_total += report_decode_ms
            decode_ms += report_decode_ms
            batch_ms = decode_ms + match_ms
            decode_total += decode_ms
            match_total += match_ms
            for arrival in batch:
                records.append(self._record(arrival, queue_ms=start_ms - arrival.arrival_ms, edge_ms=batch_ms))
            edge_free_ms = start_ms + batch_ms
            batches += 1
            i = j
        records.extend(self._record(a, queue_ms=0.0, edge_ms=0.0) for a in arrivals if a.report is None)
        start = time.thread_time()
        if batches == 0:
            self.map.ingest(frame=frame, stamp_ns=stamp_ns, observations=[])  # age the map all the same
        self.map.set_vehicles(list(self.vehicles.values()))
        updates = self._updates(frame=frame, stamp_ns=stamp_ns, edge_ms=decode_total + match_total)
        publish_ms = (time.thread_time() - start) * 1e3
        self.frames_done += 1
        return EdgeFrame(updates, records, decode_total + match_total + publish_ms, decode_total, match_total, batches,
                         extra={"publish_ms": publish_ms, "fuse_ms": fuse_total, "report_decode_ms": report_decode_total, "descriptors": descriptors,
                                "shapes_decoded": decoded})

    def _ingest(self, batch: list[Arrival], *, stamp_ns: int):
        """Match a batch's descriptors into the map, decoding only the shapes it fuses (batched);
        (decode ms, match + fuse ms, the map's stats). A batch is one matching step, so the order
        of its reports means nothing: they go in by vehicle id, which keeps the new objects' ids
        the same when measured compute times reorder reports that arrive together."""
        batch = sorted(batch, key=lambda arrival: arrival.report.vehicle_id)
        parts, vehicle_ids, seen_ids, seen_by = [], [], [], []
        for arrival in batch:
            parts.append(arrival.columns)
            if arrival.keep_alive is not None and len(arrival.keep_alive):
                parts.append(self._keep_alive_columns(arrival.keep_alive, stamp_ns=arrival.report.stamp_ns, shapes=arrival.row_shapes))
            if arrival.seen is not None and len(arrival.seen):
                seen_ids.append(arrival.seen)
                seen_by.append(np.full(len(arrival.seen), arrival.report.vehicle_id))
            vehicle_ids.extend([arrival.report.vehicle_id] * (len(parts) - len(vehicle_ids)))
        columns = DescriptorColumns.concat(parts, vehicle_ids)

        poses = {arrival.report.vehicle_id: arrival.report.ego_pose for arrival in batch if arrival.report.ego_pose is not None}

        def decode_shapes(indices, points_per_view, offset):
            clouds = self.decoder.decode(columns, indices, points=points_per_view, offset=offset)
            return self._on_rays(clouds, columns, indices, poses) if self.config.representation.snap_to_rays else clouds

        start = time.thread_time()
        if seen_ids:
            self.map.mark_seen(np.concatenate(seen_ids), np.concatenate(seen_by), stamp_ns=stamp_ns)
        seen_ms = (time.thread_time() - start) * 1e3
        stats = self.map.ingest_columns(frame=batch[0].report.frame, stamp_ns=stamp_ns, columns=columns,
                                        decode_shapes=decode_shapes)
        return stats.decode_ms, stats.match_ms + stats.fuse_ms + seen_ms, stats

    def _on_rays(self, clouds: list, columns: DescriptorColumns, indices, poses: dict) -> list:
        """The VAE-decoded `clouds` of rows `indices` moved onto the rays of the LiDAR that saw
        them (`representation/scan.py`), from their reports' ego poses (the LiDAR in the world)."""
        rows = np.arange(len(columns)) if indices is None else np.asarray(indices, np.int64)
        vehicles = columns.vehicle_id[rows]
        eligible = (np.isin(columns.codec[rows], VAE_CODECS) & np.isin(vehicles, list(poses))
                    & (columns.size_m[rows] > 0).all(axis=1))
        by_count: dict[int, list[int]] = {}
        for k in np.flatnonzero(eligible).tolist():
            if clouds[k] is not None:
                by_count.setdefault(len(clouds[k]), []).append(k)
        out = list(clouds)
        sensors = {vehicle: _world_from_pose(pose) for vehicle, pose in poses.items()}
        for members in by_count.values():
            at = rows[members]
            transforms = lidar_from_boxes(np.stack([sensors[int(v)] for v in columns.vehicle_id[at]]), centers=columns.center_m[at],
                                          yaws=columns.yaw_rad[at])
            snapped = snap_box_clouds(np.stack([clouds[k] for k in members]), sizes=columns.size_m[at], lidar_from_box=transforms,
                                      lidar=self.config.lidar)
            for k, cloud in zip(members, snapped):
                out[k] = cloud
        return out

    def _record(self, arrival: Arrival, *, queue_ms: float, edge_ms: float) -> LatencyRecord:
        message, report = arrival.delivered, arrival.report
        vehicle_ms = report.timings_ms.get("compute_ms", 0.0) if report else 0.0
        columns = arrival.columns if arrival.columns is not None else DescriptorColumns.empty()
        rf_counts: dict[str, int] = {}
        _, row_codecs, row_rfs, _, row_blobs = arrival.row_shapes if arrival.row_shapes is not None else ((), (), (), (), ())
        codecs, rfs = [*columns.codec.tolist(), *list(row_codecs)], [*columns.rf.tolist(), *list(row_rfs)]
        for rf, codec in zip(rfs, codecs):
            name = SHAPE_CODECS[codec]
            key = str(rf) if name.startswith("vae") else name
            rf_counts[key] = rf_counts.get(key, 0) + 1
        timings = report.timings_ms if report else {}
        detected = int(timings["objects_detected"]) if "objects_detected" in timings else None  # else on board (diagnostics)
        self.vehicles[message.vehicle_id] = VehicleState(
            vehicle_id=message.vehicle_id,
            pose=np.asarray(report.ego_pose if report and not report.reckoned else self._last_pose(message.vehicle_id), dtype=np.float32),
            frame=message.frame, transmission_ms=float(message.delay_ms), edge_ms=float(queue_ms + edge_ms),
            size_bytes=message.size_bytes, rate_bps=float(message.rate_bps),
        )
        return LatencyRecord(
            frame=message.frame, vehicle_id=message.vehicle_id, policy=report.policy if report else "",
            vehicle_ms=vehicle_ms, size_bytes=message.size_bytes, transmission_ms=message.delay_ms,
            edge_queue_ms=queue_ms, edge_ms=edge_ms,
            total_ms=vehicle_ms + message.delay_ms + queue_ms + edge_ms, lost=message.lost,
            objects_detected=detected, objects_sent=len(columns) + sum(len(part) for part in (arrival.keep_alive, arrival.seen) if part is not None),
            objects_with_latent=sum(1 for codec in codecs if codec != 0), rf_counts=rf_counts, area_points=arrival.area_points,
            shape_bytes=sum(map(len, columns.shapes)) + sum(map(len, row_blobs)) + (len(report.area_points or b"") if report else 0),
            vehicle_parts_ms={k: v for k, v in report.timings_ms.items() if k.endswith("_ms")} if report else {},
            transmission_parts_ms=dict(message.delay_parts_ms),
            compute_clock=report.compute_clock if report else "thread_cpu",
            used_tracking=bool(timings["used_tracking"]) if "used_tracking" in timings else None,
        )

    def _last_pose(self, vehicle_id: int) -> np.ndarray:
        state = self.vehicles.get(vehicle_id)
        return state.pose if state is not None else np.zeros(6)

    def _updates(self, *, frame: int, stamp_ns: int, edge_ms: float) -> list[MapUpdate]:
        every = self.config.mapping.snapshot_every_frames
        delta = self.map.delta(frame, stamp_ns, edge_ms=edge_ms, cell_id=self.cell_id)
        if every > 0 and frame % every == 0:
            return [delta, self.snapshot(frame=frame, stamp_ns=stamp_ns)]
        return [delta]

    def snapshot(self, *, frame: int, stamp_ns: int) -> MapUpdate:
        """The full state of the map, for late joiners."""
        return self.map.snapshot(frame, stamp_ns, cell_id=self.cell_id)

    # -- real time ------------------------------------------------------------------------------

    def ingest_live(self, delivered: list, *, stamp_ns: int, received_wall_ns: dict[int, int]) -> list[LatencyRecord]:
        """Real time: process the reports in hand now as one batch; latencies measured on the wall clock.

        `received_wall_ns` maps each vehicle id to when its report reached the edge. A record's
        total is the wall time from the sensing stamp to the end of its batch; its parts are the
        vehicle's measured compute, the emulated (and held) transmission, the measured wait at
        the edge and the batch's measured processing.
        """
        start_ns = time.time_ns()
        arrivals = self.arrivals(delivered)
        received = [a for a in arrivals if a.report is not None]
        if received:
            self._ingest(received, stamp_ns=stamp_ns)
        end_ns = time.time_ns()
        records = []
        for arrival in arrivals:
            vehicle_id = arrival.delivered.vehicle_id
            queue_ms = max(0.0, (start_ns - received_wall_ns.get(vehicle_id, start_ns)) / 1e6)
            record = self._record(arrival, queue_ms=queue_ms, edge_ms=(end_ns - start_ns) / 1e6 if arrival.report else 0.0)
            if arrival.report is not None:
                record.total_ms = (end_ns - stamp_ns) / 1e6
            record.latency_clock = "wall"
            records.append(record)
        self._ingested_live += len(received)
        return records

    def finish_frame(self, *, frame: int, stamp_ns: int) -> list[MapUpdate]:
        """Real time: close a frame whose reports were ingested live; its map updates."""
        if not self._ingested_live:
            self.map.ingest(frame=frame, stamp_ns=stamp_ns, observations=[])
        self._ingested_live = 0
        self.map.set_vehicles(list(self.vehicles.values()))
        self.frames_done += 1
        return self._updates(frame=frame, stamp_ns=stamp_ns, edge_ms=0.0)


# -- restart --------------------------------------------------------------------------------------


def published_state(updates: list[MapUpdate]) -> LocalMap:
    """The map as every subscriber holds it after `updates` (a run's map-update log, in order)."""
    state = LocalMap()
    for update in updates:
        state.apply(update)
    return state


def restore_map(global_map: GlobalMap, state: LocalMap) -> int:
    """Seed an empty `global_map` with the objects and CAVs of a published state; the object count.

    Used by an edge that restarts: each object's trajectory (Kalman state and covariance at its
    last sighting), box, label, existence and lifecycle come back under its old id, new objects get
    ids above every old one, and the map's mirror of what it published is the restored state, so
    deltas stay consistent with the vehicles' local maps. Fused shapes are not restored; they are
    rebuilt from the next reports (the downlink cloud holds too few points to fuse from).
    """
    objects = [obj for obj in state.objects() if obj.kalman_state is not None and obj.center_m is not None]
    table = global_map.table
    rows = table.append(len(objects))
    for row, obj in zip(rows, objects):
        table.object_id[row] = obj.object_id
        table.x[row] = obj.kalman_state
        table.P[row] = obj.kalman_covariance if obj.kalman_covariance is not None else np.eye(4)
        seen_ns = int(obj.last_seen_ns or state.stamp_ns)
        table.updated_ns[row] = table.first_seen_ns[row] = table.last_seen_ns[row] = seen_ns
        table.z_m[row] = float(obj.center_m[2])
        table.yaw_rad[row] = float(obj.yaw_rad or 0.0)
        table.size_m[row] = obj.size_m if obj.size_m is not None else 0.0
        table.existence[row] = float(obj.existence_probability or 0.0)
        table.label_votes[row, LABELS.index(obj.label or "unknown")] = 1.0
        table.state[row] = STATE_NAMES.index(obj.state or "tentative")
        table.hits[row] = global_map.config.confirm_hits if obj.state != "tentative" else 1
        table.slot[row] = global_map.grids.allocate()
        table.viewers[row] = list(obj.viewers or [])
    known = [obj.object_id for obj in state.objects()]
    global_map._next_object_id = max(known, default=-1) + 1
    global_map.set_vehicles(state.vehicles())
    global_map.published = state
    return len(objects)


def _warm_up_report(vehicle_id: int, frame: int, stamp_ns: int) -> DeliveredReport:
    """A made-up delivered report for `EdgeRuntime.warm_up`: `vehicle_id` sees ten sedans in a
    row, moving at 10 m/s along x, their shapes at every RF and precision (zero latents)."""
    levels = [(rf, precision) for rf in (4, 8, 16, 32, 64) for precision in ("float16", "int8")]
    objects = [
        replace(
            descriptor_at(10.0 * k + 1.0 * frame + 0.1 * vehicle_id, 5.0, vx=10.0, stamp_ns=stamp_ns, track_id=k),
            shape_codec=f"vae-{precision}", rf=rf, shape=bytes(latent_size_bytes(rf, precision)),
        )
        for k, (rf, precision) in enumerate(levels)
    ]
    report = VehicleReport(
        vehicle_id=vehicle_id, frame=frame, stamp_ns=stamp_ns, ego_pose=np.array([0.0, 20.0 * vehicle_id, 1.8, 0.0, 0.0, 0.0]),
        ego_velocity_mps=np.zeros(3), timings_ms={"compute_ms": 10.0}, compute_clock="thread_cpu", policy="adamap",
        objects=objects,
    ).encode()
    return DeliveredReport(vehicle_id=vehicle_id, frame=frame, size_bytes=len(report), delay_ms=10.0, delay_parts_ms={},
                           sinr_db=10.0, rate_bps=1e6, lost=False, report=report)
