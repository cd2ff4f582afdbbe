"""`bench edge`: the edge's processing time per frame for the reports of a fleet in the town.

Input: the built-in town's ground truth (`open_source("town")`), each CAV reporting the other
vehicles within 50 m as real `VehicleReport`s with real VAE latents (`town_reports`), built
before the timed loop. Timed: `EdgeRuntime.process_frame`, what the fleet's edge runs, on the
thread CPU clock: decode (the reports' msgpack and the VAE shapes), match (prediction,
association, Kalman and attribute updates, lifecycle), fuse, and publish (building and
encoding the delta, and the snapshot every `snapshot_every_frames`) reported apart, and `total_ms`
all of it per frame; decode is
also split into the reports' own decoding (msgpack and schema validation) and the shapes'. With the
shipped weights absent, an untrained TunnelVAE of the same shape is used (decode time does not
depend on training; the map's shapes then mean nothing).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from adamap.config import AdaMapConfig, MappingConfig, TownConfig
from adamap.mapping.local_map import LocalMap
from adamap.mapping.quality import IdentityTracker, map_quality
from adamap.mapping.reuse import reuse_mask, reuse_saving
from adamap.mapping.synthetic import frame_stamp_ns
from adamap.mapping.town_reports import LatentPool, SurfaceDecoder, frame_reports
from adamap.schema import MapUpdate, VehicleReport


def bench_edge(*, cavs: int = 150, frames: int = 20, vehicles: int | None = None, per_cav: int = 15, seed: int = 0,
               arrival_spread_ms: float = 0.0, weights: str | None = None, shapes: str = "vae",
               config: AdaMapConfig | None = None) -> dict:
    """Per-frame edge time (p50, p99 ms) split into decode, match and fuse, with publish time,
    update sizes, the map's quality and the AdaMap-Reuse saving, measured on one town run.

    `shapes` "vae" decodes the latents with the VAE (timed); "surface" fuses the box-surface
    clouds the latents were encoded from instead (`SurfaceDecoder`), for downlink sizes with
    real shapes while only untrained weights exist (its shape decode time is not the VAE's).
    """
    if shapes not in ("vae", "surface"):
        raise ValueError(f"shapes must be 'vae' or 'surface', got {shapes!r}")
    _one_thread()
    from adamap.edge import EdgeRuntime
    from adamap.shapes import ShapeDecoder
    from adamap.world.sources import open_source

    config = config or AdaMapConfig()
    representation, weights_used = _representation(weights, decode_dtype=config.representation.decode_dtype)
    town = TownConfig(num_vehicles=max(vehicles or TownConfig().num_vehicles, cavs), num_cavs=cavs, num_frames=frames)
    source = open_source("town", seed=seed, cavs=cavs, frames=frames, town=town)
    cav_ids = list(source.cav_ids)
    pool = LatentPool(representation, seed=seed)
    start = time.perf_counter()
    truths = [source.truth(k) for k in range(frames)]
    inputs = [frame_reports(truths[k], cav_ids, frame=k, pool=pool, seed=seed, per_cav=per_cav,
                            arrival_spread_ms=arrival_spread_ms) for k in range(frames)]
    build_s = time.perf_counter() - start
    decoder = ShapeDecoder(representation) if shapes == "vae" else SurfaceDecoder(pool)
    runtime = EdgeRuntime(config, decoder=decoder)
    runtime.warm_up()  # as the edge agent does before its clock starts
    rows, sizes, tracker = [], {"delta": [], "snapshot": []}, IdentityTracker()
    for frame, delivered in enumerate(inputs):
        result = runtime.process_frame(frame=frame, stamp_ns=frame_stamp_ns(frame), delivered=delivered)
        start = time.thread_time()
        for update in result.updates:
            sizes[update.kind].append(len(update.encode()))
        encode_ms = (time.thread_time() - start) * 1e3
        rows.append({"decode_ms": result.decode_ms, "report_decode_ms": result.extra["report_decode_ms"],
                     "shape_decode_ms": result.decode_ms - result.extra["report_decode_ms"], "match_ms": result.match_ms - result.extra["fuse_ms"],
                     "fuse_ms": result.extra["fuse_ms"], "publish_ms": result.extra["publish_ms"] + encode_ms,
                     "batches": result.batches, "descriptors": result.extra["descriptors"],
                     "decoded": result.extra["shapes_decoded"]})
    truth = truths[-1]
    cav_rows = [truth.index_of(v) for v in cav_ids]
    quality = map_quality(runtime.map.map_objects(), truth, truth.centers[cav_rows], config=config.mapping,
                          tracker=tracker, stamp_ns=frame_stamp_ns(frames - 1))
    return {
        "input": "town",
        "clock": "thread_cpu",
        "weights": weights_used, "decode_dtype": representation.decode_dtype,
        "shapes": shapes,
        "cavs": cavs,
        "frames": frames,
        "arrival_spread_ms": arrival_spread_ms,
        "inputs_build_s": build_s,
        "descriptors_per_frame": float(np.mean([r["descriptors"] for r in rows])),
        "shapes_decoded_per_frame": float(np.mean([r["decoded"] for r in rows])),
        "batches_per_frame": float(np.mean([r["batches"] for r in rows])),
        "objects_last_frame": len(runtime.map),
        "report_bytes_mean": float(np.mean([d.size_bytes for d in inputs[-1]])),
        "all_frames": _split(rows),
        "after_first_frame": _split(rows[1:]),
        "update_bytes_mean": {kind: float(np.mean(v)) if v else None for kind, v in sizes.items()},
        "update_bytes_max": {kind: int(np.max(v)) if v else None for kind, v in sizes.items()},
        "quality_last_frame": quality,
        "reuse": _reuse_figures(runtime.map, inputs[-1], now_ns=frame_stamp_ns(frames - 1), config=config.mapping),
    }


def _representation(weights: str | None, *, decode_dtype: str = "float32"):
    """The VAE runtime from `weights`, the shipped weights, or an untrained model of the same
    shape, decoding in `decode_dtype`."""
    from adamap.representation.runtime import DEFAULT_WEIGHTS, Representation, save_weights

    if weights:
        return Representation.load(weights, decode_dtype=decode_dtype), str(weights)
    if Path(DEFAULT_WEIGHTS).exists():
        return Representation.load(DEFAULT_WEIGHTS, decode_dtype=decode_dtype), "shipped"
    import torch

    from adamap.representation.model import TunnelVAE

    torch.manual_seed(0)
    with tempfile.TemporaryDirectory() as folder:
        path = save_weights(TunnelVAE(), Path(folder) / "untrained.npz")
        return Representation.load(path, decode_dtype=decode_dtype), "untrained (no shipped weights)"


def _split(rows: list[dict]) -> dict:
    if not rows:
        return {}

    def summary(values):
        values = np.asarray(values, np.float64)
        return {"p50": float(np.percentile(values, 50)), "p99": float(np.percentile(values, 99)), "max": float(values.max())}

    names = ("decode_ms", "report_decode_ms", "shape_decode_ms", "match_ms", "fuse_ms", "publish_ms")
    parts = {name: np.array([r[name] for r in rows]) for name in names}
    out = {name: summary(values) for name, values in parts.items()}
    out["decode_match_fuse_ms"] = summary(parts["decode_ms"] + parts["match_ms"] + parts["fuse_ms"])
    out["total_ms"] = summary(parts["decode_ms"] + parts["match_ms"] + parts["fuse_ms"] + parts["publish_ms"])
    out["frames"] = len(rows)
    return out


def _reuse_figures(gmap, delivered, *, now_ns: int, config: MappingConfig) -> dict:
    """Bytes the CAVs' last reports take with and without AdaMap-Reuse against the final map."""
    local = LocalMap()
    local.apply(MapUpdate.decode(gmap.snapshot(0, now_ns).encode()))
    with_reuse = without = reused = total = 0
    for message in delivered:
        descriptors = VehicleReport.decode(message.report).objects
        if not descriptors:
            continue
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
    import torch

    torch.set_num_threads(1)
