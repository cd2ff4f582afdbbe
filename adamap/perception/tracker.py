"""The multi-object Kalman tracker, in the world frame.

Each track holds a constant-velocity Kalman state [X, Y, dX, dY] (see `kalman.py`) and running
averages of its box height above the centre and yaw, and its learned size: from the largest
extents its boxes' points have shown (see `learned_size`), its body type classified from them. Every frame: `predict(stamp_ns)`
moves all tracks to the new time (their boxes for this frame), then `update(boxes)` associates
the frame's detections with the predictions (Hungarian on centre distance, gated), corrects
the matched tracks, starts a track for each unmatched detection and ends tracks that went
unmatched too long.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from adamap.config import PerceptionConfig
from adamap.geometry import transform_boxes, wrap_angle
from adamap.perception import kalman
from adamap.perception.association import Association, associate
from adamap.perception.boxfit import (
    BUS_MIN_HEIGHT_M, COMPLETE_SHARE, LARGEST_M, MAX_WIDTH_M, NON_BUS_WIDTH_M, SIZE_LIMITS_M, classify_many, typical_size, typical_sizes,
)
from adamap.world.source import VEHICLE_TYPES
from adamap.perception.detection import Detection


@dataclass
class Boxes:
    """Oriented boxes in one frame of reference.

    `centers` (N, 3) metres, `sizes` (N, 3) length, width, height, `yaws` (N,) radians,
    `labels` N body types, `confidences` (N,), `visible` (N, 3) the extents of each box's
    points along its length, width and height (None: the sizes).
    """

    centers: np.ndarray
    sizes: np.ndarray
    yaws: np.ndarray
    labels: list[str]
    confidences: np.ndarray
    visible: np.ndarray | None = None

    def visible_extents(self) -> np.ndarray:
        """(N, 3) the seen extents (the sizes where none were given)."""
        return self.sizes if self.visible is None else self.visible

    def __len__(self) -> int:
        return len(self.centers)

    @classmethod
    def of_detections(cls, detections: list[Detection], *, world_from_lidar: np.ndarray) -> "Boxes":
        """The detections' boxes moved from their LiDAR frame into the world frame (T_l2g)."""
        centers = np.array([d.center_m for d in detections]).reshape(-1, 3)
        yaws = np.array([d.yaw_rad for d in detections], dtype=np.float64)
        centers, yaws = transform_boxes(world_from_lidar, centers, yaws)
        sizes = np.array([d.size_m for d in detections]).reshape(-1, 3)
        confidences = np.array([d.confidence for d in detections], dtype=np.float64)
        visible = np.array([d.size_m if d.visible_m is None else d.visible_m for d in detections]).reshape(-1, 3)
        return cls(centers, sizes, yaws, [d.label for d in detections], confidences, visible)


@dataclass
class TrackSet:
    """Every live track at one time, world frame.

    `track_ids` (K,), `centers` (K, 3), `sizes` (K, 3), `yaws` (K,), `labels` K body types,
    `confidences` (K,), `velocities` (K, 3) m/s, `states` (K, 4) Kalman [X, Y, dX, dY],
    `covariances` (K, 4, 4), `hits` (K,) detections so far, `misses` (K,) frames unmatched in a row.
    """

    track_ids: np.ndarray
    centers: np.ndarray
    sizes: np.ndarray
    yaws: np.ndarray
    labels: list[str]
    confidences: np.ndarray
    velocities: np.ndarray
    states: np.ndarray
    covariances: np.ndarray
    hits: np.ndarray
    misses: np.ndarray

    def __len__(self) -> int:
        return len(self.track_ids)

    def row_of(self, track_id: int) -> int:
        return int(np.flatnonzero(self.track_ids == track_id)[0])


@dataclass
class UpdateResult:
    """What one update did: the association (rows of the predicted TrackSet and of the
    boxes), and `detection_track_ids` (M,) the track each box now belongs to."""

    association: Association
    detection_track_ids: np.ndarray


@dataclass
class _Tracks:
    """Column storage of the live tracks (see TrackSet for the fields)."""

    track_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    x: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    P: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    z: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sizes: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    extents: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    yaws: np.ndarray = field(default_factory=lambda: np.zeros(0))
    labels: list = field(default_factory=list)
    confidences: np.ndarray = field(default_factory=lambda: np.zeros(0))
    hits: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    misses: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    def keep(self, rows: np.ndarray) -> None:
        for name in ("track_ids", "x", "P", "z", "sizes", "extents", "yaws", "confidences", "hits", "misses"):
            setattr(self, name, getattr(self, name)[rows])
        self.labels = [self.labels[i] for i in rows]


