"""`adamap clock`: the lock-step (or real-time) clock alone, for fleets spread over machines."""

from __future__ import annotations

import typer

from adamap.transport import Bus, transport_config
from launch import common


def register(app: typer.Typer) -> None:
    app.command("clock")(clock)


def clock(
    connect: list[str] = typer.Option([], "--connect", help="Zenoh endpoint of a router (repeatable)."),
    vehicles: str = typer.Option(..., "--vehicles", help="The CAV ids to wait for before the first tick, e.g. 0-19."),
    frames: int = typer.Option(None, "--frames", min=1, help="Frames to run (default: fleet.frames)."),
    mode: str = typer.Option("lockstep", "--clock", help="lockstep or realtime."),
    config: str = typer.Option(None, "--config", help="TOML file applied over the defaults."),
    run_dir: str = typer.Option("runs/clock", "--run-dir", help="Folder for the clock's own files."),
) -> None:
    """Wait for every vehicle's liveliness token and the edge, drive the frames, then tell every agent to stop."""
    from pathlib import Path

    from adamap.config import replace
    from launch.fleet import FleetProcesses, _drive, _wait_for_fleet

    resolved = common.load(config)
    ids = common.parse_vehicle_ids(vehicles)
    if mode not in ("lockstep", "realtime"):
        raise typer.BadParameter(f"{mode!r}: choose lockstep or realtime", param_hint="--clock")
    if not connect:
        raise typer.BadParameter("give --connect with the router's endpoint", param_hint="--connect")
    resolved = replace(resolved, fleet__clock=mode, **({"fleet__frames": frames} if frames else {}))
    folder = Path(run_dir)
    folder.mkdir(parents=True, exist_ok=True)
    with Bus(transport_config(connect=connect, base=resolved.transport)) as bus:
        _wait_for_fleet(bus, ids, FleetProcesses(), quiet=True)
        _drive(bus, resolved, folder, FleetProcesses(), quiet=True)
    typer.echo(f"clock: {resolved.fleet.frames} frames driven for {len(ids)} vehicles")
