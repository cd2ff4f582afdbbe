"""Stage-wise training of the VAE with early-exit tunnels (paper Sec. 3.2).

Stage 0 trains the base encoder, the outermost tunnel (RF 4) and the base decoder. Each later
stage freezes everything trained so far (batch norm included) and trains only the next tunnel's
tail and head. Loss = CD-L1 + beta * EMD + kl_weight * KL, the distances in metres (clouds
scaled back to their true size), EMD on a random `emd_points`-point subsample with an exact
assignment.

A run can stop and go on: every step draws its batch from its place in the run alone (seed,
worker, stage, step), and OUT/checkpoint.pt holds the float32 weights, the optimizer and the
history, so that `resume` takes the very steps an uninterrupted run takes. Several workers
(processes) can share a step on the CPU, their gradients averaged.
"""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import Executor, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from adamap.config import RepresentationConfig
from adamap.representation.dataset import TOWN_KEY, ObjectClouds, split_by_vehicle
from adamap.representation.evaluate import EMD_POINTS, evaluate
from adamap.representation.losses import chamfer_l1, emd_train, kl_divergence
from adamap.representation.model import ModelShape, TunnelVAE, grow_decoder, grows_decoder, set_stage
from adamap.representation.runtime import Representation, load_model, save_weights
from adamap.testing.ports import free_port


@dataclass
class TrainSettings:
    """How long and how hard to train; saved beside the weights."""

    base_steps: int = 500
    """Steps of stage 0 (base encoder, RF 4 tunnel, base decoder)."""
    tunnel_steps: int = 60
    """Steps of each later stage (one tunnel's tail and head)."""
    batch: int = 16
    """Objects per step and worker."""
    lr: float = 2e-3
    """Adam learning rate at the start of each stage (decaying to 5 % of it, see `schedule`). On
    300-step trials here 1e-3, 2e-3 and 4e-3 (with a 30-step warm-up) ended within 0.006 m of each other."""
    schedule: str = "cosine"
    """Learning-rate schedule of every stage: "cosine" (decay over the whole stage) or "wsd" (held
    at `lr`, then a cosine decay over the stage's last `decay_steps`): a run on "wsd" can be
    resumed with more steps as long as it has not begun to decay, so that a copy of its
    checkpoint resumed with `decay_steps` more steps shows what the run would reach if it
    stopped there."""
    decay_steps: int = 0
    """Steps over which the "wsd" schedule decays at the end of each stage (at most the stage;
    0: a fifth of the stage)."""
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
    """Torch threads (per worker), and above 1 as many threads solving the training EMD's
    assignments side by side (for an accelerator beside many cores, where they are the CPU's
    share of a step: an assignment of 128 points took about 2 ms here, 0.5 s for a batch of 256)."""
    workers: int = 1
    """Processes that train together, each on its own `batch` objects a step, their gradients
    averaged (torch.distributed over gloo on 127.0.0.1): `workers` x `batch` objects a step. On
    this 2-core machine two workers of batch 16 took 0.44 s a step, one alone 0.30 s: 1.36x the
    objects an hour (batch 32 in one worker took 0.74 s)."""
    device: str = "cpu"
    """Torch device the model trains on ("cpu", "cuda", "cuda:1"...); the exact EMD assignment
    and the metrics run on the CPU whatever it is, and the weights are written from the CPU."""
    log_every: int = 50
    """Steps between progress lines."""
    checkpoint_every: int = 250
    """Steps between checkpoints (OUT/checkpoint.pt, also written at the end of every stage),
    from which `resume` goes on."""
    init: str = ""
    """Weights (a vae.npz beside its train_config.json) that the run starts from instead of random
    ones: a fine-tune. Every vehicle they were trained on stays in training and every one they
    held out stays held out (`init_split`), so that the held-out split is still unseen; the rest
    of the dataset is split as usual. Empty: random initial weights."""


SCHEDULES = ("cosine", "wsd")


