"""`bench edge`: the edge's processing time per frame for the reports of many CAVs.

Input: the synthetic traffic of `adamap.mapping.synthetic` (the town and the VAE decoder are
not on main yet): each CAV reports its `per_cav` nearest vehicles within 50 m with per-CAV
noise and a 1024-point box-frame cloud standing for the decoded latent. Decode is therefore not
timed (`decode_ms` is null). Match (descriptor extraction, prediction, association, Kalman and
attribute updates, lifecycle) and fuse are timed by the map itself on the thread CPU clock;
publishing (delta or snapshot, and its encoding) is timed here. Observations are generated
before the timed loop.
"""

from __future__ import annotations

import os
import time

import numpy as np

from adamap.config import MappingConfig
from adamap.mapping.global_map import GlobalMap
from adamap.mapping.local_map import LocalMap
from adamap.mapping.quality import IdentityTracker, map_quality
from adamap.mapping.reuse import reuse_mask, reuse_saving
from adamap.mapping.synthetic import SyntheticTraffic, frame_stamp_ns, observe
from adamap.mapping.updates import UpdatePublisher
from adamap.schema import MapUpdate


def bench_edge(*, cavs: int = 150, frames: int = 20, vehicles: int = 300, per_cav: int = 15, seed: int = 0,
               config: MappingConfig | None = None) -> dict:
    """Per-frame edge time (p50, p99 ms) split into decode, match and fuse, with update sizes,
    the map's quality and the AdaMap-Reuse saving, measured on one synthetic run."""
    _one_thread()
    config = config or MappingConfig()
    scene = SyntheticTraffic(num_vehicles=max(vehicles, cavs + 1), seed=seed)
    cav_ids = np.arange(cavs)
    inputs = [observe(scene.truth(f), cav_ids, frame=f, seed=seed, per_cav=per_cav) for f in range(frames)]
    gmap, publisher, tracker = GlobalMap(config), UpdatePublisher(config), IdentityTracker()
    rows, sizes = [], {"delta": [], "snapshot": []}
    for frame, observations in enumerate(inputs):
        stats = gmap.ingest(frame=frame, stamp_ns=frame_stamp_ns(frame), observations=observations)
        start = time.thread_time()
        update = publisher.publish(gmap, frame=frame, stamp_ns=frame_stamp_ns(frame))
        payload = update.encode()
        publish_ms = (time.thread_time() - start) * 1e3
        sizes[update.kind].append(len(payload))
        truth = scene.truth(frame)
        quality = map_quality(gmap.map_objects(), truth, truth.centers[cav_ids], config=config, tracker=tracker,
                              stamp_ns=frame_stamp_ns(frame))
        rows.append((stats, publish_ms))
    return {
        "input": "synthetic",
        "clock": "thread_cpu",
        "decode_ms": None,
        "decode_note": "not timed: synthetic box-frame clouds stand for decoded latents (no VAE decoder on main)",
        "cavs": cavs,
        "frames": frames,
        "descriptors_per_frame": float(np.mean([s.descriptors for s, _ in rows])),
        "objects_per_frame": float(np.mean([s.objects for s, _ in rows])),
        "all_frames": _split(rows),
        "after_first_frame": _split(rows[1:]),
        "update_bytes_mean": {kind: float(np.mean(v)) if v else None for kind, v in sizes.items()},
        "quality_last_frame": quality,
        "reuse": _reuse_figures(gmap, inputs[-1], now_ns=frame_stamp_ns(frames - 1), config=config),
    }


def _split(rows) -> dict:
    if not rows:
        return {}
    match = np.array([s.match_ms for s, _ in rows])
    fuse = np.array([s.fuse_ms for s, _ in rows])
    publish = np.array([p for _, p in rows])

    def summary(values):
        return {"p50": float(np.percentile(values, 50)), "p99": float(np.percentile(values, 99)), "max": float(values.max())}

    return {"match_ms": summary(match), "fuse_ms": summary(fuse), "match_fuse_ms": summary(match + fuse),
            "publish_ms": summary(publish), "frames": len(rows)}


def _reuse_figures(gmap: GlobalMap, observations, *, now_ns: int, config: MappingConfig) -> dict:
    """Bytes the CAVs' last reports take with and without AdaMap-Reuse against the final map."""
    local = LocalMap()
    local.apply(MapUpdate.decode(gmap.snapshot(0, now_ns).encode()))
    by_vehicle: dict[int, list] = {}
    for obs in observations:
        by_vehicle.setdefault(obs.vehicle_id, []).append(obs.descriptor)
    with_reuse = without = reused = total = 0
    for descriptors in by_vehicle.values():
        centers = np.array([d.center_m for d in descriptors])
        saving = reuse_saving(descriptors, reuse_mask(local, centers, now_ns, config))
        with_reuse += saving["bytes_with_reuse"]
        without += saving["bytes_without_reuse"]
        reused += saving["reused"]
        total += len(descriptors)
    return {"bytes_without_reuse": without, "bytes_with_reuse": with_reuse,
            "saved_share": (without - with_reuse) / without if without else 0.0,
            "descriptors_reused": reused, "descriptors": total}


def _one_thread() -> None:
    """Torch and BLAS on one thread (environment for BLAS pools started later, torch if loaded)."""
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(name, "1")
    import sys

    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)
