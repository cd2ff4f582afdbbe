"""CLI of the control plane: `adamap bench control` and `adamap policies` (the bench itself in `control_bench`)."""

from __future__ import annotations

import json

import typer


def register(app: typer.Typer, bench: typer.Typer) -> None:
    """Add `policies` to `app` and `control` to `bench`."""
    app.command("policies")(policies)
    bench.command("control")(bench_control)


def policies() -> None:
    """List the policies a vehicle can run, one line each."""
    from adamap.policies import POLICIES, describe

    for name in POLICIES:
        typer.echo(f"{name:14s} {describe(name)}")


def bench_control(
    json_output: bool = typer.Option(False, "--json", help="Print the figures as JSON."),
    objects: int = typer.Option(40, help="Most detected objects per CAV scene."),
    trials: int = typer.Option(200, help="CAV scenes to decide."),
    vehicles: int = typer.Option(150, help="Vehicles in the town (the first 150 are CAVs); more make denser scenes."),
    seed: int = typer.Option(0, help="Seed of the town and of the scenes."),
    scene: str = typer.Option("town", help="town: the built-in town's traffic (default); grid: a synthetic grid town whose --vehicles sets the density."),
) -> None:
    """Decision time of selection and RF optimisation for CAV scenes of a 150-CAV town."""
    if scene not in ("town", "grid"):
        raise typer.BadParameter(f"{scene!r}: choose town or grid", param_hint="--scene")
    from launch.control_bench import measure_decisions

    figures = measure_decisions(objects=objects, trials=trials, vehicles=vehicles, seed=seed, scene=scene)
    if json_output:
        typer.echo(json.dumps(figures, indent=2))
        return
    typer.echo(f"{figures['trials']} scenes, {figures['scene']}, {figures['profile']}, up to {objects} objects (mean {figures['mean_objects']:.1f}, mean selected {figures['mean_selected']:.1f})")
    for part in ("select", "optimise", "total"):
        row = figures[part]
        typer.echo(f"{part:9s} wall p50 {row['wall_p50_ms']:.2f} ms  p99 {row['wall_p99_ms']:.2f} ms   thread-cpu p50 {row['cpu_p50_ms']:.2f} ms  p99 {row['cpu_p99_ms']:.2f} ms")
