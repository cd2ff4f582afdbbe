"""One CAV's work on one frame: localize, transform, decide, encode, and build its report.

`VehicleRuntime.step` is the pure core of the vehicle agent: the same function runs in-process in
tests and behind Zenoh in the agent. Each stage's compute is measured as thread CPU time on one
thread; the localization counts only what the hybrid rule counts (the tracker's time on frames
that use it, the detector's otherwise), and sensing (the LiDAR ray casting) is not the vehicle's
compute.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from adamap.channel.model import ChannelModel
from adamap.config import AdaMapConfig
from adamap.geometry import wrap_angle
from adamap.mapping.local_map import LocalMap
from adamap.mapping.reuse import view_novelty
from adamap.perception.hybrid import HybridLocalizer, LocalizationResult
from adamap.policies import Decision, DecisionContext, make_policy
from adamap.control.rate import RatePredictor
from adamap.control.visibility import ObjectBoxes
from adamap.representation.frames import to_box_frame, to_metric_box_frame
from adamap.schema import (KEEP_ALIVE_BYTES, KEEP_ALIVE_REACH_M, LABELS, ObjectDescriptor, VehicleReport, pack_keep_alives,
                           pack_row_shapes, pack_seen, reckon_ego)
from adamap.shapes import ShapeEncoder, ShapeRequest, encode_raw
from adamap.world.source import SensorFrame, background_of



REPORTED_TIMINGS = ("compute_ms",)
"""What a report's `timings_ms` carries over the radio: the total compute (the channel emulator
and the edge's latency records need it), in whole milliseconds rounded up (an integer below 128
packs in one byte, a float32 in five; rounding up never makes a latency shorter than it was);
every stage's exact time, the detected count (the selected share) and the localization used
stay on board, in the agent's diagnostics (joined into the records afterwards)."""

SCORE_POINTS = 1024
"""Raw points an object's reconstruction is scored against at most (`VehicleRuntime.score_last`)."""


def _ms(start: float) -> float:
    return (time.thread_time() - start) * 1e3


def ego_pose(frame: SensorFrame) -> np.ndarray:
    """[x, y, z, roll, pitch, yaw] of the LiDAR from T_l2g."""
    t = frame.world_from_lidar
    yaw = np.arctan2(t[1, 0], t[0, 0])
    pitch = -np.arcsin(np.clip(t[2, 0], -1.0, 1.0))
    roll = np.arctan2(t[2, 1], t[2, 2])
    return np.array([t[0, 3], t[1, 3], t[2, 3], roll, pitch, yaw])


