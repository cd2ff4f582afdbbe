"""Everything `adamap train vae` writes: weights, metrics, config, held-out sample and profile D."""

from __future__ import annotations

import json
import re
from dataclasses import asdict
from pathlib import Path

import numpy as np

from adamap.config import LidarConfig, RepresentationConfig
from adamap.representation.bench import encoder_clouds, holdout_clouds
from adamap.representation.dataset import TownDatasetSpec, town_objects
from adamap.representation.evaluate import evaluate
from adamap.representation.profile import build_profile
from adamap.representation.runtime import Representation
from adamap.representation.scan import snapper
from adamap.representation.train import TrainResult, TrainSettings, checkpoint_record, evaluate_weights, run_split, train_vae


def train_release(
    *,
    out_dir: str | Path,
    spec: TownDatasetSpec = TownDatasetSpec(),
    settings: TrainSettings = TrainSettings(),
    config: RepresentationConfig = RepresentationConfig(),
    cache_dir: str | Path = "runs/cache",
    holdout_objects: int = 64,
    profile_objects: int = 64,
    command: str = "",
    evaluate_only: bool = False,
    resume: bool = False,
    shape=None,
    lidar: LidarConfig = LidarConfig(),
    log=print,
) -> TrainResult:
    """Build (or read the cached) town dataset, train, and write the files shipped in weights/.

    Besides `train_vae`'s files: holdout.npz (a sample of held-out objects, raw points) with its
    per-RF CD in metrics.json under "shipped_sample", and profile.npz (the profile dataset D).
    `shape` (a `ModelShape`; default its defaults at the config's points and RFs) sizes the model.
    With `config.snap_to_rays`, the sample's CD is also measured as the edge reconstructs it (on
    the rays of `lidar`, "shipped_sample_on_rays") and the profile holds those reconstructions.
    The sample's CDs are of float32 encoding and decoding; the profile's levels are encoded and
    decoded in `config.encode_dtype` and `config.decode_dtype`, whose times the control plane budgets.
    """
    objects = town_objects(spec, cache_dir=cache_dir, log=log)
    info = {**asdict(spec), "objects": len(objects), "vehicles": int(len(np.unique(objects.vehicle_keys)))}
    if evaluate_only:
        record = checkpoint_record(Path(out_dir))  # a run's own record; its log restarts the clock at every resume
        if record is not None:
            history, train_s, resumes = record["history"], record["elapsed_s"], record["resumes"]
        else:
            history = history_from_log(Path(out_dir) / "train.log")
            train_s = sum(line["elapsed_s"] for line in _last_per_rf(history)) if history else None
            resumes = []
        result = evaluate_weights(objects, out_dir=out_dir, settings=settings, config=config, dataset_info=info, train_s=train_s, history=history,
                                  resumes=resumes, log=log)
    else:
        result = train_vae(objects, out_dir=out_dir, settings=settings, config=config, shape=shape, dataset_info=info, resume=resume, log=log)
    _, test_idx = run_split(objects, settings)
    order = np.random.default_rng(settings.seed + 3).permutation(test_idx)
    rep = Representation.load(result.weights_path, threads=settings.threads)
    sample = objects.subset(np.sort(order[:holdout_objects]))
    sample.save(Path(out_dir) / "holdout.npz")
    clouds = holdout_clouds(sample, num_points=rep.num_points)
    result.metrics["shipped_sample"] = evaluate(rep, clouds, sample.sizes, precision="float16", with_emd=False)
    snap = snapper(sample.sizes, sample.lidar_from_box, lidar) if config.snap_to_rays else None
    if snap is not None:
        result.metrics["shipped_sample_on_rays"] = evaluate(rep, clouds, sample.sizes, precision="float16", with_emd=False, snap=snap)
    result.metrics_path.write_text(json.dumps(result.metrics, indent=2))
    log(f"held-out sample of {len(sample)} objects written")
    profiled = objects.subset(order[:profile_objects])
    profile_clouds = profiled.resampled(rep.num_points, rng=np.random.default_rng(settings.seed + 4))
    profile_snap = snapper(profiled.sizes, profiled.lidar_from_box, lidar) if config.snap_to_rays else None
    # the profile measures the levels as the vehicles encode and the edge decodes them (bfloat16 here)
    edge_rep = Representation.load(result.weights_path, threads=settings.threads, encode_dtype=config.encode_dtype,
                                   decode_dtype=config.decode_dtype)
    profile = build_profile(edge_rep, profile_clouds, profiled.sizes, profiled.num_points, beta=config.beta, snap=profile_snap,
                            own=encoder_clouds(profiled, profile_clouds))
    profile.save(Path(out_dir) / "profile.npz")
    log(f"profile of {len(profiled)} objects x {len(profile.levels)} levels written")
    if command:
        write_readme(out_dir, command=command)
    return result


