"""The data-plane benchmarks the report needs beside the fleet runs, cached under DIR/benches/.

- localization: every scan of `cavs` x `frames` through the three localizers (hybrid,
  detection, tracking), scored against the ground truth, timed in thread CPU time on one
  thread: Table 1 and the localization-error CDF. It keeps every error, not only the summary.
- representation: the shipped VAE's levels on the shipped held-out objects (Table 2's
  held-out column) and the reconstruction example at RF 4 and 64.
A cached result is reused when its parameters are the same (the representation bench's include
the digests of the shipped weights and held-out sample).
"""

from __future__ import annotations

import dataclasses
import json
import hashlib
from pathlib import Path

import numpy as np

from adamap import config as configs


def cached(path: Path, params: dict, compute) -> dict:
    """`compute()` stored at `path` with `params`; read back when the stored params are equal."""
    path = Path(path)
    if path.exists():
        stored = json.loads(path.read_text())
        if stored.get("params") == params:
            return stored["result"]
    result = compute()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"params": params, "result": result}, default=_plain))
    return json.loads(json.dumps(result, default=_plain))


def _plain(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(type(value).__name__)


def localization(config: configs.AdaMapConfig, *, cavs: int, frames: int) -> dict:
    """Per mode: every matched object's error (m) and every scan's localization time (ms)."""
    from adamap.perception.hybrid import MODES, HybridLocalizer
    from adamap.perception.scoring import score_frame
    from adamap.perception.timing import CLOCK, single_thread
    from adamap.world.source import background_of
    from adamap.world.sources import open_source

    single_thread()
    source = open_source(config.fleet.source, seed=config.town.seed, cavs=cavs, frames=frames, town=config.town,
                         lidar=config.lidar)
    background = background_of(source)
    cav_ids = list(source.cav_ids)[:cavs]
    localizers = {mode: {v: HybridLocalizer(dataclasses.replace(config.perception, mode=mode), rate_hz=source.rate_hz)
                         for v in cav_ids} for mode in MODES}
    out = {mode: {"errors_m": [], "time_ms": []} for mode in MODES}
    for index in range(min(frames, source.num_frames)):
        for vehicle_id in cav_ids:
            frame = source.frame(vehicle_id, index)
            for mode in MODES:
                result = localizers[mode][vehicle_id].step(frame, background=background)
                centers = np.array([o.center_m for o in result.objects]).reshape(-1, 3)
                out[mode]["errors_m"].extend(score_frame(frame, centers).errors_m.tolist())
                out[mode]["time_ms"].append(float(result.latency_ms))
    out["setup"] = {"cavs": len(cav_ids), "frames": frames, "clock": CLOCK}
    return out


def representation_params(*, with_emd: bool, weights: Path | None = None, holdout: Path | None = None) -> dict:
    """What the representation bench's result depends on: its EMD switch and the digests of the
    shipped weights and held-out sample, so that new weights are benched afresh."""
    from adamap.representation.bench import DEFAULT_HOLDOUT
    from adamap.representation.runtime import DEFAULT_WEIGHTS

    def digest(path: Path) -> str:
        return hashlib.sha1(Path(path).read_bytes()).hexdigest()[:16]

    return {"emd": with_emd, "weights": digest(weights or DEFAULT_WEIGHTS), "holdout": digest(holdout or DEFAULT_HOLDOUT)}


def representation(*, figure_path: Path, with_emd: bool = False) -> dict:
    """The held-out levels and baselines of the shipped VAE, and the RF 4 / 64 example figure."""
    from adamap.representation.bench import bench_representation

    result = bench_representation(with_emd=with_emd, figure=figure_path, threads=1)
    result["figure"] = str(Path(figure_path).name)
    return result