class VehicleRuntime:
    """The per-CAV state across frames: localizer, rate predictor, policy and shape encoder."""

    def __init__(self, vehicle_id: int, *, source, config: AdaMapConfig, representation, score: bool = False):
        self.vehicle_id = vehicle_id
        self.source = source
        self.config = config
        self.representation = representation
        self.background = background_of(source)
        self.policy = make_policy(config.fleet.policy, config=config)
        perception = config.perception
        if self.policy.localization == "detector":
            perception = dataclasses.replace(perception, mode="detection")
        self.localizer = HybridLocalizer(perception, rate_hz=source.rate_hz)
        self.rates = RatePredictor(config.control)
        self._coverage = ChannelModel(config.channel) if config.control.rate_prior_from_link else None
        """The channel model, asked only for the median link at the CAV's position until its first measured rate."""
        self._previous: dict[int, float] = {}
        self._previous_lambda = 0.0
        self.encoder = ShapeEncoder(representation, seed=vehicle_id)
        self.score = score
        self._rng = np.random.default_rng(config.control.seed * 100_003 + vehicle_id)
        self._seen_feedback = -1
        self._localize_cpu_ms = 0.0
        self._to_score = None
        self._score_rng = np.random.default_rng([vehicle_id, 1])
        self._ego_sent: tuple[int, int, np.ndarray, np.ndarray] | None = None
        """(frame, stamp, pose, velocity as float32 values) of the last report that carried the ego state."""
        self._ego_truth: dict[int, np.ndarray] = {}
        """This CAV's true pose by frame since then: what the map's pose of it is checked against."""

    @property
    def num_frames(self) -> int:
        return self.source.num_frames

    def warm_up(self) -> None:
        """Pay what the first frame would otherwise pay for (the scene, first calls into the
        detector, optimiser and model) without touching this runtime's state: a scratch runtime
        of the same vehicle runs frame 0 and is dropped; a bfloat16 encoder builds its kernels
        first (`Representation.warm_up_encoding`, once for all the runtimes sharing it)."""
        self.representation.warm_up_encoding()
        scratch = VehicleRuntime(self.vehicle_id, source=self.source, config=self.config,
                                 representation=self.representation, score=False)
        scratch.step(0, stamp_ns=0, local_map=LocalMap())
        cloud = np.zeros((1, self.encoder.num_points, 3), np.float32)
        for rf in self.representation.rfs:
            self.representation.decode(self.representation.encode(cloud, [rf]), [rf])

    def step(self, frame_index: int, *, stamp_ns: int, local_map: LocalMap, finish: bool = True) -> tuple[VehicleReport, dict]:
        """This frame's report and its diagnostic row. With `finish` False, a tracking frame's
        detector and tracker correction are left for `finish_frame`, to run once the report is
        out (the next step runs them first otherwise); the row's `detect_ms` and
        `localize_cpu_ms` are then those of the work done so far."""
        frame = self.source.frame(self.vehicle_id, frame_index)
        self._learn(local_map)
        start = time.thread_time()
        localized = self.localizer.localize(frame, background=self.background)
        localize_cpu_ms = self._localize_cpu_ms = _ms(start)
        start = time.thread_time()
        decision, scan_lidar, map_ids, predicts = self._decide(localized, frame, local_map, stamp_ns)
        control_ms = _ms(start)
        start = time.thread_time()
        descriptors, described = self._describe(localized, frame, decision, stamp_ns)
        area_points = _encode_areas(scan_lidar, decision.send_scan)
        pose, velocity, known_pose = self._ego(frame_index, stamp_ns, ego_pose(frame), np.asarray(frame.ego_velocity, dtype=np.float64),
                                               listed=local_map.vehicle(self.vehicle_id), always=area_points is not None)
        kept, objects, row_shapes = decision.keep_alive, descriptors, None
        keep_alive = seen = None
        if kept is not None:  # AdaMap-Reuse: rows, and a shape of an object the map holds goes with its row
            with_row = np.zeros(len(kept), bool)
            with_row[[i for i, d in zip(described, descriptors) if map_ids[i] >= 0 and d.shape]] = True
            keep_alive, in_rows = _keep_alives(localized.objects, map_ids, (kept & ~predicts) | with_row, origin_m=known_pose)
            row_of = {int(i): k for k, i in enumerate(in_rows)}
            shaped = [(row_of[i], d) for i, d in zip(described, descriptors) if with_row[i] and i in row_of]
            row_shapes = pack_row_shapes(*zip(*[(k, d.shape_codec, d.rf, d.num_points, d.shape) for k, d in shaped])) if shaped else None
            objects = [d for i, d in zip(described, descriptors) if not (with_row[i] and i in row_of)]
            seen = pack_seen(map_ids[kept & predicts])
        encode_ms = _ms(start)
        timings = {
            "localize_ms": localized.latency_ms,
            "detect_ms": 0.0 if np.isnan(localized.detect_ms) else localized.detect_ms,
            "track_ms": localized.track_ms + localized.extract_ms,
            "localize_cpu_ms": localize_cpu_ms,
            "control_ms": control_ms,
            "select_ms": decision.select_ms,
            "optimise_ms": decision.optimise_ms,
            "encode_ms": encode_ms,
            "compute_ms": localized.latency_ms + control_ms + encode_ms,
        }
        report = VehicleReport(
            vehicle_id=self.vehicle_id, frame=frame_index, stamp_ns=stamp_ns, ego_pose=pose, ego_velocity_mps=velocity,
            timings_ms={name: float(math.ceil(timings[name])) for name in REPORTED_TIMINGS},
            compute_clock="thread_cpu", policy=self.config.fleet.policy, objects=objects, area_points=area_points,
            keep_alive=keep_alive, seen=seen, row_shapes=row_shapes,
        )
        diagnostic = {"frame": frame_index, "vehicle_id": self.vehicle_id, "objects_detected": len(localized.objects),
                      "used_tracking": bool(localized.used_tracking),
                      "objects_sent": len(descriptors) + len(keep_alive or b"") // KEEP_ALIVE_BYTES - len(row_shapes or ()),
                      "objects_kept_alive": len(keep_alive or b"") // KEEP_ALIVE_BYTES - len(row_shapes or ()),
                      "objects_shaped_rows": len(row_shapes or ()), "objects_seen": len(seen or ()),
                      "predicted_p": decision.predicted_p,
                      "parts_ms": {name: value for name, value in timings.items() if name.endswith("_ms")}}
        self._to_score = (descriptors, localized, frame) if self.score else None
        if finish:
            diagnostic["parts_ms"].update(self.finish_frame())
        return report, diagnostic

    def resend_ego(self) -> None:
        """Make the next report carry the ego pose and velocity (a receiver came up without them)."""
        self._ego_sent = None

    def _ego(self, frame_index: int, stamp_ns: int, pose: np.ndarray, velocity: np.ndarray, *, listed, always: bool):
        """The report's (ego_pose, ego_velocity_mps, the pose its receivers take): (None, None,
        the dead-reckoned pose) where the receivers' dead reckoning from the last sent ones is
        within the fleet's tolerances, and the map (`listed`: its state of this CAV) shows that
        the edge holds them: it lists this CAV at a frame since, where the CAV truly was; else
        (these, these as float32), which become the reference."""
        fleet, sent = self.config.fleet, self._ego_sent
        self._ego_truth[frame_index] = pose
        if not always and sent is not None and 0 <= stamp_ns - sent[1] <= fleet.ego_refresh_s * 1e9 \
                and self._edge_holds(listed, since=sent[0]):
            reckoned = np.array(reckon_ego(sent[2], sent[3], (stamp_ns - sent[1]) * 1e-9))
            if _within(reckoned, pose, fleet) and np.linalg.norm(sent[3] - velocity) <= fleet.ego_tolerance_mps:
                return None, None, reckoned
        self._ego_sent = (frame_index, stamp_ns, pose.astype(np.float32).astype(np.float64), velocity.astype(np.float32).astype(np.float64))
        self._ego_truth = {frame_index: pose}
        return pose, velocity, self._ego_sent[2]

    def _edge_holds(self, listed, *, since: int) -> bool:
        """Whether the map's state of this CAV (`listed`) is of a frame from `since` on, at a pose
        within the tolerances of where the CAV was then: the edge got the pose it reckons from."""
        truth = self._ego_truth.get(listed.frame) if listed is not None and listed.frame >= since else None
        if truth is None or not _within(np.asarray(listed.pose, np.float64), truth, self.config.fleet, slack=0.01):
            return False
        self._ego_truth = {f: p for f, p in self._ego_truth.items() if f >= listed.frame}
        return True

    def finish_frame(self) -> dict:
        """Run the last frame's deferred detector and tracker correction (nothing if none is
        pending); the diagnostic row's parts it completes: `detect_ms` and `localize_cpu_ms`."""
        start = time.thread_time()
        corrected = self.localizer.correct()
        if corrected is None:
            return {}
        return {"detect_ms": corrected.detect_ms, "localize_cpu_ms": self._localize_cpu_ms + _ms(start)}

    def score_last(self) -> dict:
        """The reconstruction CD of the last frame's report (evaluation only; call it after the
        report is out, since it decodes the latents again)."""
        return self.score_pending(self.take_scoring())

    def take_scoring(self):
        """What `score_pending` needs of the last frame's report (None without scoring); hand it to
        `score_pending` later, e.g. after a real-time run, where scoring would take the vehicle's CPU."""
        pending, self._to_score = self._to_score, None
        return pending

    def score_pending(self, pending) -> dict:
        """The reconstruction CD of a report `take_scoring` kept ({} for None)."""
        if pending is None:
            return {}
        descriptors, localized, frame = pending
        return self._score(descriptors, localized, frame)

    def _learn(self, local_map: LocalMap) -> None:
        state = local_map.vehicle(self.vehicle_id)
        if state is not None and state.frame > self._seen_feedback and state.size_bytes > 0:
            self._seen_feedback = state.frame
            self.rates.observe(rate_bps=state.rate_bps, size_bytes=state.size_bytes,
                               transmission_ms=state.transmission_ms, edge_ms=state.edge_ms)

    def _decide(self, localized: LocalizationResult, frame: SensorFrame, local_map: LocalMap,
                stamp_ns: int) -> tuple[Decision, np.ndarray | None, np.ndarray, np.ndarray]:
        """The policy's decision, the scan's points outside the objects (LiDAR frame) when
        the policy reads them (None otherwise), the map id of each object (-1: not in the map) and
        whether the map predicts it where this CAV sees it (`_map_agreement`; AdaMap-Reuse)."""
        objects = localized.objects
        if self._coverage is not None and self.rates.observations == 0:
            rate_bps, _ = self._coverage.link_estimate(self.vehicle_id, frame.world_from_lidar[:2, 3])
            self.rates.observe_link(rate_bps)
        scan_lidar, scan_xy = _scan_outside_objects(frame, objects) if self.policy.wants_scan else (None, None)
        boxes, occluders, map_ids = shared_boxes(objects, local_map, stamp_ns=stamp_ns, gate_m=self.config.mapping.match_gate_m)
        track_ids = [o.track_id for o in objects]
        reuse = getattr(self.policy, "reuse", False)
        agrees, predicts = (_map_agreement(local_map, map_ids, objects, stamp_ns, self.config, vehicle_id=self.vehicle_id) if reuse
                            else (None, np.zeros(len(objects), bool)))
        context = DecisionContext(
            vehicle_id=self.vehicle_id,
            lidar_position_m=frame.world_from_lidar[:3, 3].copy(),
            objects=boxes,
            occluders=occluders,
            num_points=np.array([len(o.point_indices) for o in objects], dtype=np.int64),
            viewers=_viewers(local_map, exclude=self.vehicle_id),
            has_good_shape=_good_shapes(local_map, map_ids, objects, frame, stamp_ns, self.config) if reuse else None,
            map_agrees=agrees,
            rates=self.rates,
            localize_ms=localized.latency_ms,
            previous_log2_rf=np.array([self._previous.get(t, np.nan) for t in track_ids]),
            previous_lambda=self._previous_lambda,
            rng=self._rng,
            scan_xy_m=scan_xy,
        )
        decision = self.policy.decide(context)
        self._previous = {t: float(x) for t, x in zip(track_ids, decision.log2_rf) if np.isfinite(x)}
        self._previous_lambda = float(decision.final_lambda) if np.isfinite(decision.final_lambda) else 0.0
        return decision, scan_lidar, map_ids, predicts

    def _describe(self, localized: LocalizationResult, frame: SensorFrame, decision: Decision,
                  stamp_ns: int) -> tuple[list[ObjectDescriptor], list[int]]:
        """Descriptors of the objects the decision sends other than as keep-alive rows, and the
        index of each among the detected objects."""
        keep_alive = decision.keep_alive if decision.keep_alive is not None else np.zeros(len(decision.send), bool)
        chosen = [i for i, send in enumerate(decision.send) if send and not keep_alive[i]]
        requests = [
            ShapeRequest(points_world=localized.objects[i].points_in_world(frame), center_m=localized.objects[i].center_m,
                         size_m=localized.objects[i].size_m, yaw_rad=localized.objects[i].yaw_rad,
                         codec=decision.codecs[i], rf=int(decision.rfs[i]))
            for i in chosen
        ]
        shapes = self.encoder.encode(requests)
        descriptors = []
        for i, request, shape in zip(chosen, requests, shapes):
            obj = localized.objects[i]
            codec = request.codec if shape else "none"
            descriptors.append(ObjectDescriptor(
                track_id=int(obj.track_id), center_m=np.asarray(obj.center_m, float), yaw_rad=float(obj.yaw_rad),
                size_m=np.asarray(obj.size_m, float), label=obj.label if obj.label in LABELS else "unknown",
                label_probability=float(np.clip(obj.confidence, 0, 1)), existence_probability=float(np.clip(obj.confidence, 0, 1)),
                velocity_mps=np.asarray(obj.velocity_mps, float), kalman_covariance=np.asarray(obj.kalman_covariance, float),
                shape_codec=codec, rf=request.rf if codec.startswith("vae") else 0, shape=shape,
                num_points=int(len(obj.point_indices)), stamp_ns=stamp_ns,
            ))
        return descriptors, chosen

    def _score(self, descriptors: list[ObjectDescriptor], localized: LocalizationResult, frame: SensorFrame) -> dict:
        """Reconstruction CD (metres, true scale) of what was sent, as the edge reconstructs it
        (moved onto this scan's rays with `[representation] snap_to_rays`); not part of the timed work.

        Against at most `SCORE_POINTS` of the object's raw points (a seeded random subset of
        larger clouds: the cost of the nearest-neighbour queries grows with the raw points, and a
        subset makes the reconstruction-to-input direction, if anything, larger)."""
        from adamap.representation.codec import decode_latent
        from adamap.representation.losses import cd_l1
        from adamap.representation.scan import lidar_from_box, snap_box_clouds

        by_track = {o.track_id: o for o in localized.objects}
        vae = [d for d in descriptors if d.shape_codec.startswith("vae")]
        if not vae:
            return {"cd_m_mean": None, "cd_m": []}
        latents = [decode_latent(d.shape, rf=d.rf, precision=d.shape_codec.removeprefix("vae-")) for d in vae]
        clouds = self.representation.decode(latents, [d.rf for d in vae])
        if self.config.representation.snap_to_rays:  # as the edge reconstructs them
            clouds = snap_box_clouds(clouds, sizes=np.array([d.size_m for d in vae]), lidar=self.config.lidar, lidar_from_box=np.stack(
                [lidar_from_box(frame.world_from_lidar, center=d.center_m, yaw=d.yaw_rad) for d in vae]))
        cds = []
        for d, cloud in zip(vae, clouds):
            obj = by_track[d.track_id]
            points = obj.points_in_world(frame)
            if len(points) > SCORE_POINTS:
                points = points[self._score_rng.choice(len(points), SCORE_POINTS, replace=False)]
            original = to_box_frame(points, center=obj.center_m, size=obj.size_m, yaw=obj.yaw_rad)
            cds.append(cd_l1(to_metric_box_frame(original, size=obj.size_m),
                                     to_metric_box_frame(cloud, size=obj.size_m)))
        return {"cd_m_mean": float(np.mean(cds)), "cd_m": [float(c) for c in cds], "rfs": [d.rf for d in vae]}