def check_settings(settings: TrainSettings) -> None:
    """ValueError naming what to fix in settings that no run could take (before any work)."""
    if settings.schedule not in SCHEDULES:
        raise ValueError(f"schedule {settings.schedule!r}: choose one of {', '.join(SCHEDULES)}")
    if settings.workers < 1:
        raise ValueError(f"workers must be at least 1, got {settings.workers}")
    try:
        kind = torch.device(settings.device).type
    except RuntimeError:
        raise ValueError(f"{settings.device!r} is not a torch device (cpu, cuda or cuda:N)") from None
    if kind == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {settings.device!r}: this torch sees no CUDA device (use --device cpu)")
    if settings.init and not Path(settings.init).is_file():
        raise ValueError(f"init {settings.init!r}: no such weights file (a vae.npz that adamap train vae wrote)")
    if settings.workers > 1 and kind != "cpu":
        raise ValueError("several workers train on the CPU only; on an accelerator raise --batch instead")


@dataclass
class TrainResult:
    """What `train_vae` wrote and measured."""

    weights_path: Path
    metrics_path: Path
    config_path: Path
    metrics: dict = field(default_factory=dict)


CHECKPOINT = "checkpoint.pt"

class ResumeError(ValueError):
    """A checkpoint that the asked-for settings would not have written."""


class InitError(ValueError):
    """Weights to start from (`TrainSettings.init`) that this run cannot take."""


PLAN_FIELDS = ("batch", "lr", "schedule", "emd_points", "emd_warmup", "held_out", "seed", "workers", "init")
"""Settings a resumed run must share with its checkpoint: they decide what every step does."""


