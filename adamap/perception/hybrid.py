"""The hybrid localizer (paper Sec. 3.1): detector and Kalman tracker side by side, RLE switch.

Every frame both run: the tracker predicts every box for the new time, the detector finds the
vehicles in the scan, and the tracker is corrected with the detections (world frame, T_l2g).
The relative localization error (RLE) of a track is the distance between its predicted and its
detected centre; it is taken over the tracks the tracker would report (confirmed by
`confirm_hits` detections and detected last frame). When at least `rle_share` of this frame's matched tracks have an RLE under
`rle_threshold_m`, the NEXT frame uses the tracker's output (predicted boxes, points taken
from the new scan inside them) and only the tracker's prediction and the extraction count in
that frame's latency: its output is ready before the detector runs (`localize`), and the
detector and the tracker's correction run after the output has gone out (`correct`), to keep
the tracker honest and to give the next RLE. Otherwise the next frame uses the detector's
output, which is ready once the detector and the correction are done, and their time counts.
`step` is the two at once. A tracking frame reports the confirmed tracks that were detected in
one of the last `report_max_misses` + 1 frames (a track coasts over one missed detection).

A vehicle the detector sees first in a tracking frame is not reported in that frame, though
the detector will find it: its box comes out only when the detector is done, so reporting it
would make the frame's output wait for the detector, and the frame's latency would honestly be
the detector's (the paper counts only the tracker's time in a tracking frame). It is reported
once its track is confirmed (`confirm_hits` detections, so that its velocity is known), in the
next detection frame or the frame after confirmation.

Modes: "hybrid" (above), "detection" (the detector's output every frame: the No_Track
ablation) and "tracking" (the tracker's output every frame, the paper's tracking column: after
the first `confirm_hits` frames, which seed the tracks from the detector so that they have a
velocity, every frame reports the tracks' predicted boxes and the points inside them, and only
the prediction's and the extraction's time counts; the detector still runs every frame after
the output, since the tracker's input is the history of detected locations, as in a tracking
frame of the hybrid).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from adamap.config import PerceptionConfig
from adamap.geometry import lidar_from_world, transform_boxes, transform_points
from adamap.perception.detection import ClusterDetector, Detection, Detector, TrackPriors
from adamap.perception.extraction import points_in_boxes
from adamap.perception.timing import now_ms
from adamap.perception.tracker import Boxes, MultiObjectTracker, TrackSet
from adamap.world.source import SensorFrame, StaticBackground

MODES = ("hybrid", "detection", "tracking")

@dataclass
class LocalizedObject:
    """One localized vehicle, in the WORLD frame.

    `center_m` (3,), `size_m` (3,) length, width, height, `yaw_rad`, `velocity_mps` (3,),
    `kalman_state` (4,) [X, Y, dX, dY], `kalman_covariance` (4, 4), `point_indices` (K,) rows
    of the frame's `points_in_lidar`, `source` "detection" or "tracking".
    """

    track_id: int
    center_m: np.ndarray
    size_m: np.ndarray
    yaw_rad: float
    label: str
    confidence: float
    velocity_mps: np.ndarray
    kalman_state: np.ndarray
    kalman_covariance: np.ndarray
    point_indices: np.ndarray
    source: str

    def points_in_world(self, frame: SensorFrame) -> np.ndarray:
        """(K, 3) this object's points of `frame`, moved into the world frame with T_l2g."""
        return transform_points(frame.world_from_lidar, frame.points_in_lidar[self.point_indices, :3])