def _scan_outside_objects(frame: SensorFrame, objects) -> tuple[np.ndarray, np.ndarray]:
    """The scan's points that belong to none of the detected objects: (N, 3) in the LiDAR
    frame and (N, 2) their world x, y (float32)."""
    outside = np.ones(len(frame.points_in_lidar), dtype=bool)
    for obj in objects:
        outside[obj.point_indices] = False
    points = np.ascontiguousarray(frame.points_in_lidar[outside, :3], dtype=np.float32)
    world_from_lidar = frame.world_from_lidar.astype(np.float32)
    return points, points @ world_from_lidar[:2, :3].T + world_from_lidar[:2, 3]


def _within(reckoned: np.ndarray, pose: np.ndarray, fleet, *, slack: float = 0.0) -> bool:
    """Whether a pose (6,) is within the fleet's ego tolerances (plus `slack`) of the true `pose`."""
    return bool(np.linalg.norm(reckoned[:3] - pose[:3]) <= fleet.ego_tolerance_m + slack
                and np.abs(wrap_angle(reckoned[3:] - pose[3:])).max() <= fleet.ego_tolerance_rad + slack)


def _keep_alives(objects, map_ids: np.ndarray, keep_alive: np.ndarray, *, origin_m) -> tuple[bytes | None, np.ndarray]:
    """The report's keep-alive rows (`pack_keep_alives`, centred on the ego position `origin_m`
    its receivers take) of the objects `keep_alive` marks (None when none), and the index of each
    row's object (those within a row's reach)."""
    none = (None, np.zeros(0, np.int64))
    if not keep_alive.any():
        return none
    centers = np.array([o.center_m[:2] for o in objects], np.float64).reshape(len(objects), 2)
    near = np.all(np.abs(centers - np.asarray(origin_m, np.float64)[:2]) < KEEP_ALIVE_REACH_M, axis=1)  # NaN is not near
    chosen = np.flatnonzero(keep_alive & near)  # a LiDAR sees 50 m: a track beyond a row's reach is a broken one
    if not len(chosen):
        return none
    picked = [objects[i] for i in chosen]
    return pack_keep_alives(map_ids[chosen], [o.center_m for o in picked], [o.yaw_rad for o in picked],
                            [o.velocity_mps for o in picked], [o.kalman_covariance for o in picked], origin_m=origin_m), chosen


