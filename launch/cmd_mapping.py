"""Commands of the mapping part: the edge benchmark."""

from __future__ import annotations

import json

import typer


def register(app: typer.Typer, bench: typer.Typer) -> None:
    bench.command("edge")(bench_edge_command)


def bench_edge_command(
    cavs: int = typer.Option(150, "--cavs", min=1, help="CAVs reporting each frame."),
    frames: int = typer.Option(20, "--frames", min=1, help="Frames to run."),
    vehicles: int = typer.Option(None, "--vehicles", min=2, help="Vehicles in the town (default: the town's)."),
    per_cav: int = typer.Option(15, "--per-cav", min=1, help="Most objects each CAV reports (those within 50 m)."),
    seed: int = typer.Option(0, "--seed", help="Town and noise seed."),
    arrival_spread_ms: float = typer.Option(0.0, "--arrival-spread-ms", min=0.0,
                                            help="Uplink delays uniform in [5, 5 + this] ms (0: one batch a frame)."),
    shapes: str = typer.Option("vae", "--shapes", help="vae: decode the latents; surface: fuse the encoded box "
                                                       "surfaces instead (downlink sizes with untrained weights)."),
    weights: str = typer.Option(None, "--weights", help="VAE weights (.npz); default: shipped, else untrained."),
    config: str = typer.Option(None, "--config", help="A TOML file to apply over the defaults."),
    json_out: bool = typer.Option(False, "--json", help="Print JSON."),
) -> None:
    """Edge time per frame (p50/p99 ms: decode, match, fuse, publish) for the reports of a town fleet."""
    import os

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from adamap.mapping.bench import bench_edge
    from launch import common

    if shapes not in ("vae", "surface"):
        raise typer.BadParameter("expected vae or surface", param_hint="--shapes")
    result = bench_edge(cavs=cavs, frames=frames, vehicles=vehicles, per_cav=per_cav, seed=seed,
                        arrival_spread_ms=arrival_spread_ms, shapes=shapes, weights=weights, config=common.load(config))
    if json_out:
        typer.echo(json.dumps(result))
        return
    typer.echo(f"{result['cavs']} CAVs, {result['descriptors_per_frame']:.0f} descriptors per frame "
               f"({result['shapes_decoded_per_frame']:.0f} shapes decoded), {result['frames']} frames, "
               f"{result['batches_per_frame']:.1f} batches a frame ({result['input']} input, {result['shapes']} shapes, "
               f"weights {result['weights']}, {result['clock']} clock)")
    for part in ("all_frames", "after_first_frame"):
        figures = result[part]
        typer.echo(f"{part}: " + ", ".join(f"{name} p50 {v['p50']:.1f} p99 {v['p99']:.1f}"
                                           for name, v in figures.items() if isinstance(v, dict)))
    typer.echo(f"update bytes mean: {result['update_bytes_mean']}, max: {result['update_bytes_max']}")
    quality = result["quality_last_frame"]
    typer.echo(f"completeness {quality['completeness']:.3f}, position error mean {quality['position_error_mean_m']:.3f} m, "
               f"identity switches {quality['identity_switches_total']}")
    typer.echo(f"reuse: {result['reuse']}")
