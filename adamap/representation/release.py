"""Everything `adamap train vae` writes: weights, metrics, config, held-out sample and profile D."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from adamap.config import RepresentationConfig
from adamap.representation.bench import holdout_clouds
from adamap.representation.dataset import TownDatasetSpec, split_by_vehicle, town_objects
from adamap.representation.evaluate import evaluate
from adamap.representation.profile import build_profile
from adamap.representation.runtime import Representation
from adamap.representation.train import TrainResult, TrainSettings, train_vae


def train_release(
    *,
    out_dir: str | Path,
    spec: TownDatasetSpec = TownDatasetSpec(),
    settings: TrainSettings = TrainSettings(),
    config: RepresentationConfig = RepresentationConfig(),
    cache_dir: str | Path = "runs/cache",
    holdout_objects: int = 96,
    profile_objects: int = 256,
    log=print,
) -> TrainResult:
    """Build (or read the cached) town dataset, train, and write the files shipped in weights/.

    Besides `train_vae`'s files: holdout.npz (a sample of held-out objects, raw points) with its
    per-RF CD in metrics.json under "shipped_sample", and profile.npz (the profile dataset D).
    """
    objects = town_objects(spec, cache_dir=cache_dir, log=log)
    info = {**asdict(spec), "objects": len(objects), "vehicles": int(len(np.unique(objects.vehicle_keys)))}
    result = train_vae(objects, out_dir=out_dir, settings=settings, config=config, dataset_info=info, log=log)
    _, test_idx = split_by_vehicle(objects, held_out=settings.held_out, seed=settings.seed)
    order = np.random.default_rng(settings.seed + 3).permutation(test_idx)
    rep = Representation.load(result.weights_path, threads=settings.threads)
    sample = objects.subset(np.sort(order[:holdout_objects]))
    sample.save(Path(out_dir) / "holdout.npz")
    clouds = holdout_clouds(sample, num_points=rep.num_points)
    result.metrics["shipped_sample"] = evaluate(rep, clouds, sample.sizes, precision="float16", with_emd=False)
    result.metrics_path.write_text(json.dumps(result.metrics, indent=2))
    log(f"held-out sample of {len(sample)} objects written")
    profiled = objects.subset(order[:profile_objects])
    profile_clouds = profiled.resampled(rep.num_points, rng=np.random.default_rng(settings.seed + 4))
    profile = build_profile(rep, profile_clouds, profiled.sizes, profiled.num_points, beta=config.beta)
    profile.save(Path(out_dir) / "profile.npz")
    log(f"profile of {len(profiled)} objects x {len(profile.levels)} levels written")
    return result
