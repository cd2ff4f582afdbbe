"""Commands of the mapping part: the edge benchmark."""

from __future__ import annotations

import json

import typer


def register(app: typer.Typer, bench: typer.Typer) -> None:
    bench.command("edge")(bench_edge_command)


def bench_edge_command(
    cavs: int = typer.Option(150, "--cavs", min=1, help="CAVs reporting each frame."),
    frames: int = typer.Option(20, "--frames", min=1, help="Frames to run."),
    vehicles: int = typer.Option(300, "--vehicles", min=2, help="Vehicles in the synthetic scene."),
    per_cav: int = typer.Option(15, "--per-cav", min=1, help="Objects each CAV reports."),
    config: str = typer.Option(None, "--config", help="A TOML file to apply over the defaults."),
    json_out: bool = typer.Option(False, "--json", help="Print JSON."),
) -> None:
    """Edge time per frame (p50/p99 ms: decode, match, fuse, publish) for the reports of many CAVs."""
    import os

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from adamap.mapping.bench import bench_edge
    from launch import common

    result = bench_edge(cavs=cavs, frames=frames, vehicles=vehicles, per_cav=per_cav, config=common.load(config).mapping)
    if json_out:
        typer.echo(json.dumps(result))
        return
    typer.echo(f"{result['cavs']} CAVs, {result['descriptors_per_frame']:.0f} descriptors and "
               f"{result['objects_per_frame']:.0f} objects per frame, {result['frames']} frames ({result['input']} input, "
               f"{result['clock']} clock)")
    typer.echo(f"decode_ms: {result['decode_ms']} ({result['decode_note']})")
    for part in ("all_frames", "after_first_frame"):
        figures = result[part]
        typer.echo(f"{part}: " + ", ".join(f"{name} p50 {v['p50']:.1f} p99 {v['p99']:.1f}"
                                           for name, v in figures.items() if isinstance(v, dict)))
    typer.echo(f"update bytes mean: {result['update_bytes_mean']}")
    quality = result["quality_last_frame"]
    typer.echo(f"completeness {quality['completeness']:.3f}, position error mean {quality['position_error_mean_m']:.3f} m, "
               f"identity switches {quality['identity_switches_total']}")
    typer.echo(f"reuse: {result['reuse']}")