class MultiObjectTracker:
    """Kalman tracks of every vehicle a CAV sees; see the module docstring."""

    def __init__(self, config: PerceptionConfig | None = None, *, rate_hz: float = 10.0):
        self.config = config or PerceptionConfig()
        self.default_dt_s = 1.0 / rate_hz
        self.stamp_ns: int | None = None
        self.next_track_id = 0
        self._tracks = _Tracks()
        self._models: dict[int, kalman.MotionModel] = {}

    def __len__(self) -> int:
        return len(self._tracks.track_ids)

    def predict(self, stamp_ns: int) -> TrackSet:
        """Move every track to time `stamp_ns` and return the predicted tracks."""
        dt_s = self.default_dt_s if self.stamp_ns is None else (stamp_ns - self.stamp_ns) * 1e-9
        self.stamp_ns = stamp_ns
        if dt_s > 0 and len(self):
            model = self._model(dt_s)
            self._tracks.x, self._tracks.P = kalman.predict(self._tracks.x, self._tracks.P, model.F, model.Q)
        return self.snapshot()

    def update(self, boxes: Boxes) -> UpdateResult:
        """Correct the tracks with this frame's boxes (world frame), start and end tracks."""
        tracks = self._tracks
        association = associate(tracks.x[:, :2], boxes.centers[:, :2], gate_m=self.config.gate_m)
        rows, cols = association.pairs[:, 0], association.pairs[:, 1]
        if len(rows):
            self._correct(rows, cols, boxes)
        tracks.misses[association.unmatched_tracks] += 1
        detection_track_ids = np.full(len(boxes), -1, dtype=np.int64)
        detection_track_ids[cols] = tracks.track_ids[rows]
        new_ids = self._birth(boxes, association.unmatched_detections)
        detection_track_ids[association.unmatched_detections] = new_ids
        self._tracks.keep(np.flatnonzero(self._tracks.misses <= self.config.track_max_misses))
        return UpdateResult(association, detection_track_ids)

    def snapshot(self) -> TrackSet:
        """The live tracks now."""
        t = self._tracks
        velocities = np.column_stack([t.x[:, 2:4], np.zeros(len(t.x))])
        centers = np.column_stack([t.x[:, :2], t.z])
        return TrackSet(
            t.track_ids.copy(), centers, t.sizes.copy(), t.yaws.copy(), list(t.labels),
            t.confidences.copy(), velocities, t.x.copy(), t.P.copy(), t.hits.copy(), t.misses.copy(),
        )

    def _model(self, dt_s: float) -> kalman.MotionModel:
        """The motion model for a step of dt_s, built once per step length (to the microsecond)."""
        key = round(dt_s * 1e6)
        if key not in self._models:
            config = self.config
            self._models[key] = kalman.constant_velocity(
                dt_s, accel_noise=config.process_noise, measurement_noise_m=config.measurement_noise_m
            )
        return self._models[key]

    def _correct(self, rows: np.ndarray, cols: np.ndarray, boxes: Boxes) -> None:
        t, alpha = self._tracks, self.config.smoothing
        model = self._model(self.default_dt_s)
        t.x[rows], t.P[rows] = kalman.update(t.x[rows], t.P[rows], boxes.centers[cols, :2], model.H, model.R)
        t.z[rows] += alpha * (boxes.centers[cols, 2] - t.z[rows])
        seen = boxes.visible_extents()[cols]
        yaws, swapped = smooth_yaw(
            t.yaws[rows], boxes.yaws[cols], t.x[rows, 2:4], weight=alpha, moving_mps=self.config.heading_speed_mps,
            settled=t.hits[rows] >= self.config.confirm_hits, certain=seen[:, 0] >= MAX_WIDTH_M,
        )
        t.yaws[rows] = yaws
        t.extents[rows[swapped]] = t.extents[rows[swapped]][:, [1, 0, 2]]
        plausible = plausible_extents(seen)
        t.extents[rows[plausible]] = np.fmax(t.extents[rows[plausible]], seen[plausible])
        t.confidences[rows] = boxes.confidences[cols]
        codes = classify_many(t.extents[rows])
        t.sizes[rows] = learned_sizes(t.extents[rows], codes)
        for row, code in zip(rows, codes):
            t.labels[row] = VEHICLE_TYPES[code]
        t.hits[rows] += 1
        t.misses[rows] = 0

    def _birth(self, boxes: Boxes, cols: np.ndarray) -> np.ndarray:
        t = self._tracks
        if len(cols) == 0:
            return np.zeros(0, np.int64)
        new_ids = np.arange(self.next_track_id, self.next_track_id + len(cols), dtype=np.int64)
        self.next_track_id += len(cols)
        x, P = kalman.initial_state(boxes.centers[cols, :2], position_std_m=self.config.measurement_noise_m)
        t.track_ids = np.concatenate([t.track_ids, new_ids])
        t.x, t.P = np.concatenate([t.x, x]), np.concatenate([t.P, P])
        t.z = np.concatenate([t.z, boxes.centers[cols, 2]])
        extents = np.where(np.isnan(boxes.visible_extents()[cols]), boxes.sizes[cols], boxes.visible_extents()[cols])
        t.extents = np.concatenate([t.extents, extents])
        codes = np.array([VEHICLE_TYPES.index(boxes.labels[c]) for c in cols], dtype=np.int64)
        t.sizes = np.concatenate([t.sizes, learned_sizes(extents, codes)])
        t.yaws = np.concatenate([t.yaws, boxes.yaws[cols]])
        t.labels = t.labels + [boxes.labels[c] for c in cols]
        t.confidences = np.concatenate([t.confidences, boxes.confidences[cols]])
        t.hits = np.concatenate([t.hits, np.ones(len(cols), np.int64)])
        t.misses = np.concatenate([t.misses, np.zeros(len(cols), np.int64)])
        return new_ids


