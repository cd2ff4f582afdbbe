"""`MapLogger`: decoded adamap messages in, Rerun logging calls out.

Entities (world frame, metres):

    world/town/roads                 LineStrips3D, static: road centre lines, radius = kerb distance
    world/town/buildings             Boxes3D, static: buildings and walls
    world/town/furniture             Boxes3D, static: poles and trees
    world/base_stations              Points3D + world/base_stations/masts LineStrips3D, static
    world/objects/{object_id}        Boxes3D: label, id and existence probability; colour by the RF
                                     of the last descriptor that matched it (grey: not sent in the
                                     newest frame), or by map state when no reports are logged
    world/objects/{id}/cloud         Transform3D (centre, yaw, size / 2) + Points3D in the box frame
    world/objects/{id}/trajectory    LineStrips3D of the recent centres
    world/cavs/{vehicle_id}          Boxes3D of the CAV; .../range LineStrips3D of its LiDAR range;
                                     .../reported Boxes3D of its last report's objects, by RF
    metrics/latency_ms/{vehicle_id}  Scalars; also transmission_ms, edge_ms, bytes, rate_kbps,
                                     vehicle_ms (with reports or records); metrics/edge/* per frame

Timelines: `frame` (sequence) and `sensing_time` (timestamp from the messages' stamp_ns).
"""

from __future__ import annotations

import collections

import numpy as np
import rerun as rr

from adamap.records import LatencyRecord
from adamap.schema import MapObject, MapUpdate, VehicleReport, VehicleState
from adamap.viewer import style as styles
from adamap.viewer.state import Changes, MapState
from adamap.viewer.town import StaticLayout

EDGE_FIELDS = ("edge_ms", "decode_ms", "match_ms", "bytes", "reports", "lost")
"""Numbers of an edge frame record logged under metrics/edge/."""


def _yaw(radians: float) -> rr.RotationAxisAngle:
    return rr.RotationAxisAngle(axis=[0.0, 0.0, 1.0], radians=float(radians))


