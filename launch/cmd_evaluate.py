"""`adamap evaluate`: the paper's evaluation (baselines, ablations, sweeps) into results.json and report.html."""

from __future__ import annotations

import typer

from launch import common


def register(app: typer.Typer) -> None:
    app.command("evaluate")(evaluate)


def _position(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    try:
        x, y = (float(part) for part in text.split(","))
    except ValueError:
        raise typer.BadParameter(f"{text!r}: write X,Y in metres, e.g. 100,0", param_hint="--bs-position") from None
    return (x, y)


def evaluate(
    preset: str = typer.Option("quick", "--preset", help="quick (a few minutes, CI) or paper (150 CAVs x 60 frames; hours)."),
    out: str = typer.Option(..., "--out", help="Folder of the evaluation: runs/, results.json, report.html and its PNGs."),
    cavs: int = typer.Option(None, "--cavs", min=1, help="CAVs of the base point (the CAV sweep scales with it)."),
    frames: int = typer.Option(None, "--frames", min=1, help="Frames of every run."),
    bandwidth_khz: float = typer.Option(None, "--bandwidth-khz", min=1.0, help="Bandwidth per CAV at the base point, kHz (the sweep adds 1.5x)."),
    bs_position: str = typer.Option(None, "--bs-position", help="Base-station position X,Y in metres (the distance sweep moves it from here)."),
    seed: int = typer.Option(None, "--seed", help="Seed of the town, traffic and channel."),
    config: str = typer.Option(None, "--config", help="TOML file applied over the defaults before the preset's settings."),
    jobs: int = typer.Option(None, "--jobs", min=1, help="Fleets run side by side (default: the preset's; quick 2, paper 1)."),
    no_benches: bool = typer.Option(False, "--no-benches", help="Skip the localization and representation benches (Tables 1 and 2's held-out column)."),
) -> None:
    """Run every system and sweep of a preset (resuming complete runs), then write results.json and report.html."""
    from adamap.evaluation import PRESETS, Overrides
    from adamap.evaluation import evaluate as run_evaluation
    from launch.fleet import run_fleet

    if preset not in PRESETS:
        raise typer.BadParameter(f"{preset!r}: choose one of {', '.join(PRESETS)}", param_hint="--preset")
    overrides = Overrides(cavs=cavs, frames=frames, bandwidth_khz=bandwidth_khz, bs_position=_position(bs_position), seed=seed)
    result = run_evaluation(PRESETS[preset], out_dir=out, runner=run_fleet, overrides=overrides, base=common.load(config),
                            benches=not no_benches, jobs=jobs)
    typer.echo(f"{len(result.computed)} runs computed, {len(result.reused)} reused, {len(result.failed)} failed "
               f"in {result.wall_s:.0f} s")
    typer.echo(f"results: {result.results_path}\nreport: {result.report_path}")
    if result.failed:
        raise typer.Exit(code=1)