def init_split(objects: ObjectClouds, settings: TrainSettings) -> tuple[np.ndarray, np.ndarray] | None:
    """(training, held-out) vehicle keys of the weights `settings.init` starts from; None without.

    From their train_config.json: its vehicle lists, or for weights written before it kept them,
    the split its settings make of its dataset, found in `objects` as the objects of its towns
    (which must then be exactly its dataset). InitError when neither tells."""
    if not settings.init:
        return None
    path = Path(settings.init).parent / "train_config.json"
    if not path.is_file():
        raise InitError(f"no {path} beside {settings.init}: it says which vehicles those weights were trained on")
    config = json.loads(path.read_text())
    dataset = config.get("dataset", {})
    if "training_vehicles" in dataset and "held_out_vehicles" in dataset:
        return np.asarray(dataset["training_vehicles"], np.int64), np.asarray(dataset["held_out_vehicles"], np.int64)
    seeds = dataset.get("seeds")
    theirs = np.flatnonzero(np.isin(objects.vehicle_keys // TOWN_KEY, seeds or []))
    if seeds is None or len(theirs) != dataset.get("objects"):
        raise InitError(f"{path} names no vehicles, and this dataset does not hold its dataset ({dataset.get('objects')} objects of "
                         f"towns {seeds}; found {len(theirs)}): build the dataset from the same town scans plus more towns")
    train, test = split_by_vehicle(objects.subset(theirs), held_out=config["settings"]["held_out"], seed=config["settings"]["seed"])
    keys = objects.vehicle_keys[theirs]
    return np.unique(keys[train]), np.unique(keys[test])


def run_split(objects: ObjectClouds, settings: TrainSettings) -> tuple[np.ndarray, np.ndarray]:
    """Indices of a run's training and held-out objects (`split_by_vehicle`, keeping the split
    of the weights it starts from)."""
    return split_by_vehicle(objects, held_out=settings.held_out, seed=settings.seed, prior=init_split(objects, settings))


def _batch(objects: ObjectClouds, indices: np.ndarray, *, rng, num_points: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Resampled clouds (B, N, 3), mirrored across the vehicle's length axis at random, and half-sizes (B, 1, 3)."""
    clouds = objects.resampled(num_points, rng=rng, indices=indices)
    mirror = rng.random(len(indices)) < 0.5
    clouds[mirror, :, 1] *= -1
    half = objects.sizes[indices][:, None, :] / 2
    return torch.from_numpy(clouds), torch.from_numpy(half.astype(np.float32))


def step_loss(model: TunnelVAE, clouds: torch.Tensor, half: torch.Tensor, *, rf: int, config: RepresentationConfig, emd_points: int, rng,
              with_emd: bool = True, pool: Executor | None = None) -> dict:
    """The training loss of one batch and its parts (tensors). The Chamfer neighbours come from a
    KD-tree on the CPU and from `torch.cdist` on an accelerator; `pool` solves the EMD assignments."""
    recon, mu, logvar = model(clouds, rf=rf)
    recon_m, clouds_m = recon * half, clouds * half
    cd = chamfer_l1(recon_m, clouds_m, search="kdtree" if clouds.device.type == "cpu" else "cdist").mean()
    emd = emd_train(recon_m, clouds_m, points=emd_points, rng=rng, pool=pool).mean() if with_emd else torch.zeros(())
    kl = kl_divergence(mu, logvar).mean()
    return {"loss": cd + config.beta * emd + config.kl_weight * kl, "cd": cd, "emd": emd, "kl": kl}


def lr_factor(step: int, steps: int, *, schedule: str = "cosine", decay_steps: int = 0) -> float:
    """Learning rate of optimizer step `step` (0-based) of a `steps`-step stage, as a share of the first."""
    if schedule == "cosine":
        progress = step / max(1, steps)
    elif schedule == "wsd":
        decay = max(1, min(decay_steps, steps) if decay_steps > 0 else round(steps / 5))
        progress = max(0, step - (steps - decay)) / decay
    else:
        raise ValueError(f"unknown schedule {schedule!r} ({' or '.join(SCHEDULES)})")
    return float(0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi * min(1.0, progress))))


def _stage_steps(settings: TrainSettings, tunnel: int) -> int:
    return settings.base_steps if tunnel == 0 else settings.tunnel_steps


def _step_rng(settings: TrainSettings, *, rank: int, tunnel: int, step: int) -> np.random.Generator:
    """The generator of one step's batch, EMD subsample and (through a torch seed) latent noise:
    drawn from the step's place in the run alone, so that a resumed run takes the same steps."""
    rng = np.random.default_rng([settings.seed, rank, tunnel, step])
    torch.manual_seed(int(rng.integers(2**62)))
    return rng


@torch.no_grad()
def _val_cd(model: TunnelVAE, clouds: torch.Tensor, half: torch.Tensor, *, rf: int) -> float:
    recon, _, _ = model(clouds, rf=rf, sample=False)
    return float(chamfer_l1(recon * half, clouds * half).mean())


@dataclass
class _Run:
    """One worker's share of a training run: its rank, what it trains and where it writes."""

    rank: int
    world: int
    objects: ObjectClouds
    train_idx: np.ndarray
    val: tuple
    out_dir: Path
    settings: TrainSettings
    config: RepresentationConfig
    log: object
    record: dict
    """What the checkpoint carries besides the weights: history, elapsed_s, resumes."""
    pool: Executor | None = None
    """Threads solving the EMD assignments (`settings.threads` > 1), else None: one by one."""

    @property
    def lead(self) -> bool:
        return self.rank == 0


def _average_gradients(params: list[torch.nn.Parameter], world: int) -> None:
    """Sum every worker's gradients of `params` and divide by the number of workers."""
    grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
    flat = torch._utils._flatten_dense_tensors(grads)
    torch.distributed.all_reduce(flat)
    flat /= world
    for param, part in zip(params, torch._utils._unflatten_dense_tensors(flat, grads)):
        param.grad = part.view_as(param)


def train_stage(model: TunnelVAE, run: _Run, *, tunnel: int, first_step: int = 1, optimizer_state: dict | None = None) -> None:
    """Train stage `tunnel` from step `first_step` to its last; progress lines go to run.record["history"]."""
    settings = run.settings
    steps = _stage_steps(settings, tunnel)
    rf = model.shape.rfs[tunnel]
    params = set_stage(model, tunnel)
    optimizer = torch.optim.Adam(params, lr=settings.lr)
    if optimizer_state is not None:
        optimizer.load_state_dict(optimizer_state)
    start, running = time.perf_counter(), []
    elapsed_before = run.record["elapsed_s"]
    device = next(model.parameters()).device
    for step in range(first_step, steps + 1):
        rng = _step_rng(settings, rank=run.rank, tunnel=tunnel, step=step)
        for group in optimizer.param_groups:
            group["lr"] = settings.lr * lr_factor(step - 1, steps, schedule=settings.schedule, decay_steps=settings.decay_steps)
        clouds, half = _batch(run.objects, rng.choice(run.train_idx, settings.batch), rng=rng, num_points=model.shape.num_points)
        clouds, half = clouds.to(device), half.to(device)
        with_emd = tunnel > 0 or step > settings.emd_warmup
        parts = step_loss(model, clouds, half, rf=rf, config=run.config, emd_points=settings.emd_points, rng=rng, with_emd=with_emd, pool=run.pool)
        optimizer.zero_grad()
        parts["loss"].backward()
        if run.world > 1:
            _average_gradients(params, run.world)
        optimizer.step()
        running.append({key: float(value.detach()) for key, value in parts.items()})
        run.record["elapsed_s"] = elapsed_before + time.perf_counter() - start
        if step % settings.log_every == 0 or step == steps:
            if run.lead:
                run.record["history"].append(_progress(model, run.val, running, rf=rf, step=step, steps=steps, first_step=first_step, start=start, log=run.log))
            running = []
        if run.lead and (step % settings.checkpoint_every == 0 or step == steps):
            _save_checkpoint(model, optimizer, run, tunnel=tunnel, step=step)


def _progress(model, val, running, *, rf, step, steps, first_step, start, log) -> dict:
    was_training = [m.training for m in model.modules()]
    model.eval()
    val_cd = _val_cd(model, *val, rf=rf)
    for module, mode in zip(model.modules(), was_training):
        module.training = mode
    elapsed = time.perf_counter() - start
    mean = {key: float(np.mean([r[key] for r in running])) for key in running[0]}
    line = {"rf": rf, "step": step, **mean, "val_cd_m": val_cd, "elapsed_s": elapsed}
    eta = elapsed / (step - first_step + 1) * (steps - step)
    bar = "#" * int(20 * step / steps)
    log(
        f"RF {rf:>2} [{bar:<20}] {step}/{steps} loss {mean['loss']:.4f} cd {mean['cd']:.4f} m "
        f"emd {mean['emd']:.3f} m kl {mean['kl']:.1f} | held-out cd {val_cd:.4f} m | {elapsed:.0f}s, eta {eta:.0f}s"
    )
    return line


def _save_checkpoint(model: TunnelVAE, optimizer, run: _Run, *, tunnel: int, step: int) -> Path:
    """OUT/checkpoint.pt after optimizer step `step` of stage `tunnel` (float32 state; written whole, then renamed)."""
    path = run.out_dir / CHECKPOINT
    partial = path.with_suffix(".pt.partial")
    torch.save({
        "tunnel": tunnel,
        "step": step,
        "model": {name: tensor.detach().cpu() for name, tensor in model.state_dict().items()},
        "optimizer": optimizer.state_dict(),
        "shape": asdict(model.shape),
        "settings": asdict(run.settings),
        "objects": len(run.objects),
        **run.record,
    }, partial)
    os.replace(partial, path)
    return path


def checkpoint_record(out_dir: Path) -> dict | None:
    """The record of the run in out_dir from its checkpoint (None without one): its progress
    `history`, `elapsed_s` of training over all its parts and the `resumes`."""
    path = Path(out_dir) / CHECKPOINT
    if not path.exists():
        return None
    state = torch.load(path, map_location="cpu", weights_only=True)
    return {"history": list(state["history"]), "elapsed_s": float(state["elapsed_s"]), "resumes": list(state.get("resumes", []))}


def _check_resume(state: dict, settings: TrainSettings, shape: ModelShape, objects: ObjectClouds) -> None:
    """Refuse a checkpoint that the settings would not have written; ResumeError says what differs."""
    if state["shape"] != asdict(shape):
        raise ResumeError(f"checkpoint's model shape {state['shape']} differs from the one asked for {asdict(shape)}")
    if state["objects"] != len(objects):
        raise ResumeError(f"checkpoint was trained on {state['objects']} objects, this dataset has {len(objects)}")
    saved = state["settings"]
    changed = [name for name in PLAN_FIELDS if saved[name] != getattr(settings, name)]
    if changed:
        raise ResumeError("resume with the checkpoint's settings: " + ", ".join(f"{name} {saved[name]!r} (asked {getattr(settings, name)!r})" for name in changed))
    tunnel, step = state["tunnel"], state["step"]
    old = TrainSettings(**{name: value for name, value in saved.items() if name in TrainSettings.__dataclass_fields__})
    for earlier in range(tunnel):
        if _stage_steps(old, earlier) != _stage_steps(settings, earlier):
            raise ResumeError(f"stage {earlier} ran {_stage_steps(old, earlier)} steps in the checkpoint; keep that length (asked {_stage_steps(settings, earlier)})")
    old_steps, new_steps = _stage_steps(old, tunnel), _stage_steps(settings, tunnel)
    if step > new_steps:
        raise ResumeError(f"checkpoint is at step {step} of stage {tunnel}, past the {new_steps} steps asked")
    used = [lr_factor(s, old_steps, schedule=old.schedule, decay_steps=old.decay_steps) for s in range(step)]
    planned = [lr_factor(s, new_steps, schedule=settings.schedule, decay_steps=settings.decay_steps) for s in range(step)]
    if not np.allclose(used, planned, rtol=0, atol=1e-12):
        raise ResumeError(
            f"stage {tunnel} ran {step} of {old_steps} steps on a {old.schedule} schedule whose learning rates a "
            f"{new_steps}-step plan would not have used; resume with {old_steps} steps (or, on the wsd schedule, "
            f"more steps before its decay has begun)"
        )


def _init_state(path: str, shape: ModelShape, *, seed: int = 0) -> dict:
    """The state dict of the weights at `path` (float16 on disk, float32 here), their base decoder
    grown to `shape`'s where that is larger (`grow_decoder`: the same outputs, new units to train);
    InitError when their model is otherwise not of `shape`."""
    model = load_model(path)
    if model.shape != shape:
        if not grows_decoder(model.shape, shape):
            raise InitError(f"{path} holds a model of shape {asdict(model.shape)}; the run asks for {asdict(shape)} "
                            "(only a wider or deeper --decoder can differ)")
        model = grow_decoder(model.float(), shape, seed=seed)
    return {name: tensor.float() if tensor.is_floating_point() else tensor for name, tensor in model.state_dict().items()}


def _train(rank: int, world: int, port: int, objects: ObjectClouds, out_dir: Path, settings: TrainSettings,
           config: RepresentationConfig, shape: ModelShape, resume: bool, log) -> dict:
    """One worker's training (rank 0 alone logs, checkpoints and writes the weights); the record."""
    if world > 1:
        torch.distributed.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world)
    try:
        torch.set_num_threads(settings.threads)
        torch.manual_seed(settings.seed)
        device = torch.device(settings.device)
        model = TunnelVAE(shape)
        if settings.init:
            model.load_state_dict(_init_state(settings.init, shape, seed=settings.seed))
        model = model.to(device)
        train_idx, test_idx = run_split(objects, settings)
        eval_idx = np.random.default_rng(settings.seed + 1).permutation(test_idx)[: settings.eval_objects]
        val_clouds, val_half = _batch(objects, eval_idx[:64], rng=np.random.default_rng(7), num_points=shape.num_points)
        record = {"history": [], "elapsed_s": 0.0, "resumes": []}
        first_tunnel, first_step, optimizer_state = 0, 1, None
        path = out_dir / CHECKPOINT
        if resume and path.exists():
            state = torch.load(path, map_location="cpu", weights_only=True)
            _check_resume(state, settings, shape, objects)
            model.load_state_dict(state["model"])
            record = {key: state[key] for key in record}
            first_tunnel, first_step, optimizer_state = state["tunnel"], state["step"] + 1, state["optimizer"]
            if first_step > _stage_steps(settings, first_tunnel):
                first_tunnel, first_step, optimizer_state = first_tunnel + 1, 1, None
            if first_tunnel < len(shape.rfs):  # a finished run resumed trains nothing: no resume to record
                record["resumes"].append({"tunnel": first_tunnel, "step": first_step, "elapsed_s": record["elapsed_s"]})
            if rank == 0:
                log(f"resuming {path}: stage {state['tunnel']} (RF {shape.rfs[state['tunnel']]}) after step {state['step']}, {record['elapsed_s']:.0f}s trained")
        elif resume and rank == 0:
            log(f"no checkpoint at {path}: starting afresh")
        pool = ThreadPoolExecutor(settings.threads) if settings.threads > 1 else None
        run = _Run(rank=rank, world=world, objects=objects, train_idx=train_idx, val=(val_clouds.to(device), val_half.to(device)),
                   out_dir=out_dir, settings=settings, config=config, log=log, record=record, pool=pool)
        try:
            for tunnel in range(first_tunnel, len(shape.rfs)):
                train_stage(model, run, tunnel=tunnel, first_step=first_step if tunnel == first_tunnel else 1,
                            optimizer_state=optimizer_state if tunnel == first_tunnel else None)
                if rank == 0:
                    save_weights(model, out_dir / "vae.npz")
                    log(f"checkpoint after RF {shape.rfs[tunnel]}: {out_dir / 'vae.npz'} ({record['elapsed_s']:.0f}s)")
        finally:
            if pool is not None:
                pool.shutdown()
        if world > 1:  # leave together: a worker that tore its group down while the lead still wrote its files aborted
            torch.distributed.barrier()
        return record
    finally:
        if world > 1:
            torch.distributed.destroy_process_group()