class MapLogger:
    """Logs map updates, vehicle reports, edge records and latency records to one recording.

    `metrics_from_updates`: log per-CAV series from the updates' vehicle states (live); a replay
    with latency records turns it off and logs the records instead.
    """

    def __init__(self, rec: rr.RecordingStream, *, style: styles.ViewerStyle | None = None,
                 metrics_from_updates: bool = True):
        self.rec = rec
        self.style = style or styles.ViewerStyle()
        self.state = MapState(trail_length=self.style.trail_length)
        self.metrics_from_updates = metrics_from_updates
        self.matched: dict[int, tuple[int, str, int]] = {}
        """object_id -> (rf, shape_codec, frame) of the last descriptor that matched it."""
        self.newest_report_frame = -1
        self._stamps: collections.OrderedDict[int, int] = collections.OrderedDict()
        self._compute_ms: collections.OrderedDict[tuple[int, int], float] = collections.OrderedDict()
        self._metric_frame: dict[int, int] = {}
        self.logged_updates = 0

    # --- time ----------------------------------------------------------------------------------
    def _remember_stamp(self, frame: int, stamp_ns: int) -> None:
        self._stamps[frame] = stamp_ns
        while len(self._stamps) > 4096:
            self._stamps.popitem(last=False)

    def at(self, frame: int, stamp_ns: int | None = None) -> None:
        """Set both timelines; `sensing_time` from `stamp_ns` or the frame's known stamp."""
        self.rec.set_time("frame", sequence=int(frame))
        stamp_ns = self._stamps.get(frame) if stamp_ns is None else stamp_ns
        if stamp_ns is None:
            self.rec.disable_timeline("sensing_time")
        else:
            self.rec.set_time("sensing_time", timestamp=np.datetime64(int(stamp_ns), "ns"))

    # --- static scene --------------------------------------------------------------------------
    def log_layout(self, layout: StaticLayout) -> None:
        """The town's roads and static boxes, once (static)."""
        if layout.road_strips:
            self.rec.log("world/town/roads", rr.LineStrips3D(
                layout.road_strips, radii=layout.road_half_widths_m, colors=styles.ROAD_COLOR), static=True)
        for name, pick, color in (("buildings", layout.box_is_building, styles.BUILDING_COLOR),
                                  ("furniture", ~layout.box_is_building, styles.FURNITURE_COLOR)):
            if pick.any():
                self.rec.log(f"world/town/{name}", rr.Boxes3D(
                    centers=layout.box_centers_m[pick], half_sizes=layout.box_half_sizes_m[pick],
                    colors=color, fill_mode="solid"), static=True)

    def log_base_stations(self, positions_xy) -> None:
        """The base stations (static): a point on top of a mast at `style.bs_height_m`."""
        xy = np.asarray(positions_xy, dtype=np.float64).reshape(-1, 2)
        tops = np.column_stack([xy, np.full(len(xy), self.style.bs_height_m)])
        self.rec.log("world/base_stations", rr.Points3D(
            tops, radii=1.0, colors=styles.BASE_STATION_COLOR, labels=[f"BS {i}" for i in range(len(xy))]),
            static=True)
        masts = [np.array([[x, y, 0.0], [x, y, self.style.bs_height_m]]) for x, y in xy]
        self.rec.log("world/base_stations/masts", rr.LineStrips3D(masts, radii=0.3, colors=styles.BASE_STATION_COLOR),
                     static=True)

    # --- map updates ---------------------------------------------------------------------------
    def log_update(self, update: MapUpdate) -> Changes:
        """Apply one update to the viewer's map and log what changed."""
        return self.log_updates([update])

    def log_updates(self, updates: list[MapUpdate]) -> Changes:
        """Apply several updates in order and log their net change once, at the newest frame."""
        if not updates:
            return Changes()
        total = Changes()
        for update in updates:
            self._remember_stamp(update.frame, update.stamp_ns)
            changes = self.state.apply(update)
            if self.metrics_from_updates:
                self._log_vehicle_metrics(update)
            total.merge(changes)
        self.at(total.frame, total.stamp_ns)
        for object_id in sorted(total.removed):
            self.rec.log(f"world/objects/{object_id}", rr.Clear(recursive=True))
            self.matched.pop(object_id, None)
        for object_id in sorted(total.changed):
            self._log_object(self.state.objects[object_id], shape=object_id in total.shape_changed)
        for vehicle_id in sorted(total.vehicles_gone):
            self.rec.log(f"world/cavs/{vehicle_id}", rr.Clear(recursive=True))
        for vehicle_id in sorted(total.vehicles):
            self._log_cav(self.state.vehicles[vehicle_id])
        self.logged_updates += len(updates)
        return total

    def _object_color(self, obj: MapObject) -> tuple[int, int, int]:
        if self.newest_report_frame < 0:
            return styles.STATE_COLORS.get(obj.state or "confirmed", styles.NOT_SELECTED)
        match = self.matched.get(obj.object_id)
        if match is None or match[2] < self.newest_report_frame:
            return styles.NOT_SELECTED
        return styles.rf_color(match[0], match[1])

    def _log_object(self, obj: MapObject, *, shape: bool) -> None:
        if obj.center_m is None or obj.size_m is None:
            return
        path = f"world/objects/{obj.object_id}"
        yaw = obj.yaw_rad or 0.0
        label = f"{obj.label or 'unknown'} #{obj.object_id} p={obj.existence_probability or 0.0:.2f}"
        self.rec.log(path, rr.Boxes3D(
            centers=[obj.center_m], half_sizes=[np.asarray(obj.size_m) / 2.0], rotation_axis_angles=[_yaw(yaw)],
            labels=[label], colors=[self._object_color(obj)]))
        if obj.shape_points is not None and len(obj.shape_points):
            self.rec.log(f"{path}/cloud", rr.Transform3D(
                translation=obj.center_m, rotation_axis_angle=_yaw(yaw), scale=np.asarray(obj.size_m) / 2.0))
            if shape:
                self.rec.log(f"{path}/cloud", rr.Points3D(
                    np.asarray(obj.shape_points, dtype=np.float32), radii=self.style.point_radius_m))
        trail = self.state.trail(obj.object_id)
        if len(trail) >= 2:
            self.rec.log(f"{path}/trajectory", rr.LineStrips3D([trail], radii=0.08, colors=styles.TRAIL_COLOR))

    def _log_cav(self, vehicle: VehicleState) -> None:
        path = f"world/cavs/{vehicle.vehicle_id}"
        pose = np.asarray(vehicle.pose, dtype=np.float64)
        size = np.asarray(self.style.cav_size_m)
        roof_m = pose[2] - self.style.lidar_mount_m
        self.rec.log(path, rr.Boxes3D(
            centers=[[pose[0], pose[1], roof_m - size[2] / 2]], half_sizes=[size / 2], rotation_axis_angles=[_yaw(pose[5])],
            labels=[f"CAV {vehicle.vehicle_id}"], colors=[styles.CAV_COLOR], fill_mode="solid"))
        circle = styles.circle_xy(pose[:2], self.style.lidar_range_m, segments=self.style.range_segments,
                                  z_m=roof_m - size[2])
        self.rec.log(f"{path}/range", rr.LineStrips3D([circle], radii=0.15, colors=[styles.RANGE_COLOR]))

    def _log_vehicle_metrics(self, update: MapUpdate) -> None:
        for vehicle in update.vehicles:
            if self._metric_frame.get(vehicle.vehicle_id, -1) >= vehicle.frame:
                continue
            self._metric_frame[vehicle.vehicle_id] = vehicle.frame
            self.at(vehicle.frame)
            compute_ms = self._compute_ms.get((vehicle.vehicle_id, vehicle.frame))
            latency_ms = vehicle.transmission_ms + vehicle.edge_ms + (compute_ms or 0.0)
            self._log_series(vehicle.vehicle_id, latency_ms=latency_ms, transmission_ms=vehicle.transmission_ms,
                             edge_ms=vehicle.edge_ms, bytes=vehicle.size_bytes, rate_kbps=vehicle.rate_bps / 1e3)

    def _log_series(self, vehicle_id: int, **values: float | None) -> None:
        for name, value in values.items():
            if value is not None:
                self.rec.log(f"metrics/{name}/{vehicle_id}", rr.Scalars(float(value)))

    # --- vehicle reports -----------------------------------------------------------------------
    def log_report(self, report: VehicleReport) -> list[int]:
        """A CAV's report: its objects as boxes coloured by RF; the map objects they matched, recoloured.

        Returns the ids of the map objects its descriptors matched.
        """
        self._remember_stamp(report.frame, report.stamp_ns)
        compute_ms = report.timings_ms.get("compute_ms")
        if compute_ms is not None:
            self._compute_ms[(report.vehicle_id, report.frame)] = compute_ms
            while len(self._compute_ms) > 65536:
                self._compute_ms.popitem(last=False)
        self.newest_report_frame = max(self.newest_report_frame, report.frame)
        self.at(report.frame, report.stamp_ns)
        colors = [styles.rf_color(d.rf, d.shape_codec) for d in report.objects]
        self.rec.log(f"world/cavs/{report.vehicle_id}/reported", rr.Boxes3D(
            centers=[d.center_m for d in report.objects], half_sizes=[np.asarray(d.size_m) / 2 for d in report.objects],
            rotation_axis_angles=[_yaw(d.yaw_rad) for d in report.objects], colors=colors,
            labels=[f"RF {d.rf}" if d.shape_codec != "none" else "no shape" for d in report.objects]))
        if compute_ms is not None:
            self._log_series(report.vehicle_id, vehicle_ms=compute_ms)
        matched = self._match(report)
        for object_id in matched:
            self._log_object(self.state.objects[object_id], shape=False)
        return matched

    def _match(self, report: VehicleReport) -> list[int]:
        """Each descriptor's nearest map object within `match_radius_m` takes its RF."""
        ids = [oid for oid, obj in self.state.objects.items() if obj.center_m is not None]
        if not ids or not report.objects:
            return []
        centers = np.array([self.state.objects[oid].center_m[:2] for oid in ids])
        matched = []
        for descriptor in report.objects:
            distance = np.hypot(*(centers - np.asarray(descriptor.center_m)[:2]).T)
            best = int(np.argmin(distance))
            if distance[best] <= self.style.match_radius_m:
                self.matched[ids[best]] = (descriptor.rf, descriptor.shape_codec, report.frame)
                matched.append(ids[best])
        return sorted(set(matched))

    # --- records -------------------------------------------------------------------------------
    def log_edge_record(self, row: dict) -> None:
        """One frame record of the edge ({frame, reports, lost, total_ms: [...], bytes, edge_ms, ...})."""
        self.at(int(row["frame"]))
        totals = [float(t) for t in row.get("total_ms", [])]
        if totals:
            self.rec.log("metrics/edge/total_ms_max", rr.Scalars(max(totals)))
            self.rec.log("metrics/edge/total_ms_mean", rr.Scalars(float(np.mean(totals))))
        for name in EDGE_FIELDS:
            if isinstance(row.get(name), (int, float)):
                self.rec.log(f"metrics/edge/{name}", rr.Scalars(float(row[name])))

    def log_latency_record(self, record: LatencyRecord) -> None:
        """One CAV's latency record of a finished run (records.jsonl)."""
        self.at(record.frame)
        self._log_series(record.vehicle_id, latency_ms=None if record.lost else record.total_ms,
                         vehicle_ms=record.vehicle_ms, transmission_ms=None if record.lost else record.transmission_ms,
                         edge_ms=None if record.lost else record.edge_ms, bytes=record.size_bytes)