def learned_sizes(extents: np.ndarray, codes: np.ndarray) -> np.ndarray:
    """`learned_size` of many tracks at once: extents (K, 3), type indices (K,) into VEHICLE_TYPES."""
    codes = np.asarray(codes, dtype=np.int64)
    extents = np.minimum(np.asarray(extents, dtype=np.float64).reshape(-1, 3), _LIMITS[codes])
    prior = typical_sizes(codes, extents[:, 2])
    return np.where(extents >= COMPLETE_SHARE * prior, extents, np.maximum(extents, prior))


_LIMITS = np.array([SIZE_LIMITS_M[label] for label in VEHICLE_TYPES])


def learned_size(extents: np.ndarray, label: str) -> np.ndarray:
    """(3,) a track's size from the largest extents (3,) its boxes' points have shown.

    Seen extents are lower bounds of the vehicle's size, so the largest over the track's life is
    the best one: a vehicle seen end-on and later from the side keeps its full length. Per
    axis, an extent of at least COMPLETE_SHARE of the body type's typical size counts as fully
    seen and is the size (no longer than the type's limit); a shorter one is grown to the
    typical size.
    """
    extents = np.minimum(np.asarray(extents, dtype=np.float64), SIZE_LIMITS_M[label])
    prior = typical_size(label, float(extents[2]))
    return np.where(extents >= COMPLETE_SHARE * prior, extents, np.maximum(extents, prior))


def smooth_yaw(
    track_yaw: np.ndarray,
    measured_yaw: np.ndarray,
    velocity: np.ndarray,
    *,
    weight: float,
    moving_mps: float = 1.5,
    settled: np.ndarray | bool = True,
    certain: np.ndarray | bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Running heading of tracks (K,) from box headings (K,) known modulo pi.

    A measurement more than 45 degrees off (a box whose length and width were swapped) is
    ignored, unless it is `certain` (K,) (its points show a side longer than any vehicle's
    width: that side is the length): then it replaces the track's heading, whose axes were
    swapped. Where the track moves faster than `moving_mps` and is `settled` (K,) (its
    velocity comes from a few detections), the result points along the velocity; a heading
    more than 45 degrees off the velocity's direction modulo pi (the track was born from a box
    with length and width swapped) is replaced by the velocity's direction, unless the
    measurement was certain. Returns the headings (K,) and (K,) bool: which tracks had their
    length and width axes swapped.
    """
    certain = np.broadcast_to(np.asarray(certain, dtype=bool), np.shape(track_yaw))
    delta = wrap_angle(2 * (measured_yaw - track_yaw)) / 2
    turned = np.abs(delta) >= np.pi / 4
    by_box = turned & certain
    yaw = wrap_angle(track_yaw + np.where(by_box, delta, np.where(turned, 0.0, weight * delta)))
    heading = np.arctan2(velocity[:, 1], velocity[:, 0])
    moving = (np.hypot(velocity[:, 0], velocity[:, 1]) > moving_mps) & np.asarray(settled, dtype=bool)
    by_course = moving & ~certain & (np.abs(wrap_angle(2 * (yaw - heading))) > np.pi / 2)
    yaw = np.where(by_course, heading, yaw)
    flipped = np.abs(wrap_angle(yaw - heading)) > np.pi / 2
    return np.where(moving & flipped, wrap_angle(yaw + np.pi), yaw), by_box | by_course


def plausible_extents(extents: np.ndarray) -> np.ndarray:
    """(N,) bool: which seen extents (N, 3) some vehicle could show. A box whose points spread
    wider or longer than any body type's limit is two objects fused, or one measured along the
    wrong axes (a turning vehicle boxed at its old heading), and so is one wider than any truck
    but lower than a bus (BUS_MIN_HEIGHT_M): it must teach its track no size, or the track
    would take a bus's size for good."""
    extents = np.asarray(extents, dtype=np.float64).reshape(-1, 3)
    low_and_wide = (extents[:, 2] < BUS_MIN_HEIGHT_M) & (extents[:, 1] > NON_BUS_WIDTH_M)
    return ~np.any(extents > LARGEST_M, axis=1) & ~low_and_wide
