"""The edge's work on one frame: decode the reports, batch-decode their shapes, update the map.

`EdgeRuntime.process_frame` takes the frame's delivered reports and returns the map update to
publish and one `LatencyRecord` per CAV. The edge is emulated as one server that processes
reports in their order of arrival, in micro-batches: a batch holds every report that has arrived
by the time the server is free; its shapes are decoded in one forward pass and matched into the
map together. Each CAV's edge time is the measured (thread CPU) time of its batch, and its queue
time the wait from its arrival to the batch's start, so that
total = vehicle compute + transmission + edge queue + edge compute.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from adamap.config import AdaMapConfig
from adamap.mapping.global_map import GlobalMap, Observation
from adamap.records import LatencyRecord
from adamap.refusals import Refusals
from adamap.schema import DeliveredReport, MapUpdate, VehicleReport, VehicleState
from adamap.shapes import ShapeDecoder


@dataclass
class Arrival:
    """One CAV's report of a frame at the edge: arrival in ms after the frame's sensing stamp."""

    delivered: DeliveredReport
    report: VehicleReport | None
    arrival_ms: float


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
        self.frames_done = 0

    def arrivals(self, delivered: list[DeliveredReport]) -> list[Arrival]:
        """Decode each delivered report's inner report; refused ones are dropped."""
        out = []
        for message in delivered:
            report = None
            if not message.lost:
                report = self.refusals.decode(VehicleReport, f"cell/{self.cell_id}/uplink/{message.vehicle_id}", message.report)
                if report is None:
                    continue
                if report.vehicle_id != message.vehicle_id or report.frame != message.frame:
                    self.refusals.refuse(f"cell/{self.cell_id}/uplink/{message.vehicle_id}",
                                         "delivered envelope and inner report disagree on vehicle or frame")
                    continue
            compute_ms = report.timings_ms.get("compute_ms", 0.0) if report else 0.0
            out.append(Arrival(message, report, compute_ms + message.delay_ms))
        return sorted(out, key=lambda a: (a.arrival_ms, a.delivered.vehicle_id))

    def process_frame(self, *, frame: int, stamp_ns: int, delivered: list[DeliveredReport]) -> EdgeFrame:
        """Process one frame's reports (emulated arrival order) and build its map update."""
        arrivals = self.arrivals(delivered)
        received = [a for a in arrivals if a.report is not None]
        records: list[LatencyRecord] = []
        edge_free_ms, batches, decode_total, match_total = 0.0, 0, 0.0, 0.0
        i = 0
        while i < len(received):
            start_ms = max(edge_free_ms, received[i].arrival_ms)
            j = i
            while j < len(received) and received[j].arrival_ms <= start_ms:
                j += 1
            batch = received[i:j]
            decode_ms, match_ms = self._ingest(batch, stamp_ns=stamp_ns)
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
        self.map.advance(stamp_ns=stamp_ns)
        updates = self._updates(frame=frame, stamp_ns=stamp_ns)
        publish_ms = (time.thread_time() - start) * 1e3
        self.frames_done += 1
        return EdgeFrame(updates, records, decode_total + match_total + publish_ms, decode_total, match_total, batches,
                         extra={"publish_ms": publish_ms})

    def _ingest(self, batch: list[Arrival], *, stamp_ns: int) -> tuple[float, float]:
        start = time.thread_time()
        descriptors = [(a.report, obj) for a in batch for obj in a.report.objects]
        clouds = self.decoder.decode([obj for _, obj in descriptors])
        decoded = time.thread_time()
        observations = [
            Observation(vehicle_id=report.vehicle_id, descriptor=obj, cloud_box=cloud,
                        vehicle_position_m=np.asarray(report.ego_pose[:3]))
            for (report, obj), cloud in zip(descriptors, clouds)
        ]
        self.map.ingest(frame=batch[0].report.frame, stamp_ns=stamp_ns, observations=observations)
        matched = time.thread_time()
        return (decoded - start) * 1e3, (matched - decoded) * 1e3

    def _record(self, arrival: Arrival, *, queue_ms: float, edge_ms: float) -> LatencyRecord:
        message, report = arrival.delivered, arrival.report
        vehicle_ms = report.timings_ms.get("compute_ms", 0.0) if report else 0.0
        objects = report.objects if report else []
        rf_counts: dict[str, int] = {}
        for obj in objects:
            key = str(obj.rf) if obj.shape_codec.startswith("vae") else obj.shape_codec
            rf_counts[key] = rf_counts.get(key, 0) + 1
        detected = int(report.timings_ms.get("objects_detected", len(objects))) if report else 0
        self.vehicles[message.vehicle_id] = VehicleState(
            vehicle_id=message.vehicle_id,
            pose=np.asarray(report.ego_pose if report else self._last_pose(message.vehicle_id), dtype=np.float64),
            frame=message.frame, transmission_ms=float(message.delay_ms), edge_ms=float(queue_ms + edge_ms),
            size_bytes=message.size_bytes, rate_bps=float(message.rate_bps),
        )
        return LatencyRecord(
            frame=message.frame, vehicle_id=message.vehicle_id, policy=report.policy if report else "",
            vehicle_ms=vehicle_ms, size_bytes=message.size_bytes, transmission_ms=message.delay_ms,
            edge_queue_ms=queue_ms, edge_ms=edge_ms,
            total_ms=vehicle_ms + message.delay_ms + queue_ms + edge_ms, lost=message.lost,
            objects_detected=detected, objects_sent=len(objects),
            objects_with_latent=sum(1 for o in objects if o.shape_codec != "none"), rf_counts=rf_counts,
            vehicle_parts_ms={k: v for k, v in report.timings_ms.items() if k.endswith("_ms")} if report else {},
            transmission_parts_ms=dict(message.delay_parts_ms),
            compute_clock=report.compute_clock if report else "thread_cpu",
            used_tracking=bool(report.timings_ms.get("used_tracking", 0.0)) if report else False,
        )

    def _last_pose(self, vehicle_id: int) -> np.ndarray:
        state = self.vehicles.get(vehicle_id)
        return state.pose if state is not None else np.zeros(6)

    def _updates(self, *, frame: int, stamp_ns: int) -> list[MapUpdate]:
        vehicles = sorted(self.vehicles.values(), key=lambda v: v.vehicle_id)
        every = self.config.mapping.snapshot_every_frames
        delta = self.map.delta(frame=frame, stamp_ns=stamp_ns, cell_id=self.cell_id, vehicles=vehicles)
        if every > 0 and frame % every == 0:
            return [delta, self.snapshot(frame=frame, stamp_ns=stamp_ns)]
        return [delta]

    def snapshot(self, *, frame: int, stamp_ns: int) -> MapUpdate:
        """The full state of the map, for late joiners."""
        vehicles = sorted(self.vehicles.values(), key=lambda v: v.vehicle_id)
        return self.map.snapshot(frame=frame, stamp_ns=stamp_ns, cell_id=self.cell_id, vehicles=vehicles)
