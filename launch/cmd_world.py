"""Commands of the sensor sources: `adamap scenario preview|info|export` and `adamap bench lidar`."""

from __future__ import annotations

import json
from pathlib import Path

import typer

SOURCE_HELP = "Sensor source: town (the built-in synthetic town) or opv2v:PATH (a folder of OPV2V data)."


def register(app: typer.Typer, bench: typer.Typer, scenario: typer.Typer) -> None:
    """Add the world's commands to the `scenario` and `bench` groups."""
    scenario.command("preview")(preview_command)
    scenario.command("info")(info_command)
    scenario.command("export")(export_command)
    bench.command("lidar")(bench_lidar_command)


def _configs(path: str | None):
    from adamap import config as configs

    try:
        return configs.load_config(path)
    except configs.ConfigError as error:
        raise typer.BadParameter(str(error), param_hint="--config") from None


def _positive(value: int | None, name: str, *, minimum: int = 1) -> None:
    if value is not None and value < minimum:
        raise typer.BadParameter(f"{value}: give at least {minimum}", param_hint=name)


def _open(source: str, *, seed: int, cavs: int | None, frames: int | None, config: str | None):
    from adamap.world.sources import open_source

    resolved = _configs(config)
    try:
        return open_source(source, seed=seed, cavs=cavs, frames=frames, town=resolved.town, lidar=resolved.lidar)
    except ValueError as error:
        raise typer.BadParameter(str(error), param_hint="--source") from None


def preview_command(
    out: Path = typer.Option(..., "--out", help="PNG file to write."),
    source: str = typer.Option("town", "--source", help=SOURCE_HELP),
    seed: int = typer.Option(0, "--seed", help="Seed of the town's layout and traffic."),
    cavs: int = typer.Option(None, "--cavs", help="How many vehicles are CAVs (the first ids); default: the config's."),
    frames: int = typer.Option(None, "--frames", help="Frames of the scenario; default: the config's."),
    vehicle: int = typer.Option(None, "--vehicle", help="The CAV whose LiDAR points are drawn; default: the first CAV."),
    frame: int = typer.Option(0, "--frame", help="The frame to draw."),
    config: str = typer.Option(None, "--config", help="A TOML file to apply over the defaults."),
) -> None:
    """Draw a bird's-eye view: roads, buildings, vehicles by type, one CAV's LiDAR, the base station."""
    from adamap.world.tools import render_preview

    _positive(cavs, "--cavs")
    _positive(frames, "--frames")
    if out.suffix.lower() != ".png":
        raise typer.BadParameter(f"{str(out)!r}: give a file name ending in .png", param_hint="--out")
    sensors = _open(source, seed=seed, cavs=cavs, frames=frames, config=config)
    if not sensors.cav_ids:
        raise typer.BadParameter("the source has no CAVs to draw a scan of", param_hint="--cavs")
    vehicle_id = sensors.cav_ids[0] if vehicle is None else vehicle
    if vehicle_id not in sensors.cav_ids:
        raise typer.BadParameter(f"{vehicle_id} is not a CAV: pick one of {sensors.cav_ids[:10]}...", param_hint="--vehicle")
    if not 0 <= frame < sensors.num_frames:
        raise typer.BadParameter(f"{frame}: give a frame in 0..{sensors.num_frames - 1}", param_hint="--frame")
    path = render_preview(sensors, vehicle_id=vehicle_id, frame=frame, out_path=out)
    typer.echo(f"wrote {path}")


def info_command(
    source: str = typer.Option("town", "--source", help=SOURCE_HELP),
    seed: int = typer.Option(0, "--seed", help="Seed of the town's layout and traffic."),
    cavs: int = typer.Option(None, "--cavs", help="How many vehicles are CAVs (the first ids); default: the config's."),
    frames: int = typer.Option(None, "--frames", help="Frames of the scenario; default: the config's."),
    config: str = typer.Option(None, "--config", help="A TOML file to apply over the defaults."),
    json_out: bool = typer.Option(False, "--json", help="Print JSON."),
) -> None:
    """Describe the source: CAVs, frames, vehicles and types, points per scan, objects in range."""
    from adamap.world.tools import scenario_info

    _positive(cavs, "--cavs", minimum=0)
    _positive(frames, "--frames")
    info = scenario_info(_open(source, seed=seed, cavs=cavs, frames=frames, config=config))
    if json_out:
        typer.echo(json.dumps(info, indent=2))
        return
    for key, value in info.items():
        typer.echo(f"{key:<26} {value}")


def export_command(
    out: Path = typer.Option(..., "--out", help="Folder to write (one OPV2V scenario: <cav_id>/<timestamp>.pcd|.yaml)."),
    out_format: str = typer.Option("opv2v", "--format", help="Output format; only opv2v."),
    frames: int = typer.Option(None, "--frames", help="Export the first N frames; default: all of the scenario."),
    cavs: int = typer.Option(None, "--cavs", help="Export the first N CAVs; default: all."),
    source: str = typer.Option("town", "--source", help=SOURCE_HELP),
    seed: int = typer.Option(0, "--seed", help="Seed of the town's layout and traffic."),
    config: str = typer.Option(None, "--config", help="A TOML file to apply over the defaults."),
) -> None:
    """Write the source's scans and ground truth as OPV2V data."""
    from adamap.world.opv2v import export_opv2v

    if out_format != "opv2v":
        raise typer.BadParameter(f"{out_format!r} is not a format: use opv2v", param_hint="--format")
    _positive(frames, "--frames")
    _positive(cavs, "--cavs")
    sensors = _open(source, seed=seed, cavs=None, frames=None, config=config)
    if frames is not None and frames > sensors.num_frames:
        raise typer.BadParameter(f"{frames}: the source has {sensors.num_frames} frames", param_hint="--frames")
    if cavs is not None and cavs > len(sensors.cav_ids):
        raise typer.BadParameter(f"{cavs}: the source has {len(sensors.cav_ids)} CAVs", param_hint="--cavs")
    scans = (frames or sensors.num_frames) * (cavs or len(sensors.cav_ids))
    typer.echo(f"exporting {scans} scans (ASCII PCD, roughly 9 MB each at the default LiDAR) to {out}")
    path = export_opv2v(sensors, out, frames=frames, cavs=cavs)
    typer.echo(f"wrote {path}")


def bench_lidar_command(
    source: str = typer.Option("town", "--source", help=SOURCE_HELP),
    seed: int = typer.Option(0, "--seed", help="Seed of the town's layout and traffic."),
    scans: int = typer.Option(20, "--scans", help="Scans to time (spread over CAVs and frames)."),
    reference: bool = typer.Option(True, "--reference/--no-reference",
                                   help="Also time the reference cast of FACTS.md (115 k rays, 150 boxes) in the same run."),
    config: str = typer.Option(None, "--config", help="A TOML file to apply over the defaults."),
    json_out: bool = typer.Option(False, "--json", help="Print JSON."),
) -> None:
    """Time LiDAR scans on one thread; report rays, milliseconds, points per scan and per object."""
    from adamap.world.tools import bench_lidar

    _positive(scans, "--scans")
    result = bench_lidar(_open(source, seed=seed, cavs=None, frames=None, config=config), scans=scans,
                         reference=reference)
    if json_out:
        typer.echo(json.dumps(result, indent=2))
        return
    for key, value in result.items():
        typer.echo(f"{key:<26} {value}")
