"""Stage-wise training of the VAE with early-exit tunnels (paper Sec. 3.2).

Stage 0 trains the base encoder, the outermost tunnel (RF 4) and the base decoder. Each later
stage freezes everything trained so far (batch norm included) and trains only the next tunnel's
tail and head. Loss = CD-L1 + beta * EMD + kl_weight * KL, the distances in metres (clouds
scaled back to their true size), EMD on a random 256-point subsample with an exact assignment.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from adamap.config import RepresentationConfig
from adamap.representation.dataset import ObjectClouds, split_by_vehicle
from adamap.representation.evaluate import EMD_POINTS, evaluate
from adamap.representation.losses import chamfer_l1, emd_train, kl_divergence
from adamap.representation.model import ModelShape, TunnelVAE, set_stage
from adamap.representation.runtime import Representation, load_model, save_weights


@dataclass
class TrainSettings:
    """How long and how hard to train; saved beside the weights."""

    base_steps: int = 500
    """Steps of stage 0 (base encoder, RF 4 tunnel, base decoder)."""
    tunnel_steps: int = 60
    """Steps of each later stage (one tunnel's tail and head)."""
    batch: int = 16
    """Objects per step."""
    lr: float = 2e-3
    """Adam learning rate at the start of each stage (cosine decay to 5 % of it). On 300-step
    trials here 1e-3, 2e-3 and 4e-3 (with a 30-step warm-up) ended within 0.006 m of each other."""
    emd_points: int = 128
    """Points of the random subsample on which the training EMD term is solved (exact assignment).

    256 costs 2.6 s per batch of 32 on this shared CPU while the reconstructions are still
    collapsed (near-tied costs); 128 is about 8x cheaper, and beta = 1e-4 weighs the term lightly."""
    emd_warmup: int = 100
    """First steps of the base stage without the EMD term (its assignment is slowest and least
    informative while the decoder still outputs a collapsed cloud)."""
    held_out: float = 0.2
    """Share of the vehicles held out for evaluation."""
    eval_objects: int = 64
    """Held-out objects scored in the metrics file (exact EMD on all points is the slow part)."""
    seed: int = 0
    """Seed of the split, the batches and the initial weights."""
    threads: int = 1
    """Torch threads."""
    device: str = "cpu"
    """Torch device the model trains on ("cpu", "cuda", "cuda:1"...); the exact EMD assignment
    and the metrics run on the CPU whatever it is, and the weights are written from the CPU."""
    log_every: int = 50
    """Steps between progress lines."""


@dataclass
class TrainResult:
    """What `train_vae` wrote and measured."""

    weights_path: Path
    metrics_path: Path
    config_path: Path
    metrics: dict = field(default_factory=dict)


def _batch(objects: ObjectClouds, indices: np.ndarray, *, rng, num_points: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Resampled clouds (B, N, 3), mirrored across the vehicle's length axis at random, and half-sizes (B, 1, 3)."""
    clouds = objects.resampled(num_points, rng=rng, indices=indices)
    mirror = rng.random(len(indices)) < 0.5
    clouds[mirror, :, 1] *= -1
    half = objects.sizes[indices][:, None, :] / 2
    return torch.from_numpy(clouds), torch.from_numpy(half.astype(np.float32))


def step_loss(model: TunnelVAE, clouds: torch.Tensor, half: torch.Tensor, *, rf: int, config: RepresentationConfig, emd_points: int, rng, with_emd: bool = True) -> dict:
    """The training loss of one batch and its parts (tensors). The Chamfer neighbours come from a
    KD-tree on the CPU and from `torch.cdist` on an accelerator."""
    recon, mu, logvar = model(clouds, rf=rf)
    recon_m, clouds_m = recon * half, clouds * half
    cd = chamfer_l1(recon_m, clouds_m, search="kdtree" if clouds.device.type == "cpu" else "cdist").mean()
    emd = emd_train(recon_m, clouds_m, points=emd_points, rng=rng).mean() if with_emd else torch.zeros(())
    kl = kl_divergence(mu, logvar).mean()
    return {"loss": cd + config.beta * emd + config.kl_weight * kl, "cd": cd, "emd": emd, "kl": kl}


def _cosine(step: int, steps: int) -> float:
    return 0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi * step / max(1, steps)))


@torch.no_grad()
def _val_cd(model: TunnelVAE, clouds: torch.Tensor, half: torch.Tensor, *, rf: int) -> float:
    recon, _, _ = model(clouds, rf=rf, sample=False)
    return float(chamfer_l1(recon * half, clouds * half).mean())


def train_stage(model, objects, train_idx, val, *, tunnel, steps, settings, config, rng, log) -> list[dict]:
    """Train stage `tunnel` for `steps` steps; the history of progress lines."""
    rf = model.shape.rfs[tunnel]
    params = set_stage(model, tunnel)
    optimizer = torch.optim.Adam(params, lr=settings.lr)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: _cosine(s, steps))
    history, start, running = [], time.perf_counter(), []
    device = next(model.parameters()).device
    for step in range(1, steps + 1):
        clouds, half = _batch(objects, rng.choice(train_idx, settings.batch), rng=rng, num_points=model.shape.num_points)
        clouds, half = clouds.to(device), half.to(device)
        with_emd = tunnel > 0 or step > settings.emd_warmup
        parts = step_loss(model, clouds, half, rf=rf, config=config, emd_points=settings.emd_points, rng=rng, with_emd=with_emd)
        optimizer.zero_grad()
        parts["loss"].backward()
        optimizer.step()
        scheduler.step()
        running.append({key: float(value.detach()) for key, value in parts.items()})
        if step % settings.log_every == 0 or step == steps:
            history.append(_progress(model, val, running, rf=rf, step=step, steps=steps, start=start, log=log))
            running = []
    return history