_PROGRESS = re.compile(r"RF\s+(\d+) \[[# ]*\] (\d+)/(\d+) loss ([\d.]+) cd ([\d.]+) m emd ([\d.]+) m kl ([\d.]+) \| held-out cd ([\d.]+) m \| (\d+)s")


def history_from_log(path: Path) -> list[dict]:
    """The progress lines of a training log (what `train_stage` printed), as history records."""
    if not path.exists():
        return []
    names = ("rf", "step", "steps", "loss", "cd", "emd", "kl", "val_cd_m", "elapsed_s")
    history = []
    for match in _PROGRESS.finditer(path.read_text()):
        values = match.groups()
        history.append({name: (int(v) if name in ("rf", "step", "steps") else float(v)) for name, v in zip(names, values)})
    return history


def _last_per_rf(history: list[dict]) -> list[dict]:
    last = {}
    for line in history:
        last[line["rf"]] = line
    return list(last.values())


def write_readme(out_dir: str | Path, *, command: str) -> Path:
    """README.md beside the weights: the command that made them and their measured quality."""
    out_dir = Path(out_dir)
    metrics = json.loads((out_dir / "metrics.json").read_text())
    config = json.loads((out_dir / "train_config.json").read_text())
    dataset, settings = config["dataset"], config["settings"]
    lines = [
        "# Shipped weights of the representation module",
        "",
        "The VAE with early-exit tunnels (RF 4, 8, 16, 32, 64) as `adamap.representation.Representation.load()`",
        "reads it, with its profile dataset D (`profile.npz`) and a sample of held-out objects (`holdout.npz`).",
        "Every file here was written by:",
        "",
        "```",
        command,
        "```",
        "",
        f"Data: {dataset.get('objects')} object clouds of {dataset.get('vehicles')} vehicles cut from the built-in town "
        f"(seeds {dataset.get('seeds')}, {dataset.get('cavs')} CAVs, every {dataset.get('frame_step')}th of {dataset.get('frames')} frames, "
        f">= {dataset.get('min_points')} points); {int(settings['held_out'] * 100)} % of the vehicles held out.",
        "Training: " + (f"from the weights {settings['init']} (their training and held-out vehicles kept on their sides), " if settings.get("init") else "")
        + f"{settings['base_steps']} steps of the base stage, {settings['tunnel_steps']} per later tunnel, batch {settings['batch']}"
        + (f" on each of {settings['workers']} workers" if settings.get("workers", 1) > 1 else "")
        + f", {settings.get('schedule', 'cosine')} schedule, {metrics['train_s'] / 60:.1f} minutes on {settings['threads']} thread(s)"
        + (" per worker" if settings.get("workers", 1) > 1 else "")
        + (f", resumed {len(config['resumes'])} time(s) from its checkpoint" if config.get("resumes") else "") + ".",
        "",
        f"Quality on {metrics['objects']} held-out objects (vehicles never seen in training), float16 weights, float32 latents,",
        "true scale, from `metrics.json`:",
        "",
        "| RF | latent bytes (float16) | CD-L1 mean (m) | CD-L1 p95 (m) | EMD (m) | F@5cm | F@10cm |",
        "|---|---|---|---|---|---|---|",
    ]
    for rf, row in metrics["per_rf"].items():
        lines.append(
            f"| {rf} | {2 * 1024 // int(rf)} | {row['cd_l1_m_mean']:.4f} | {row['cd_l1_m_p95']:.4f} | {row['emd_m_mean']:.4f} | "
            f"{row['fscore_5cm']:.3f} | {row['fscore_10cm']:.3f} |"
        )
    sample = metrics.get("shipped_sample", {})
    if sample:
        lines += ["", "CD-L1 mean (m) of the shipped held-out sample through the float16 wire format (checked by "
                  "`tests/test_representation_shipped.py`): " + ", ".join(f"RF {rf} {row['cd_l1_m_mean']:.4f}" for rf, row in sample.items()) + "."]
    on_rays = metrics.get("shipped_sample_on_rays", {})
    if on_rays:
        lines += ["", "The same, as the edge reconstructs it (each decoded point moved onto the nearest ray of the LiDAR that "
                  "saw the object, `adamap/representation/scan.py`): " + ", ".join(f"RF {rf} {row['cd_l1_m_mean']:.4f}" for rf, row in on_rays.items()) + "."]
    path = out_dir / "README.md"
    path.write_text("\n".join(lines) + "\n")
    return path
