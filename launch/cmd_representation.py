"""Commands of the representation module: `train vae` and `bench representation`."""

from __future__ import annotations

import json

import typer

from launch import common


def register(app: typer.Typer, bench: typer.Typer, train: typer.Typer) -> None:
    train.command("vae")(train_vae_command)
    bench.command("representation")(bench_representation_command)


def train_vae_command(
    steps: int = typer.Option(500, "--steps", min=1, help="Steps of the base stage (encoder, RF 4 tunnel, decoder)."),
    tunnel_steps: int = typer.Option(60, "--tunnel-steps", min=1, help="Steps of each later tunnel's stage."),
    batch: int = typer.Option(16, "--batch", min=2, help="Objects per step."),
    out: str = typer.Option("runs/vae", "--out", help="Folder for vae.npz, metrics.json, train_config.json, holdout.npz, profile.npz."),
    seeds: str = typer.Option("0,1", "--seeds", help="Town seeds whose scans make the dataset."),
    cavs: int = typer.Option(40, "--cavs", min=1, help="CAVs whose scans are used per town."),
    frames: int = typer.Option(60, "--frames", min=1, help="Frames per town."),
    frame_step: int = typer.Option(5, "--frame-step", min=1, help="Use every this many frame."),
    cache: str = typer.Option("runs/cache", "--cache", help="Folder of the cached object dataset (.npz)."),
    eval_objects: int = typer.Option(64, "--eval-objects", min=1, help="Held-out objects scored in metrics.json."),
    seed: int = typer.Option(0, "--seed", help="Seed of the split, batches and initial weights."),
    config: str = typer.Option(None, "--config", help="A TOML file to apply over the defaults."),
    evaluate_only: bool = typer.Option(False, "--evaluate-only", help="Keep OUT/vae.npz (and OUT/train.log) and only score it and write the other files."),
    lr: float = typer.Option(2e-3, "--lr", min=1e-7, help="Adam learning rate at the start of each stage."),
    schedule: str = typer.Option("cosine", "--schedule", help="Learning-rate schedule of each stage: cosine, or wsd (held, then a cosine decay over the last --decay-steps; resumable with more steps until it decays)."),
    decay_steps: int = typer.Option(0, "--decay-steps", min=0, help="Steps the wsd schedule decays over at the end of each stage (at most the stage; 0: a fifth of it)."),
    threads: int = typer.Option(1, "--threads", min=1, help="Torch threads per worker."),
    workers: int = typer.Option(1, "--workers", min=1, help="Processes training together on the CPU, each on --batch objects a step, gradients averaged."),
    resume: bool = typer.Option(False, "--resume", help="Go on from OUT/checkpoint.pt (written every --checkpoint-every steps) with the same settings; start afresh if there is none."),
    checkpoint_every: int = typer.Option(250, "--checkpoint-every", min=1, help="Steps between checkpoints."),
    device: str = typer.Option("cpu", "--device", help="Torch device to train on: cpu, cuda or cuda:N."),
    conv: str = typer.Option("64,128,256", "--conv", help="Widths of the PointNet encoder's per-point layers."),
    decoder: str = typer.Option("512", "--decoder", help="Widths of the base decoder's hidden layers."),
    tunnel_hidden: int = typer.Option(256, "--tunnel-hidden", min=0, help="Least hidden width of every tunnel's tail and head."),
    init: str = typer.Option("", "--init", help="Start from these weights (a vae.npz beside its train_config.json) instead of random ones: their training and held-out vehicles keep their sides. Their shape must be the run's, but for a wider or deeper --decoder, which they grow into (computing what they computed, its new units to train)."),
) -> None:
    """Train the VAE with early-exit tunnels stage by stage on town scans and write its files."""
    from adamap.representation.dataset import TownDatasetSpec
    from adamap.representation.model import ModelShape
    from adamap.representation.release import train_release
    from adamap.representation.train import InitError, ResumeError, TrainSettings, check_settings

    if decay_steps and schedule != "wsd":  # the settings take it and leave it unused; on the command line it is a slip
        raise typer.BadParameter("--decay-steps belongs to the wsd schedule: add --schedule wsd, or leave it out", param_hint="--decay-steps")
    resolved = common.load(config)
    spec = TownDatasetSpec(seeds=tuple(int(s) for s in seeds.split(",") if s.strip()), cavs=cavs, frames=frames, frame_step=frame_step)
    settings = TrainSettings(base_steps=steps, tunnel_steps=tunnel_steps, batch=batch, eval_objects=eval_objects, seed=seed,
                             lr=lr, schedule=schedule, decay_steps=decay_steps, threads=threads, workers=workers, device=device,
                             checkpoint_every=checkpoint_every, init=init)
    try:
        check_settings(settings)
    except ValueError as error:
        raise typer.BadParameter(str(error)) from None
    rep = resolved.representation
    shape = ModelShape(num_points=rep.num_points, rfs=tuple(rep.rfs), conv=_widths(conv, "--conv"),
                       decoder=_widths(decoder, "--decoder"), tunnel_hidden=tunnel_hidden)
    command = (
        f"adamap train vae --steps {steps} --tunnel-steps {tunnel_steps} --batch {batch} --out {out} --seeds {seeds} "
        f"--cavs {cavs} --frames {frames} --frame-step {frame_step} --cache {cache} --eval-objects {eval_objects} --seed {seed}"
        f" --lr {lr:g}" + (f" --schedule {schedule} --decay-steps {decay_steps}" if schedule != "cosine" else "")
        + f" --threads {threads}" + (f" --workers {workers}" if workers > 1 else "")
        + f" --device {device} --conv {conv} --decoder {decoder} --tunnel-hidden {tunnel_hidden}"
        + (f" --config {config}" if config else "") + (f" --init {init}" if init else "")
    )
    if evaluate_only:
        command = command.replace(" --evaluate-only", "")
        command = f"{command} > {out}/train.log  # trains and writes vae.npz\n{command} --evaluate-only  # scores it, writes the rest"
    try:
        result = train_release(out_dir=out, spec=spec, settings=settings, config=resolved.representation, cache_dir=cache, command=command,
                               evaluate_only=evaluate_only, resume=resume, shape=shape, lidar=resolved.lidar, log=typer.echo)
    except ResumeError as error:
        raise typer.BadParameter(f"{error} ({out}/checkpoint.pt)", param_hint="--resume") from None
    except InitError as error:
        raise typer.BadParameter(str(error), param_hint="--init") from None
    for rf, row in result.metrics["per_rf"].items():
        typer.echo(f"RF {rf:>2}: CD-L1 {row['cd_l1_m_mean']:.4f} m, EMD {row['emd_m_mean']:.4f} m, F@5cm {row['fscore_5cm']:.3f}, F@10cm {row['fscore_10cm']:.3f}")