def _encode_areas(scan_lidar: np.ndarray | None, send: np.ndarray | None) -> bytes | None:
    """The report's `area_points`: the chosen scan points (LiDAR frame), zstd float32; None when none."""
    if scan_lidar is None or send is None or not np.any(send):
        return None
    return encode_raw(scan_lidar[send], center=np.zeros(3), codec="zstd-float32")


def _viewers(local_map: LocalMap, *, exclude: int) -> dict[int, np.ndarray]:
    """Other CAVs' LiDAR positions as the shared map knows them."""
    return {v.vehicle_id: np.asarray(v.pose[:3]) for v in local_map.vehicles() if v.vehicle_id != exclude}


def shared_boxes(objects, local_map: LocalMap, *, stamp_ns: int, gate_m: float):
    """The boxes the control plane decides on, and the occluders, as every CAV sees them.

    A detected object that matches a map object takes the map's box (predicted to this frame),
    so that every CAV viewing it runs the selection on the same box; the occluders are every
    map object plus the unmatched detections. Returns (boxes, occluders, map ids (K,), -1 where
    unmatched).
    """
    centers = np.array([o.center_m for o in objects], dtype=np.float64).reshape(-1, 3)
    sizes = np.array([o.size_m for o in objects], dtype=np.float64).reshape(-1, 3)
    yaws = np.array([o.yaw_rad for o in objects], dtype=np.float64)
    ids = local_map.match(centers, gate_m=gate_m, now_ns=stamp_ns) if len(centers) else np.zeros(0, np.int64)
    map_ids, map_centers = local_map.predicted_centers(now_ns=stamp_ns)
    columns = local_map.columns()
    row_of = {int(object_id): row for row, object_id in enumerate(map_ids)}
    for k, object_id in enumerate(ids.tolist()):
        row = row_of.get(object_id, -1) if object_id >= 0 else -1
        if row >= 0 and columns.has_box[row]:
            centers[k], sizes[k], yaws[k] = map_centers[row], columns.size_m[row], columns.yaw_rad[row]
    usable = columns.has_box
    unmatched = ids < 0
    occluders = ObjectBoxes(
        np.vstack([map_centers[usable].reshape(-1, 3), centers[unmatched]]),
        np.vstack([columns.size_m[usable], sizes[unmatched]]),
        np.concatenate([columns.yaw_rad[usable], yaws[unmatched]]),
    )
    return ObjectBoxes(centers, sizes, yaws), occluders, ids


