"""The localization benchmark (paper Table 1): detection, tracking and hybrid side by side.

For each of the first `cavs` CAVs and each of the first `frames` frames, the same scan goes
through three localizers (modes "detection", "tracking", "hybrid"), each scored against the
ground truth (see `scoring.py`) and timed in thread CPU time on one thread.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from adamap.config import PerceptionConfig
from adamap.perception.hybrid import MODES, HybridLocalizer
from adamap.perception.scoring import FrameScore, score_frame
from adamap.perception.timing import CLOCK, single_thread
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
    summary["setup"] = {
        "cavs": len(cav_ids), "frames": frames, "scans": frames * len(cav_ids), "clock": CLOCK,
        "single_thread": pinned, "background": background is not None, "rle_threshold_m": config.rle_threshold_m,
        "rle_share": config.rle_share, "match_radius_m": 2.0, "min_points": 20,
    }
    return summary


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
