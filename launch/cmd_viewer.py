"""`adamap view`: the live Rerun map viewer, and the replay of a finished run into an .rrd."""

from __future__ import annotations

import time
import uuid
from pathlib import Path

import typer

from launch import common


def register(app: typer.Typer) -> None:
    app.command("view")(view)


def view(
    connect: list[str] = typer.Option([], "--connect", help="Zenoh endpoint of the fleet's router (repeatable), e.g. tcp/127.0.0.1:7447."),
    spawn: bool = typer.Option(False, "--spawn", help="Spawn a native Rerun viewer and stream to it."),
    serve: bool = typer.Option(False, "--serve", help="Serve gRPC and the Rerun web viewer (open the printed URL)."),
    save: str = typer.Option(None, "--save", help="Record to this .rrd file instead of showing."),
    reports: bool = typer.Option(False, "--reports/--no-reports", help="Also subscribe to the CAVs' reports: colour boxes by RF."),
    source: str = typer.Option(None, "--source", help="Draw this source's static town (e.g. town) once."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the --source town."),
    replay: str = typer.Option(None, "--replay", help="A finished run's folder to turn into an .rrd (with --out)."),
    out: str = typer.Option(None, "--out", help="The .rrd a --replay writes."),
    png: str = typer.Option(None, "--png", help="With --replay: also draw the final map from above into this PNG."),
    latest_only: int = typer.Option(8, "--latest-only", min=1, help="Messages kept per inbox when the viewer falls behind."),
    cell: int = typer.Option(0, "--cell", min=0, help="The cell whose edge answers the snapshot query."),
    web_port: int = typer.Option(None, "--web-port", min=1, max=65535, help="With --serve: port of the web viewer."),
    config: str = typer.Option(None, "--config", help="TOML file applied over the defaults (base stations, LiDAR range)."),
) -> None:
    """Show the fleet's global map live in Rerun (3D map beside latency plots), or replay a run."""
    if replay is not None:
        _check_replay(connect, spawn, serve, save, out)
        _replay(replay, out, png=png, source=source, seed=seed, config=config)
        return
    if png is not None or out is not None:
        raise typer.BadParameter("--out and --png go with --replay RUN_DIR", param_hint="--out")
    if sum([spawn, serve, save is not None]) != 1:
        raise typer.BadParameter("choose exactly one of --spawn, --serve, --save FILE.rrd", param_hint="--spawn")
    if not connect:
        raise typer.BadParameter("give --connect ENDPOINT (the fleet's router)", param_hint="--connect")
    if save is not None:
        _rrd_path(save, "--save")
    _live(connect, spawn=spawn, serve=serve, save=save, reports=reports, source=source, seed=seed,
          latest_only=latest_only, cell=cell, web_port=web_port, config=config)


def _rrd_path(value: str, hint: str) -> Path:
    path = Path(value)
    if path.suffix != ".rrd":
        raise typer.BadParameter(f"{value!r} should end in .rrd", param_hint=hint)
    if not path.parent.exists():
        raise typer.BadParameter(f"folder {str(path.parent)!r} does not exist", param_hint=hint)
    return path


def _check_replay(connect, spawn, serve, save, out) -> None:
    if connect or spawn or serve or save is not None:
        raise typer.BadParameter("--replay reads a run folder: leave out --connect, --spawn, --serve and --save",
                                 param_hint="--replay")
    if out is None:
        raise typer.BadParameter("--replay needs --out FILE.rrd", param_hint="--out")
    _rrd_path(out, "--out")


def _layout(source: str | None, seed: int):
    if source is None:
        return None
    try:
        from adamap.world.sources import open_source
    except ImportError:
        raise typer.BadParameter("this build has no sensor sources (adamap.world.sources)", param_hint="--source") from None
    try:
        opened = open_source(source, seed=seed, cavs=0, frames=1)
    except (ValueError, FileNotFoundError) as error:
        raise typer.BadParameter(str(error), param_hint="--source") from None
    from adamap.viewer.town import static_layout_of

    layout = static_layout_of(opened)
    if layout is None:
        typer.echo(f"source {source!r} has no town layout; drawing none", err=True)
    return layout


def _new_logger(rec, resolved, *, layout, metrics_from_updates: bool = True):
    from adamap.viewer import MapLogger, ViewerStyle

    logger = MapLogger(rec, style=ViewerStyle(lidar_range_m=resolved.lidar.range_m, bs_height_m=resolved.channel.bs_height_m),
                       metrics_from_updates=metrics_from_updates)
    if layout is not None:
        logger.log_layout(layout)
    logger.log_base_stations(resolved.channel.bs_positions)
    return logger


def _recording():
    import rerun as rr

    return rr.RecordingStream("adamap", recording_id=str(uuid.uuid4()))


def _replay(run_dir: str, out: str, *, png: str | None, source: str | None, seed: int, config: str | None) -> None:
    from adamap.records import CONFIG, RECORDS
    from adamap.viewer import default_blueprint, replay_run

    folder = Path(run_dir)
    if not folder.is_dir():
        raise typer.BadParameter(f"{run_dir!r} is not a folder", param_hint="--replay")
    resolved = common.load(config or (str(folder / CONFIG) if (folder / CONFIG).exists() else None))
    layout = _layout(source, seed)
    rec = _recording()
    rec.save(out)
    rec.send_blueprint(default_blueprint())
    logger = _new_logger(rec, resolved, layout=layout, metrics_from_updates=not (folder / RECORDS).exists())
    try:
        stats = replay_run(folder, logger)
    except FileNotFoundError as error:
        raise typer.BadParameter(str(error), param_hint="--replay") from None
    finally:
        rec.flush()
        rec.disconnect()
    typer.echo(f"wrote {out}: {stats.updates} map updates, {stats.records} latency records, "
               f"{stats.frames} frames, {stats.refused} refused")
    if png is not None:
        from adamap.viewer.render import render_map_png

        render_map_png(logger, png, layout=layout, base_stations_xy=resolved.channel.bs_positions)
        typer.echo(f"wrote {png}")


def _live(connect, *, spawn, serve, save, reports, source, seed, latest_only, cell, web_port, config) -> None:
    import rerun as rr

    from adamap.logs import setup as setup_logging
    from adamap.transport import Bus, transport_config
    from adamap.viewer import default_blueprint, run_viewer

    resolved = common.load(config)
    layout = _layout(source, seed)
    setup_logging("viewer", None)
    rec, blueprint = _recording(), default_blueprint()
    if spawn:
        rec.spawn(default_blueprint=blueprint)
    elif serve:
        url = rec.serve_grpc(default_blueprint=blueprint)
        rr.serve_web_viewer(connect_to=url, open_browser=False, web_port=web_port)
        typer.echo(f"serving {url}; web viewer on http://127.0.0.1:{web_port or 9090} (connected to it)")
    else:
        rec.save(save)
        rec.send_blueprint(blueprint)
    logger = _new_logger(rec, resolved, layout=layout)
    with Bus(transport_config(mode="client", connect=connect)) as bus:
        stats = run_viewer(bus, logger, latest_only=latest_only, reports=reports, cell_id=cell)
    rec.flush()
    typer.echo(f"viewer: {stats.updates} updates ({stats.snapshots} snapshots, {stats.resyncs} resyncs), "
               f"{stats.dropped} dropped, {stats.reports} reports, {stats.refused} refused")
    if serve and stats.stopped_by_tick:
        typer.echo("the fleet stopped; still serving the recording, Ctrl-C to exit")
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
    rec.disconnect()
