"""The localization benchmark (paper Table 1): detection, tracking and hybrid side by side.

For each of the first `cavs` CAVs and each of the first `frames` frames, the same scan goes
through three localizers (modes "detection", "tracking", "hybrid"), each scored against the
ground truth (see `scoring.py`) and timed in thread CPU time on one thread. Per mode,
`time_ms_*` is the latency that counts (a tracking frame: the tracker and the extraction of
each object's points from the scan; a detection frame: the detector and the tracker),
`track_ms_*` the tracker's part alone and `extract_ms_mean` the extraction's. `tracker_only`
times the tracker by itself with TRACKER_OBJECTS live tracks (see `bench_tracker`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from adamap.config import PerceptionConfig
from adamap.perception.hybrid import MODES, HybridLocalizer
from adamap.perception.scoring import FrameScore, score_frame
from adamap.perception.timing import CLOCK, now_ms, single_thread
from adamap.world.source import background_of


def bench_localization(
    source, *, cavs: int = 20, frames: int = 50, config: PerceptionConfig | None = None, use_background: bool = True
) -> dict:
    """Run the three modes over `cavs` x `frames` scans of `source` and summarise each."""
    pinned = single_thread()
    config = config or PerceptionConfig()
    background = background_of(source) if use_background else None
    cav_ids = list(source.cav_ids)[:cavs]
    frames = min(frames, source.num_frames)
    localizers = {
        mode: {v: HybridLocalizer(dataclasses.replace(config, mode=mode), rate_hz=source.rate_hz) for v in cav_ids}
        for mode in MODES
    }
    records = {mode: [] for mode in MODES}
    for index in range(frames):
        for vehicle_id in cav_ids:
            frame = source.frame(vehicle_id, index)
            for mode in MODES:
                result = localizers[mode][vehicle_id].step(frame, background=background)
                centers = np.array([o.center_m for o in result.objects]).reshape(-1, 3)
                records[mode].append((result, score_frame(frame, centers)))
    summary = {mode: _summarise(records[mode]) for mode in MODES}
    summary["tracker_only"] = bench_tracker(objects=TRACKER_OBJECTS, config=config, rate_hz=source.rate_hz)
    summary["setup"] = {
        "cavs": len(cav_ids), "frames": frames, "scans": frames * len(cav_ids), "clock": CLOCK,
        "single_thread": pinned, "background": background is not None, "rle_threshold_m": config.rle_threshold_m,
        "rle_share": config.rle_share, "match_radius_m": 2.0, "min_points": 20,
    }
    return summary


TRACKER_OBJECTS = 30
"""Vehicles in the tracker-only timing (the target: at most 1 ms for 30 objects)."""


def bench_tracker(
    *, objects: int = TRACKER_OBJECTS, frames: int = 200, config: PerceptionConfig | None = None,
    rate_hz: float = 10.0, seed: int = 0,
) -> dict:
    """The tracker alone, timed: `objects` vehicles driving (constant velocity, some turning),
    detected every frame with centre noise of `measurement_noise_m`; every frame is one
    predict + associate + update of the MultiObjectTracker, in thread CPU time. No scan and no
    point extraction: this is the tracker's own cost per frame with `objects` live tracks.
    """
    from adamap.perception.tracker import Boxes, MultiObjectTracker

    config = config or PerceptionConfig()
    rng = np.random.default_rng(seed)
    tracker = MultiObjectTracker(config, rate_hz=rate_hz)
    dt_s = 1.0 / rate_hz
    position = rng.uniform(-60.0, 60.0, (objects, 2))
    speed = rng.uniform(0.0, 15.0, objects)
    heading = rng.uniform(-np.pi, np.pi, objects)
    turn_rate = np.where(rng.random(objects) < 0.3, rng.uniform(-0.3, 0.3, objects), 0.0)
    sizes = np.tile([4.6, 1.85, 1.5], (objects, 1))
    times, live = [], []
    for index in range(frames):
        heading = heading + turn_rate * dt_s
        position = position + dt_s * speed[:, None] * np.column_stack([np.cos(heading), np.sin(heading)])
        measured = position + rng.normal(0.0, config.measurement_noise_m, position.shape)
        boxes = Boxes(
            np.column_stack([measured, np.full(objects, 0.75)]), sizes.copy(), heading.copy(),
            ["sedan"] * objects, np.full(objects, 0.9), sizes.copy(),
        )
        start = now_ms()
        tracker.predict(int(index * dt_s * 1e9))
        tracker.update(boxes)
        times.append(now_ms() - start)
        live.append(len(tracker))
    warm = np.array(times[config.confirm_hits :])
    return {
        "objects": objects, "frames": frames, "tracks_mean": float(np.mean(live[config.confirm_hits :])),
        "time_ms_mean": float(np.mean(warm)), "time_ms_median": float(np.median(warm)),
        "time_ms_p99": float(np.percentile(warm, 99)),
    }


def _summarise(records: list) -> dict:
    results = [r for r, _ in records]
    scores: list[FrameScore] = [s for _, s in records]
    errors = np.concatenate([s.errors_m for s in scores]) if scores else np.zeros(0)
    latency = np.array([r.latency_ms for r in results])
    detect = np.array([r.detect_ms for r in results if np.isfinite(r.detect_ms)])
    track = np.array([r.track_ms for r in results])
    extract = np.array([r.extract_ms for r in results])
    objects = np.array([len(r.objects) for r in results])
    return {
        "loc_error_m_mean": _stat(errors, np.mean),
        "loc_error_m_p95": _stat(errors, lambda e: np.percentile(e, 95)),
        "time_ms_mean": _stat(latency, np.mean),
        "time_ms_median": _stat(latency, np.median),
        "time_ms_p99": _stat(latency, lambda t: np.percentile(t, 99)),
        "recall": _ratio(sum(s.found for s in scores), sum(s.visible for s in scores)),
        "recall_50pts": _ratio(sum(s.found_50 for s in scores), sum(s.visible_50 for s in scores)),
        "precision": _ratio(sum(s.true_estimates for s in scores), sum(s.estimates for s in scores)),
        "tracking_share": float(np.mean([r.used_tracking for r in results])) if results else float("nan"),
        "detect_ms_median": _stat(detect, np.median),
        "track_ms_mean": _stat(track, np.mean),
        "track_ms_p99": _stat(track, lambda t: np.percentile(t, 99)),
        "extract_ms_mean": _stat(extract, np.mean),
        "objects_mean": _stat(objects, np.mean),
        "matched": int(len(errors)),
    }


def _stat(values: np.ndarray, how) -> float:
    return float(how(values)) if len(values) else float("nan")


def _ratio(numerator: int, denominator: int) -> float:
    return numerator / denominator if denominator else float("nan")