def train_vae(
    objects: ObjectClouds,
    *,
    out_dir: str | Path,
    settings: TrainSettings = TrainSettings(),
    config: RepresentationConfig = RepresentationConfig(),
    shape: ModelShape | None = None,
    dataset_info: dict | None = None,
    resume: bool = False,
    log=print,
) -> TrainResult:
    """Train a TunnelVAE on `objects` stage by stage; write vae.npz, metrics.json, train_config.json.

    vae.npz is also written after every stage (a file that `--evaluate-only` can score), and
    checkpoint.pt every `settings.checkpoint_every` steps: with `resume`, training goes on from
    it and takes the very steps an uninterrupted run takes. With `settings.workers` > 1 the
    workers are processes started with spawn; `log` must then pickle (print, typer.echo).

    The metrics are measured on held-out vehicles with the float16 weights as written.
    """
    check_settings(settings)
    torch.set_num_threads(settings.threads)
    shape = shape or ModelShape(num_points=config.num_points, rfs=tuple(config.rfs))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    train_idx, test_idx = run_split(objects, settings)
    if settings.init:
        _init_state(settings.init, shape)  # refused here, before any worker starts
        log(f"starting from {settings.init}: its training and held-out vehicles keep their sides")
    log(f"{len(train_idx)} training objects, {len(test_idx)} held-out ({len(np.unique(objects.vehicle_keys[test_idx]))} vehicles)")
    args = (settings.workers, free_port() if settings.workers > 1 else 0, objects, out_dir, settings, config, shape, resume, log)
    if settings.workers == 1:
        record = _train(0, *args)
    else:
        torch.multiprocessing.spawn(_train, args=args, nprocs=settings.workers, join=True)
        record = {key: value for key, value in torch.load(out_dir / CHECKPOINT, map_location="cpu", weights_only=True).items()
                  if key in ("history", "elapsed_s", "resumes")}
    weights_path = out_dir / "vae.npz"
    result = evaluate_weights(objects, out_dir=out_dir, settings=settings, config=config, dataset_info=dataset_info,
                              train_s=record["elapsed_s"], history=record["history"], resumes=record["resumes"], log=log)
    log(f"wrote {weights_path}, {result.metrics_path}, {result.config_path} after {record['elapsed_s']:.0f}s of training")
    return result


def evaluate_weights(objects: ObjectClouds, *, out_dir: str | Path, settings: TrainSettings, config: RepresentationConfig, dataset_info: dict | None, train_s: float | None, history: list, resumes: list | None = None, log=print) -> TrainResult:
    """Score out_dir/vae.npz (float16, as written) on the held-out split; write metrics.json and train_config.json."""
    out_dir = Path(out_dir)
    weights_path = out_dir / "vae.npz"
    rep = Representation(load_model(weights_path))
    train_idx, test_idx = run_split(objects, settings)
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
        "dataset": {**(dataset_info or {}), "training_vehicles": np.unique(objects.vehicle_keys[train_idx]).tolist(),
                    "held_out_vehicles": np.unique(objects.vehicle_keys[test_idx]).tolist()},
        "history": history,
        "resumes": resumes or [],
    }, indent=2))
    return TrainResult(weights_path=weights_path, metrics_path=metrics_path, config_path=config_path, metrics=metrics)