@dataclass
class LocalizationResult:
    """One frame of one CAV's localization.

    Times are thread CPU milliseconds: `predict_ms` (the tracker's prediction), `detect_ms`
    (nan until the detector ran), `track_ms` (predict + associate + update once corrected),
    `extract_ms` (points from the predicted boxes; 0 where not done). `latency_ms` is what
    counts on the data plane, the work before the output is ready: predict_ms + extract_ms
    where `used_tracking`, else detect_ms + track_ms. `rle_m` (P,) holds the RLE of every
    matched track; `next_uses_tracking` is the switch for the next frame. A tracking frame's
    result is complete only after `HybridLocalizer.correct` (detect_ms, track_ms, rle_m and
    next_uses_tracking are filled in then).
    """

    vehicle_id: int
    frame: int
    stamp_ns: int
    objects: list[LocalizedObject]
    used_tracking: bool
    detect_ms: float
    track_ms: float
    extract_ms: float
    latency_ms: float
    rle_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    next_uses_tracking: bool = False
    predict_ms: float = 0.0


@dataclass
class _Pending:
    """A frame whose detection and correction are still to run."""

    frame: SensorFrame
    background: StaticBackground | None
    predicted: TrackSet
    result: LocalizationResult


class HybridLocalizer:
    """Per-CAV localization; call `step` (or `localize`, then `correct`) once per frame, in order."""

    def __init__(
        self, config: PerceptionConfig | None = None, *, detector: Detector | None = None, rate_hz: float = 10.0
    ):
        self.config = config or PerceptionConfig()
        if self.config.mode not in MODES:
            raise ValueError(f"perception mode {self.config.mode!r} is not one of {', '.join(MODES)}")
        self.detector = detector or ClusterDetector(self.config)
        self.tracker = MultiObjectTracker(self.config, rate_hz=rate_hz)
        self.use_tracking = False
        self.frames_seen = 0
        self._pending: _Pending | None = None

    def step(self, frame: SensorFrame, *, background: StaticBackground | None = None) -> LocalizationResult:
        """Localize the vehicles of `frame` (world frame), the detector's correction included."""
        result = self.localize(frame, background=background)
        self.correct()
        return result

    def localize(self, frame: SensorFrame, *, background: StaticBackground | None = None) -> LocalizationResult:
        """This frame's output (world frame). In a tracking frame it is ready before the
        detector runs, and the detector and the tracker's correction wait for `correct` (which
        the next `localize` calls first, if it was not called); in a detection frame they run here."""
        self.correct()
        used_tracking = self._uses_tracking()
        self.frames_seen += 1
        start = now_ms()
        predicted = self.tracker.predict(frame.stamp_ns)
        predict_ms = now_ms() - start
        extract_ms, tracked = 0.0, []
        if used_tracking:
            start = now_ms()
            tracked = self._tracked_objects(frame, predicted)
            extract_ms = now_ms() - start
        result = LocalizationResult(
            frame.vehicle_id, frame.frame, frame.stamp_ns, tracked, used_tracking, float("nan"), predict_ms, extract_ms,
            predict_ms + extract_ms if used_tracking else float("nan"), predict_ms=predict_ms,
        )
        self._pending = _Pending(frame, background, predicted, result)
        if not used_tracking:
            self.correct()
        return result

    def correct(self) -> LocalizationResult | None:
        """Run the pending frame's detector and correct the tracker with its detections; that
        frame's result, now complete (None when nothing was pending)."""
        if self._pending is None:
            return None
        pending, self._pending = self._pending, None
        frame, predicted, result = pending.frame, pending.predicted, pending.result
        start = now_ms()
        if getattr(self.detector, "accepts_priors", False):
            detections = self.detector.detect(frame, background=pending.background, priors=self._priors(frame, predicted))
        else:
            detections = self.detector.detect(frame, background=pending.background)
        boxes = Boxes.of_detections(detections, world_from_lidar=frame.world_from_lidar)
        result.detect_ms = now_ms() - start
        start = now_ms()
        update = self.tracker.update(boxes)
        pairs = update.association.pairs
        pairs = pairs[self._reportable(predicted)[pairs[:, 0]]]
        result.rle_m = np.linalg.norm(predicted.centers[pairs[:, 0]] - boxes.centers[pairs[:, 1]], axis=1)
        result.track_ms += now_ms() - start
        self.use_tracking = self._switch(result.rle_m, len(boxes))
        result.next_uses_tracking = self.use_tracking
        if not result.used_tracking:
            result.objects = _detected_objects(detections, boxes, update.detection_track_ids, self.tracker.snapshot())
            result.latency_ms = result.detect_ms + result.track_ms
        return result

    def _uses_tracking(self) -> bool:
        """Whether this frame's output is the tracker's (see the module docstring)."""
        if self.config.mode == "tracking":
            return self.frames_seen >= self.config.confirm_hits
        return self.use_tracking and self.config.mode == "hybrid"

    def _priors(self, frame: SensorFrame, predicted: TrackSet) -> TrackPriors:
        """The predicted tracks as the detector's priors, in the scan's LiDAR frame."""
        speed = np.hypot(predicted.velocities[:, 0], predicted.velocities[:, 1])
        headed = (speed > self.config.heading_speed_mps) & (predicted.hits > self.config.confirm_hits)
        course = np.arctan2(predicted.velocities[:, 1], predicted.velocities[:, 0])
        yaws_world = np.where(headed, course, predicted.yaws)
        centers, yaws = transform_boxes(lidar_from_world(frame.world_from_lidar), predicted.centers, yaws_world)
        return TrackPriors(centers, predicted.sizes, yaws, list(predicted.labels), headed)

    def _switch(self, rle_m: np.ndarray, detected: int) -> bool:
        """Whether the next frame may use the tracker's output."""
        if len(rle_m) == 0:
            return detected == 0
        agreeing = float(np.mean(rle_m < self.config.rle_threshold_m))
        return agreeing >= self.config.rle_share

    def _reportable(self, tracks: TrackSet) -> np.ndarray:
        """(K,) bool: confirmed tracks detected last frame, the ones the tracker reports."""
        return (tracks.hits >= self.config.confirm_hits) & (tracks.misses == 0)

    def _tracked_objects(self, frame: SensorFrame, predicted: TrackSet) -> list[LocalizedObject]:
        """The tracker's output for this frame: confirmed tracks detected in one of the last
        `report_max_misses` + 1 frames (a vehicle the detector missed once is still there), with
        their points."""
        coasting = predicted.misses <= self.config.report_max_misses
        rows = np.flatnonzero((predicted.hits >= self.config.confirm_hits) & coasting)
        indices = self._extract(frame, predicted, rows)
        return [_tracked_object(predicted, row, idx) for row, idx in zip(rows, indices)]

    def _extract(self, frame: SensorFrame, tracks: TrackSet, rows: np.ndarray) -> list[np.ndarray]:
        """Rows of the scan inside each predicted box (boxes moved into the LiDAR frame)."""
        centers, yaws = transform_boxes(lidar_from_world(frame.world_from_lidar), tracks.centers[rows], tracks.yaws[rows])
        return points_in_boxes(
            frame.points_in_lidar[:, :3], centers, tracks.sizes[rows], yaws, margin_m=self.config.extract_margin_m
        )


def _tracked_object(tracks: TrackSet, row: int, indices: np.ndarray) -> LocalizedObject:
    return LocalizedObject(
        int(tracks.track_ids[row]),
        tracks.centers[row].copy(),
        tracks.sizes[row].copy(), float(tracks.yaws[row]), tracks.labels[row], float(tracks.confidences[row]),
        tracks.velocities[row].copy(), tracks.states[row].copy(), tracks.covariances[row].copy(),
        indices, "tracking",
    )


def _detected_objects(
    detections: list[Detection], boxes: Boxes, track_ids: np.ndarray, tracks: TrackSet
) -> list[LocalizedObject]:
    """The detector's output for this frame, with the tracks' ids, velocities and states."""
    objects = []
    for m, detection in enumerate(detections):
        row = tracks.row_of(int(track_ids[m]))
        objects.append(
            LocalizedObject(
                int(track_ids[m]), boxes.centers[m], boxes.sizes[m], float(boxes.yaws[m]), boxes.labels[m],
                float(boxes.confidences[m]), tracks.velocities[row].copy(), tracks.states[row].copy(),
                tracks.covariances[row].copy(), detection.point_indices, "detection",
            )
        )
    return objects