def _widths(text: str, option: str) -> tuple[int, ...]:
    """Layer widths from "64,128,256"; a clear error for anything else."""
    try:
        widths = tuple(int(part) for part in text.split(",") if part.strip())
    except ValueError:
        widths = ()
    if not widths or min(widths) < 1:
        raise typer.BadParameter(f"{text!r}: give positive layer widths separated by commas, e.g. 64,128,256", param_hint=option)
    return widths


def bench_representation_command(
    json_out: bool = typer.Option(False, "--json", help="Print JSON."),
    figure: str = typer.Option(None, "--figure", help="Write a PNG of one object's input beside its RF 4 and RF 64 reconstructions."),
    weights: str = typer.Option(None, "--weights", help="Weights .npz; default the shipped ones."),
    holdout: str = typer.Option(None, "--holdout", help="Held-out objects .npz; default the sample shipped with the weights."),
    no_emd: bool = typer.Option(False, "--no-emd", help="Skip the exact EMD (the slow part)."),
    objects: int = typer.Option(None, "--objects", min=1, help="Use only the first this many held-out objects."),
    decoder_only: bool = typer.Option(False, "--decoder-only", help="Measure the decoder's output as it is, not moved onto the LiDAR's rays as the edge does."),
    held_out_of: str = typer.Option(None, "--held-out-of", help="A dataset cache (adamap train vae --cache): measure every held-out object of it, split as the weights' train_config.json says."),
    encode_dtype: str = typer.Option("auto", "--encode-dtype", help="What the encoder computes in: auto (as the vehicles: bfloat16 where the CPU has it natively), float32 or bfloat16."),
    decode_dtype: str = typer.Option("auto", "--decode-dtype", help="What the decoding side computes in: auto (as the edge: bfloat16 where the CPU has it natively), float32 or bfloat16."),
) -> None:
    """Every level (RF x precision) beside zstd and Draco, on held-out objects, one thread."""
    from adamap.representation.bench import bench_representation
    from adamap.representation.runtime import DTYPES

    for value, option in ((encode_dtype, "--encode-dtype"), (decode_dtype, "--decode-dtype")):
        if value not in DTYPES:
            raise typer.BadParameter(f"must be one of {', '.join(DTYPES)}, got {value!r}", param_hint=option)
    try:
        result = bench_representation(weights=weights, holdout=holdout, objects_max=objects, with_emd=not no_emd, figure=figure,
                                      on_rays=not decoder_only, held_out_of=held_out_of, encode_dtype=encode_dtype,
                                      decode_dtype=decode_dtype)
    except FileNotFoundError as error:
        raise typer.BadParameter(f"no such file: {error.filename}") from None
    except ValueError as error:
        raise typer.BadParameter(str(error), param_hint="--held-out-of" if held_out_of else "--holdout") from None
    if json_out:
        typer.echo(json.dumps(result, indent=2))
        return
    typer.echo(f"{result['objects']} held-out objects, {result['raw_points_mean']:.0f} raw points on average, {result['threads']} thread, encoding in {result['encode_dtype']}, decoding in {result['decode_dtype']}; "
               + ("reconstructions on the LiDAR's rays, as the edge makes them" if result["on_rays"] else "the decoder's output as it is"))
    typer.echo(f"{'level':<16}{'CD mean m':>10}{'CD p95 m':>10}{'EMD m':>9}{'bytes':>7}{'ratio':>8}{'enc ms':>8}{'dec ms':>8}{'decoder CD':>11}")
    for name, row in result["levels"].items():
        typer.echo(
            f"{name:<16}{row['cd_m_mean']:>10.4f}{row['cd_m_p95']:>10.4f}{row['emd_m_mean']:>9.4f}{row['bytes_per_object']:>7}"
            f"{row['compression_ratio_mean']:>8.1f}{row['encode_ms_per_object']:>8.3f}{row['decode_ms_per_object']:>8.3f}"
            f"{row['decoder_cd_m_mean']:>11.4f}"
        )
    for name, row in result["baselines"].items():
        typer.echo(f"{name:<16}{row['cd_m_mean']:>10.4f}{'':>19}{row['bytes_per_object']:>7.0f}{row['compression_ratio_mean']:>8.2f}")
    if figure:
        typer.echo(f"figure: {result['figure']}")
