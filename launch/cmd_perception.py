"""Commands of perception: `adamap bench localization` (paper Table 1)."""

from __future__ import annotations

import json

import typer

SOURCES = ("town", "boxes")


def register(app: typer.Typer, bench: typer.Typer) -> None:
    bench.command("localization")(bench_localization_command)


def bench_localization_command(
    source: str = typer.Option("town", "--source", help="Sensor source: town (the built-in town) or boxes (box vehicles on flat ground)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the source's layout and traffic."),
    cavs: int = typer.Option(20, "--cavs", help="CAVs whose scans are localized (the first ones of the source)."),
    frames: int = typer.Option(50, "--frames", help="Frames per CAV."),
    no_background: bool = typer.Option(False, "--no-background", help="Ignore the source's HD map: remove the ground by height."),
    config: str = typer.Option(None, "--config", help="A TOML file to apply over the defaults."),
    json_out: bool = typer.Option(False, "--json", help="Print JSON."),
) -> None:
    """Localize every scan by detection, tracking and hybrid; print error, time, recall, precision."""
    from adamap.perception.timing import single_thread

    single_thread()
    from adamap.perception.bench import bench_localization
    from launch import common

    if source not in SOURCES:
        raise typer.BadParameter(f"{source!r} is not a source: use one of {', '.join(SOURCES)}", param_hint="--source")
    if cavs < 1:
        raise typer.BadParameter(f"{cavs}: give at least 1 CAV", param_hint="--cavs")
    if frames < 2:
        raise typer.BadParameter(f"{frames}: give at least 2 frames (tracking needs a second one)", param_hint="--frames")
    resolved = common.load(config)
    sensors = _open(source, seed=seed, cavs=cavs, frames=frames)
    result = bench_localization(
        sensors, cavs=cavs, frames=frames, config=resolved.perception, use_background=not no_background
    )
    typer.echo(json.dumps(result, indent=2) if json_out else _table(result))


def _open(source: str, *, seed: int, cavs: int, frames: int):
    if source == "boxes":
        from adamap.perception.synthetic import BoxWorldSource

        return BoxWorldSource(seed=seed, vehicles=max(40, cavs), cavs=cavs, frames=frames, channels=64, azimuth_steps=2048)
    from adamap.world.sources import open_source

    return open_source(source, seed=seed, cavs=cavs, frames=frames)


def _table(result: dict) -> str:
    columns = ("loc_error_m_mean", "loc_error_m_p95", "time_ms_mean", "time_ms_p99", "recall", "recall_50pts", "precision", "tracking_share")
    lines = ["mode       " + "  ".join(f"{c:>16}" for c in columns)]
    for mode in ("tracking", "detection", "hybrid"):
        lines.append(f"{mode:<10} " + "  ".join(f"{result[mode][c]:>16.3f}" for c in columns))
    if "tracker_only" in result:
        lines.append("tracker alone (predict, associate, update): " + json.dumps(result["tracker_only"]))
    lines.append("setup: " + json.dumps(result["setup"]))
    return "\n".join(lines)