def _progress(model, val, running, *, rf, step, steps, start, log) -> dict:
    was_training = [m.training for m in model.modules()]
    model.eval()
    val_cd = _val_cd(model, *val, rf=rf)
    for module, mode in zip(model.modules(), was_training):
        module.training = mode
    elapsed = time.perf_counter() - start
    mean = {key: float(np.mean([r[key] for r in running])) for key in running[0]}
    line = {"rf": rf, "step": step, **mean, "val_cd_m": val_cd, "elapsed_s": elapsed}
    eta = elapsed / step * (steps - step)
    bar = "#" * int(20 * step / steps)
    log(
        f"RF {rf:>2} [{bar:<20}] {step}/{steps} loss {mean['loss']:.4f} cd {mean['cd']:.4f} m "
        f"emd {mean['emd']:.3f} m kl {mean['kl']:.1f} | held-out cd {val_cd:.4f} m | {elapsed:.0f}s, eta {eta:.0f}s"
    )
    return line


def train_vae(
    objects: ObjectClouds,
    *,
    out_dir: str | Path,
    settings: TrainSettings = TrainSettings(),
    config: RepresentationConfig = RepresentationConfig(),
    shape: ModelShape | None = None,
    dataset_info: dict | None = None,
    log=print,
) -> TrainResult:
    """Train a TunnelVAE on `objects` stage by stage; write vae.npz, metrics.json, train_config.json.

    vae.npz is also written after every stage (a checkpoint that `--evaluate-only` can score).

    The metrics are measured on held-out vehicles with the float16 weights as written.
    """
    torch.set_num_threads(settings.threads)
    torch.manual_seed(settings.seed)
    rng = np.random.default_rng(settings.seed)
    shape = shape or ModelShape(num_points=config.num_points, rfs=tuple(config.rfs))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    train_idx, test_idx = split_by_vehicle(objects, held_out=settings.held_out, seed=settings.seed)
    log(f"{len(train_idx)} training objects, {len(test_idx)} held-out ({len(np.unique(objects.vehicle_keys[test_idx]))} vehicles)")
    eval_idx = np.random.default_rng(settings.seed + 1).permutation(test_idx)[: settings.eval_objects]
    val_clouds, val_half = _batch(objects, eval_idx[:64], rng=np.random.default_rng(7), num_points=shape.num_points)
    device = torch.device(settings.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {settings.device!r}: this torch sees no CUDA device (use --device cpu)")
    model = TunnelVAE(shape).to(device)
    val = (val_clouds.to(device), val_half.to(device))
    history, start = [], time.perf_counter()
    for tunnel in range(len(shape.rfs)):
        steps = settings.base_steps if tunnel == 0 else settings.tunnel_steps
        history += train_stage(model, objects, train_idx, val, tunnel=tunnel, steps=steps, settings=settings, config=config, rng=rng, log=log)
        save_weights(model, out_dir / "vae.npz")
        log(f"checkpoint after RF {shape.rfs[tunnel]}: {out_dir / 'vae.npz'} ({time.perf_counter() - start:.0f}s)")
    train_s = time.perf_counter() - start
    weights_path = save_weights(model, out_dir / "vae.npz")
    result = evaluate_weights(objects, out_dir=out_dir, settings=settings, config=config, dataset_info=dataset_info, train_s=train_s, history=history, log=log)
    log(f"wrote {weights_path}, {result.metrics_path}, {result.config_path} after {train_s:.0f}s of training")
    return result


def evaluate_weights(objects: ObjectClouds, *, out_dir: str | Path, settings: TrainSettings, config: RepresentationConfig, dataset_info: dict | None, train_s: float | None, history: list, log=print) -> TrainResult:
    """Score out_dir/vae.npz (float16, as written) on the held-out split; write metrics.json and train_config.json."""
    out_dir = Path(out_dir)
    weights_path = out_dir / "vae.npz"
    rep = Representation(load_model(weights_path))
    _, test_idx = split_by_vehicle(objects, held_out=settings.held_out, seed=settings.seed)
    eval_idx = np.random.default_rng(settings.seed + 1).permutation(test_idx)[: settings.eval_objects]
    eval_clouds = objects.resampled(rep.num_points, rng=np.random.default_rng(settings.seed + 2), indices=eval_idx)
    log(f"scoring {len(eval_idx)} held-out objects")
    metrics = {
        "split": "held-out vehicles",
        "objects": int(len(eval_idx)),
        "train_s": train_s,
        "emd_points": EMD_POINTS,
        "per_rf": evaluate(rep, eval_clouds, objects.sizes[eval_idx]),
    }
    metrics_path = out_dir / "metrics.json"
    metrics_path.write_text(json.dumps(metrics, indent=2))
    config_path = out_dir / "train_config.json"
    config_path.write_text(json.dumps({
        "settings": asdict(settings),
        "representation": {key: list(value) if isinstance(value, tuple) else value for key, value in asdict(config).items()},
        "shape": asdict(rep.model.shape),
        "dataset": dataset_info or {},
        "history": history,
    }, indent=2))
    return TrainResult(weights_path=weights_path, metrics_path=metrics_path, config_path=config_path, metrics=metrics)
