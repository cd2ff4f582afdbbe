"""Commands that start processes: each agent alone, a whole fleet, and the demo."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from adamap import config as configs
from adamap.logs import setup as setup_logging
from adamap.transport import transport_config
from launch import common

CLOCKS = ("lockstep", "realtime")


def register(app: typer.Typer, fleet: typer.Typer) -> None:
    app.command("demo")(demo)
    fleet.command("up")(fleet_up)
    app.command("vehicle")(vehicle)
    app.command("edge")(edge)
    app.command("emulator")(emulator)


def _clock(value: str) -> str:
    if value not in CLOCKS:
        raise typer.BadParameter(f"{value!r}: choose lockstep or realtime", param_hint="--clock")
    return value


ConfigOpt = typer.Option(None, "--config", help="TOML file applied over the defaults.")
RunDirOpt = typer.Option(None, "--run-dir", help="Run folder to write records and logs into.")
ConnectOpt = typer.Option([], "--connect", help="Zenoh endpoint to connect to (repeatable), e.g. tcp/10.0.0.1:7447.")
ListenOpt = typer.Option([], "--listen", help="Zenoh endpoint to listen on (repeatable); makes this process a router.")


def emulator(
    listen: list[str] = ListenOpt,
    connect: list[str] = ConnectOpt,
    clock: str = typer.Option("lockstep", "--clock", help="lockstep: forward at once with the delay attached; realtime: hold each message."),
    config: str = ConfigOpt,
    run_dir: str = RunDirOpt,
) -> None:
    """The 5G channel emulator (and, with --listen, the Zenoh router)."""
    from channel_emulator.main import main

    resolved = common.load(config)
    _clock(clock)
    if not listen and not connect:
        raise typer.BadParameter("give --listen (be the router) or --connect (join one)", param_hint="--listen")
    setup_logging("emulator", run_dir)
    main(resolved, transport_config(mode="router" if listen else "client", listen=listen, connect=connect, base=resolved.transport),
         run_dir=run_dir, clock=clock)


def edge(
    connect: list[str] = ConnectOpt,
    listen: list[str] = ListenOpt,
    cell: int = typer.Option(0, "--cell", min=0, help="The cell (base station) this edge serves."),
    score: str = typer.Option(None, "--score", help="Score the map against this source's ground truth (e.g. town)."),
    deadline_s: float = typer.Option(None, "--deadline-s", min=0.0, help="Longest wait for a frame's reports (default: fleet.tick_deadline_ms, or realtime_deadline_ms in real time)."),
    clock: str = typer.Option("lockstep", "--clock", help="lockstep or realtime."),
    resume: bool = typer.Option(False, "--resume", help="Restart: restore the map from the run folder's map-update log."),
    config: str = ConfigOpt,
    run_dir: str = typer.Option("runs/edge", "--run-dir", help="Run folder to write records and logs into."),
) -> None:
    """The edge agent of one cell: decode, match, update the global map, broadcast updates."""
    from edge_agent.main import main

    resolved = common.load(config)
    if not connect and not listen:
        raise typer.BadParameter("give --connect (a router's endpoint) or --listen", param_hint="--connect")
    setup_logging("edge", run_dir)
    main(resolved, transport_config(mode="client" if connect else "peer", connect=connect, listen=listen, base=resolved.transport),
         run_dir=run_dir, cell_id=cell, score_source=score, deadline_s=deadline_s, clock=_clock(clock),
         resume_map=resume)


def vehicle(
    vehicles: str = typer.Option(..., "--vehicles", help="CAV ids this process hosts, e.g. 0-37 or 0,2,5-9."),
    connect: list[str] = ConnectOpt,
    agent: str = typer.Option(None, "--agent", help="Name of this agent (default: vehicles-FIRSTID)."),
    clock: str = typer.Option("lockstep", "--clock", help="lockstep or realtime."),
    config: str = ConfigOpt,
    run_dir: str = typer.Option("runs/vehicles", "--run-dir", help="Run folder to write logs into."),
) -> None:
    """A vehicle agent hosting one or more CAVs."""
    from vehicle_agent.main import main

    resolved = common.load(config)
    ids = common.parse_vehicle_ids(vehicles)
    _clock(clock)
    if not connect:
        raise typer.BadParameter("give --connect with the router's endpoint", param_hint="--connect")
    name = agent or f"vehicles-{ids[0]}"
    setup_logging(name, run_dir)
    main(resolved, transport_config(connect=connect, base=resolved.transport), vehicle_ids=ids, agent=name, clock=clock, run_dir=run_dir)


def _fleet_config(config, cavs, frames, vehicles_per_process, clock, bandwidth_khz, seed, policy, source, out) -> configs.AdaMapConfig:
    resolved = common.load(config)
    changes = {}
    for name, value in (("fleet__cavs", cavs), ("fleet__frames", frames), ("fleet__vehicles_per_process", vehicles_per_process),
                        ("fleet__clock", clock), ("fleet__policy", policy), ("fleet__source", source), ("fleet__out_dir", out)):
        if value is not None:
            changes[name] = value
    if bandwidth_khz is not None:
        changes["channel__bandwidth_hz"] = bandwidth_khz * 1e3
    if seed is not None:
        changes["town__seed"] = seed
        changes["channel__seed"] = seed
    resolved = configs.replace(resolved, **changes) if changes else resolved
    _clock(resolved.fleet.clock)
    _check_policy(resolved.fleet.policy)
    _check_dtypes(resolved.representation)
    if resolved.fleet.cavs < 1 or resolved.fleet.frames < 1:
        raise typer.BadParameter("a fleet needs at least one CAV and one frame", param_hint="--cavs")
    resolved = configs.replace(resolved, town__num_frames=max(resolved.town.num_frames, resolved.fleet.frames),
                               town__num_cavs=max(resolved.town.num_cavs, resolved.fleet.cavs),
                               town__num_vehicles=max(resolved.town.num_vehicles, resolved.fleet.cavs))
    return resolved


def _check_replay(mode: str) -> None:
    from vehicle_agent.main import REPLAY_MODES

    if mode not in REPLAY_MODES:
        raise typer.BadParameter(f"{mode!r}: choose one of {', '.join(REPLAY_MODES)}", param_hint="--replay")


def _check_dtypes(representation) -> None:
    from adamap.config import DTYPES

    for key in ("encode_dtype", "decode_dtype"):
        value = getattr(representation, key)
        if value not in DTYPES:
            raise typer.BadParameter(f"[representation] {key} = {value!r}: choose one of {', '.join(DTYPES)}", param_hint="--config")


def _check_policy(name: str) -> None:
    from adamap.policies import POLICIES

    if name not in POLICIES:
        raise typer.BadParameter(f"{name!r} is not a policy; choose one of {', '.join(POLICIES)}", param_hint="--policy")


FleetOpts = dict(
    cavs=typer.Option(None, "--cavs", help="CAVs taking part."),
    frames=typer.Option(None, "--frames", help="Frames to run."),
    vehicles_per_process=typer.Option(None, "--vehicles-per-process", min=0, help="CAVs per vehicle-agent process (0: one process per CPU core)."),
    clock=typer.Option(None, "--clock", help="lockstep or realtime."),
    bandwidth_khz=typer.Option(None, "--bandwidth-khz", help="Radio bandwidth per CAV, kHz (200 or 300 in the paper)."),
    seed=typer.Option(None, "--seed", help="Seed of the town, traffic and channel."),
    policy=typer.Option(None, "--policy", help="The system the vehicles run (see `adamap policies`)."),
    source=typer.Option(None, "--source", help="Sensor source: town or opv2v:PATH."),
    out=typer.Option(None, "--out", help="Folder under which the run folder is written."),
)


def fleet_up(
    config: str = typer.Option(None, "--config", help="Fleet TOML file (any section of `adamap config show`)."),
    cavs: int = FleetOpts["cavs"],
    frames: int = FleetOpts["frames"],
    vehicles_per_process: int = FleetOpts["vehicles_per_process"],
    clock: str = FleetOpts["clock"],
    bandwidth_khz: float = FleetOpts["bandwidth_khz"],
    seed: int = FleetOpts["seed"],
    policy: str = FleetOpts["policy"],
    source: str = FleetOpts["source"],
    out: str = FleetOpts["out"],
    replay: str = typer.Option(None, "--replay", help="Sensor replay: auto (on in real time), on or off (see fleet.replay)."),
    view: bool = typer.Option(False, "--view", help="Also start the live map viewer (records an .rrd in the run folder)."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
) -> None:
    """Start the router and emulator, the edge and the vehicle agents, run the frames, stop, summarise."""
    from launch.fleet import run_fleet
    from launch.summary import print_summary

    resolved = _fleet_config(config, cavs, frames, vehicles_per_process, clock, bandwidth_khz, seed, policy, source, out)
    if replay is not None:
        resolved = configs.replace(resolved, fleet__replay=replay)
    _check_replay(resolved.fleet.replay)
    run_dir = run_fleet(resolved, label=f"fleet-{resolved.fleet.policy}", view=view)
    print_summary(run_dir, json_out=json_out)


def demo(
    cavs: int = typer.Option(20, "--cavs", min=1, help="CAVs taking part."),
    frames: int = typer.Option(50, "--frames", min=1, help="Frames to run (10 Hz)."),
    vehicles_per_process: int = typer.Option(0, "--vehicles-per-process", min=0, help="CAVs per vehicle-agent process (0: one process per CPU core)."),
    policy: str = typer.Option("adamap", "--policy", help="The system the vehicles run."),
    seed: int = typer.Option(0, "--seed", help="Seed of the town, traffic and channel."),
    out: str = typer.Option("runs", "--out", help="Folder under which the run folder is written."),
    view: bool = typer.Option(False, "--view", help="Also start the live map viewer (records an .rrd in the run folder)."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    config: str = typer.Option(None, "--config", help="A TOML file applied over the defaults (any section of `adamap config show`); the demo's own options set its fleet's CAVs, frames, policy and seed."),
) -> None:
    """The main job: a lock-step fleet on the built-in town, then a summary table."""
    from launch.fleet import run_fleet
    from launch.summary import print_summary

    resolved = _fleet_config(config, cavs, frames, vehicles_per_process, "lockstep", None, seed, policy, "town", out)
    run_dir = run_fleet(resolved, label="demo", view=view)
    print_summary(run_dir, json_out=json_out)