def _map_agreement(local_map: LocalMap, ids: np.ndarray, objects, stamp_ns: int, config: AdaMapConfig, *,
                   vehicle_id: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """(agrees, predicts), each (K,), for AdaMap-Reuse. agrees: the report need not mention the
    object, since what the map would learn from it is already in it: the map dead-reckons it to
    within `reuse_position_m` (XY) and `reuse_speed_mps` of this CAV's estimate and saw it lately
    (an object it predicts off gets a row at once: waiting a frame for another CAV's correction
    saved 6 of 64 bytes a CAV-frame and cost 1.7 % of the map's completeness). Lately is less
    than `reuse_refresh_s` ago for the object's lead, the lowest-id CAV among those the map lists
    as its last viewers (or for any CAV where the map lists none), and `reuse_backup_s` more for
    `vehicle_id` when it is not the lead: one CAV refreshes an object that several see, and the
    others take over a frame later if the lead no longer does. predicts: the map dead-reckons it
    within `reuse_seen_position_m` and `reuse_seen_speed_mps` (off at 0 m): an object it
    predicts but saw too long ago goes by its id in the report's `seen` list, not as a row."""
    mapping = config.mapping
    agrees, predicts = np.zeros(len(ids), dtype=bool), np.zeros(len(ids), dtype=bool)
    if len(ids) == 0 or not np.any(ids >= 0):
        return agrees, predicts
    map_ids, predicted = local_map.predicted_centers(now_ns=stamp_ns)
    columns = local_map.columns()
    row_of = {int(object_id): row for row, object_id in enumerate(map_ids)}
    for k, object_id in enumerate(ids.tolist()):
        row = row_of.get(object_id, -1) if object_id >= 0 else -1
        if row < 0 or not columns.moves[row]:
            continue
        age_s = (stamp_ns - int(columns.last_seen_ns[row])) / 1e9
        offset_m = np.hypot(*(predicted[row, :2] - np.asarray(objects[k].center_m, float)[:2]))
        speed_gap = np.hypot(*(columns.kalman_state[row, 2:] - np.asarray(objects[k].velocity_mps, float)[:2]))
        viewers = local_map.object(object_id).viewers
        lead = not viewers or min(viewers) == vehicle_id
        lately_s = mapping.reuse_refresh_s + (0.0 if lead else mapping.reuse_backup_s)
        agrees[k] = offset_m <= mapping.reuse_position_m and speed_gap <= mapping.reuse_speed_mps and age_s < lately_s
        predicts[k] = 0 < mapping.reuse_seen_position_m and offset_m <= mapping.reuse_seen_position_m \
            and speed_gap <= mapping.reuse_seen_speed_mps
    return agrees, predicts


def _good_shapes(local_map: LocalMap, ids: np.ndarray, objects, frame: SensorFrame, stamp_ns: int,
                 config: AdaMapConfig) -> np.ndarray:
    """(K,) whether the map already holds a fresh shape of each detected object that is good
    (`reuse_min_points`) or that this CAV's view would add no new side to (`view_novelty` of its
    points, in its box, under `reuse_novel_share`; a frame the tracker predicted adds nothing)."""
    mapping = config.mapping
    good = np.zeros(len(ids), dtype=bool)
    for k, object_id in enumerate(np.asarray(ids).tolist()):
        if object_id < 0 or not local_map.has_good_shape(int(object_id), now_ns=stamp_ns, max_age_s=mapping.reuse_max_age_s,
                                                         min_points=1):
            continue
        shape = local_map.object(int(object_id))
        if shape.shape_quality >= mapping.reuse_min_points:
            good[k] = True
        elif mapping.reuse_novel_share > 0 and shape.shape_points is not None:
            obj = objects[k]
            view = to_box_frame(obj.points_in_world(frame), center=obj.center_m, size=obj.size_m, yaw=obj.yaw_rad)
            novel = view_novelty(to_metric_box_frame(view, size=obj.size_m), to_metric_box_frame(shape.shape_points, size=obj.size_m),
                                 distance_m=mapping.reuse_novel_m)
            good[k] = novel < mapping.reuse_novel_share
    return good
