"""`adamap bench representation`: the VAE's levels beside general-purpose point-cloud codecs.

All figures are measured on held-out objects (vehicles never seen in training): by default the
sample shipped beside the weights. Baselines compress each object's raw points in true scale:
zstd on float32 xyz, zstd on int16 xyz quantised to 1 cm, and Draco at 1 cm.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch
import zstandard

from adamap.config import LidarConfig
from adamap.representation.codec import PRECISIONS, latent_size_bytes, quantize
from adamap.representation.dataset import ObjectClouds, load_objects, split_by_vehicle
from adamap.representation.frames import to_metric_box_frame
from adamap.representation.evaluate import EMD_POINTS
from adamap.representation.losses import cd_l1, emd_exact
from adamap.representation.runtime import WEIGHTS_DIR, Representation
from adamap.representation.scan import snapper

DEFAULT_HOLDOUT = WEIGHTS_DIR / "holdout.npz"
HOLDOUT_SEED = 2
"""Seed of the resampling of the shipped held-out sample to 1024 points."""
STEP_M = 0.01


def _raw_metric(objects: ObjectClouds, index: int) -> np.ndarray:
    return to_metric_box_frame(objects.raw(index), size=objects.sizes[index]).astype(np.float32)


def zstd_float32(points: np.ndarray) -> tuple[int, np.ndarray]:
    """Compressed size in bytes and the decoded points."""
    data = zstandard.ZstdCompressor(level=19).compress(points.astype("<f4").tobytes())
    return len(data), np.frombuffer(zstandard.ZstdDecompressor().decompress(data), "<f4").reshape(-1, 3)


def zstd_int16(points: np.ndarray, *, step_m: float = STEP_M) -> tuple[int, np.ndarray]:
    codes = np.round(points / step_m).astype("<i2")
    data = zstandard.ZstdCompressor(level=19).compress(codes.tobytes())
    decoded = np.frombuffer(zstandard.ZstdDecompressor().decompress(data), "<i2").reshape(-1, 3)
    return len(data), decoded.astype(np.float32) * step_m


def draco(points: np.ndarray, *, step_m: float = STEP_M) -> tuple[int, np.ndarray]:
    import DracoPy

    origin = points.min(axis=0)
    extent = float(max((points.max(axis=0) - origin).max(), step_m))
    bits = int(np.clip(np.ceil(np.log2(extent / step_m + 1)), 1, 30))
    data = DracoPy.encode(points, quantization_bits=bits, quantization_range=extent, quantization_origin=origin.tolist(), compression_level=10)
    return len(data), np.asarray(DracoPy.decode(data).points, np.float32).reshape(-1, 3)


BASELINES = {"zstd_float32": zstd_float32, "zstd_int16_1cm": zstd_int16, "draco_1cm": draco}


def bench_baselines(objects: ObjectClouds) -> dict:
    """Mean compression ratio, bytes and CD of each baseline over `objects`."""
    result = {}
    for name, codec in BASELINES.items():
        sizes, ratios, cds = [], [], []
        for i in range(len(objects)):
            points = _raw_metric(objects, i)
            size, decoded = codec(points)
            sizes.append(size)
            ratios.append(points.size * 4 / size)
            cds.append(cd_l1(points, decoded))
        result[name] = {"bytes_per_object": float(np.mean(sizes)), "compression_ratio_mean": float(np.mean(ratios)), "cd_m_mean": float(np.mean(cds))}
    return result


def bench_levels(rep: Representation, objects: ObjectClouds, clouds: np.ndarray, *, with_emd: bool = True, snap=None) -> dict:
    """Per level: CD (mean, p95) and EMD in metres, bytes, compression ratio, ms per object
    (`encode_ms_per_object` on what a vehicle encodes, `encoder_clouds`; `encode_1024_ms_per_object`
    on the clouds resampled to 1024 points).

    With `snap` (`scan.snapper`: the edge moves each decoded point onto its LiDAR's rays) the CD,
    EMD and decode time are those of the snapped reconstructions, what the edge uses;
    `decoder_cd_m_mean` and `decoder_cd_m_p95` are the decoder's output alone, `snap_ms_per_object`
    the snapping's share of the decode time."""
    result = {}
    rep.warm_up_encoding()  # bfloat16 kernels, built as the vehicles and the edge build them
    rep.warm_up_decoding(rows=(len(clouds),))
    raw_bytes = objects.num_points * 12
    truth_m = to_metric_box_frame(clouds, size=objects.sizes)
    for rf in rep.rfs:
        rfs = [rf] * len(clouds)
        rep.decode(rep.encode(clouds[:8], rfs[:8]), rfs[:8])
        start = time.perf_counter()
        latents = rep.encode(clouds, rfs)
        encode_1024_ms = (time.perf_counter() - start) * 1e3 / len(clouds)
        own = encoder_clouds(objects, clouds)
        start = time.perf_counter()
        rep.encode_points(own, rfs)
        encode_ms = (time.perf_counter() - start) * 1e3 / len(clouds)
        for precision in PRECISIONS:
            wire = list(quantize(np.stack(latents), precision=precision))
            start = time.perf_counter()
            recon = rep.decode(wire, rfs)
            decode_ms = (time.perf_counter() - start) * 1e3 / len(clouds)
            decoder_m = to_metric_box_frame(recon, size=objects.sizes)
            decoder_cd = np.array([cd_l1(truth_m[i], decoder_m[i]) for i in range(len(clouds))])
            snap_ms = 0.0
            if snap is not None:
                start = time.perf_counter()
                recon = snap(recon)
                snap_ms = (time.perf_counter() - start) * 1e3 / len(clouds)
            recon_m = to_metric_box_frame(recon, size=objects.sizes)
            cd = np.array([cd_l1(truth_m[i], recon_m[i]) for i in range(len(clouds))])
            cd_raw = np.array([cd_l1(_raw_metric(objects, i), recon_m[i]) for i in range(len(clouds))])
            rng = np.random.default_rng(0)
            emd = [emd_exact(truth_m[i], recon_m[i], points=EMD_POINTS, rng=rng) for i in range(len(clouds))] if with_emd else [np.nan]
            size = latent_size_bytes(rf, precision)
            result[f"rf{rf}_{precision}"] = {
                "rf": rf, "precision": precision,
                "cd_m_mean": float(cd.mean()), "cd_m_p95": float(np.percentile(cd, 95)),
                "cd_vs_raw_m_mean": float(cd_raw.mean()), "emd_m_mean": float(np.mean(emd)),
                "on_rays": snap is not None,
                "decoder_cd_m_mean": float(decoder_cd.mean()), "decoder_cd_m_p95": float(np.percentile(decoder_cd, 95)),
                "bytes_per_object": size, "compression_ratio_mean": float(np.mean(raw_bytes / size)),
                "encode_ms_per_object": encode_ms, "encode_1024_ms_per_object": encode_1024_ms,
                "decode_ms_per_object": decode_ms + snap_ms, "snap_ms_per_object": snap_ms,
            }
    return result


def encoder_clouds(objects: ObjectClouds, clouds: np.ndarray) -> list[np.ndarray]:
    """What a vehicle's encoder takes of each object (`ShapeEncoder.encoder_cloud`): its own
    points when it has at most 1024, else its resampled cloud (a random 1024 of them)."""
    limit = clouds.shape[1]
    return [objects.raw(i) if objects.num_points[i] <= limit else clouds[i] for i in range(len(objects))]


def holdout_clouds(objects: ObjectClouds, *, num_points: int = 1024) -> np.ndarray:
    """The held-out objects resampled to `num_points` with the fixed HOLDOUT_SEED."""
    return objects.resampled(num_points, rng=np.random.default_rng(HOLDOUT_SEED))


def held_out_split(cache: str | Path, *, weights: str | Path | None = None) -> ObjectClouds:
    """Every held-out object of a dataset cache (`adamap train vae --cache`), split by vehicle as
    the weights' `train_config.json` (beside them) records; ValueError for another dataset.

    Weights that list their vehicles take the objects of their held-out vehicles from any cache
    whose every vehicle they list (a dataset of some of their towns); older weights, from the
    dataset they were trained on alone."""
    config_path = (Path(weights).parent if weights else WEIGHTS_DIR) / "train_config.json"
    if not config_path.is_file():
        raise ValueError(f"no {config_path} beside the weights: it says how their dataset was split")
    config = json.loads(config_path.read_text())
    objects = load_objects(cache)
    dataset = config["dataset"]
    if "held_out_vehicles" in dataset:
        held_out = np.asarray(dataset["held_out_vehicles"], np.int64)
        known = np.concatenate([held_out, np.asarray(dataset["training_vehicles"], np.int64)])
        unknown = np.setdiff1d(objects.vehicle_keys, known)
        if len(unknown):
            raise ValueError(f"{cache} holds {len(unknown)} vehicles that the weights' split does not list: it is not a dataset of their towns")
        return objects.subset(np.flatnonzero(np.isin(objects.vehicle_keys, held_out)))
    if len(objects) != dataset["objects"]:
        raise ValueError(f"{cache} holds {len(objects)} objects; the weights were trained on a dataset of {dataset['objects']}")
    _, test = split_by_vehicle(objects, held_out=config["settings"]["held_out"], seed=config["settings"]["seed"])
    return objects.subset(test)


def bench_representation(*, weights: str | Path | None = None, holdout: str | Path | None = None, objects_max: int | None = None, with_emd: bool = True, figure: str | Path | None = None, threads: int = 1,
                         on_rays: bool = True, lidar: LidarConfig = LidarConfig(), held_out_of: str | Path | None = None,
                         encode_dtype: str = "auto", decode_dtype: str = "auto") -> dict:
    """Measure every level and the baselines on held-out objects (the first `objects_max` of
    them, if given): the sample at `holdout` (default the one shipped with the weights), or with
    `held_out_of` every held-out object of that dataset cache; optionally draw the figure.
    `on_rays`: measure the reconstructions as the edge makes them, on the rays of `lidar`
    (possible when the objects keep their LiDAR poses). `encode_dtype`, `decode_dtype`: what the
    encoder and the decoding side compute in (`runtime.DTYPES`; "auto" as the vehicles and the
    edge do by default)."""
    if holdout and held_out_of:
        raise ValueError("give either a held-out sample or a dataset cache to take the held-out split of, not both")
    torch.set_num_threads(threads)
    rep = Representation.load(weights, threads=threads, encode_dtype=encode_dtype, decode_dtype=decode_dtype)
    objects = held_out_split(held_out_of, weights=weights) if held_out_of else load_objects(holdout or DEFAULT_HOLDOUT)
    clouds = holdout_clouds(objects, num_points=rep.num_points)
    if objects_max is not None and objects_max < len(objects):
        keep = np.arange(objects_max)
        objects, clouds = objects.subset(keep), clouds[keep]
    snap = snapper(objects.sizes, objects.lidar_from_box, lidar) if on_rays else None
    result = {
        "objects": len(objects),
        "raw_points_mean": float(objects.num_points.mean()),
        "threads": threads,
        "encode_dtype": rep.encode_dtype,
        "decode_dtype": rep.decode_dtype,
        "on_rays": snap is not None,
        "levels": bench_levels(rep, objects, clouds, with_emd=with_emd, snap=snap),
        "baselines": bench_baselines(objects),
    }
    if figure:
        result["figure"] = str(draw_figure(rep, objects, clouds, path=figure, lidar=lidar if on_rays else None))
    return result


def draw_figure(rep: Representation, objects: ObjectClouds, clouds: np.ndarray, *, path: str | Path, rfs=(4, 64),
                lidar: LidarConfig | None = None) -> Path:
    """PNG of one object's input cloud beside its reconstructions at `rfs`, in metres (moved
    onto the rays of `lidar`, as the edge does, when given and the sample keeps its poses)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    index = int(np.argmax(objects.num_points))
    size = objects.sizes[index]
    panels = [("input", to_metric_box_frame(objects.raw(index), size=size))]
    for rf in rfs:
        recon = rep.decode(rep.encode(clouds[index : index + 1], [rf]), [rf])
        one = objects.subset(np.array([index]))
        snap = snapper(one.sizes, one.lidar_from_box, lidar) if lidar is not None else None
        recon = (snap(recon) if snap is not None else recon)[0]
        panels.append((f"RF {rf} ({latent_size_bytes(rf, 'float16')} B)", to_metric_box_frame(recon, size=size)))
    fig = plt.figure(figsize=(4 * len(panels), 4))
    for k, (title, points) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), k + 1, projection="3d")
        ax.scatter(points[:, 0], points[:, 1], points[:, 2], s=1, c=points[:, 2], cmap="viridis")
        ax.set_title(title)
        half = size / 2
        ax.set_xlim(-half[0], half[0]); ax.set_ylim(-half[0], half[0]); ax.set_zlim(-half[0], half[0])
        ax.view_init(elev=25, azim=-60)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
