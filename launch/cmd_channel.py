"""CLI of the channel model: `adamap channel plot` and `adamap bench channel`."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from adamap.config import ChannelConfig, load_config


def _config(config_path: Path | None, bandwidth_khz: float | None) -> ChannelConfig:
    from adamap.channel.bench import bench_config

    if bandwidth_khz is not None and not bandwidth_khz > 0:
        raise typer.BadParameter(f"must be > 0, got {bandwidth_khz}", param_hint="--bandwidth-khz")
    channel = load_config(config_path).channel
    return bench_config(channel, bandwidth_hz=None if bandwidth_khz is None else bandwidth_khz * 1e3)


def plot(
    out: Path = typer.Option(..., "--out", help="Folder to write the PNG figures into."),
    bandwidth_khz: float = typer.Option(None, "--bandwidth-khz", help="Radio bandwidth in kHz (default: the config's, 200)."),
    config: Path = typer.Option(None, "--config", help="TOML config file whose [channel] section is used."),
) -> None:
    """Plot path loss and rate against distance, and the rate of a moving UE."""
    from adamap.channel.plots import plot_channel

    for path in plot_channel(out, _config(config, bandwidth_khz)):
        typer.echo(str(path))


def bench_channel(
    as_json: bool = typer.Option(False, "--json", help="Print the figures as one JSON object."),
    ues: int = typer.Option(150, "--ues", help="UEs spread over the 400 x 400 m town."),
    messages: int = typer.Option(10, "--messages", help="Messages per UE of each size (1, 10, 50 kB)."),
    emulator_seconds: float = typer.Option(5.0, "--emulator-seconds", min=0.0, help="Seconds of 10 Hz traffic through a real-time emulator process (0: skip)."),
    ue_phases: str = typer.Option("both", "--ue-phases", help="independent (each UE at its own offset in the frame), synchronous (all at the frame start) or both."),
    bandwidth_khz: float = typer.Option(None, "--bandwidth-khz", help="Radio bandwidth in kHz (default: the config's, 200)."),
    config: Path = typer.Option(None, "--config", help="TOML config file whose [channel] section is used."),
) -> None:
    """Cost per message of the channel model, per-UE rates and 1/10/50 kB delays."""
    if ues < 1:
        raise typer.BadParameter(f"must be >= 1, got {ues}", param_hint="--ues")
    if messages < 1:
        raise typer.BadParameter(f"must be >= 1, got {messages}", param_hint="--messages")
    from adamap.channel.bench import run_bench
    from launch.emulator_overhead import PHASES, measure_overhead

    if ue_phases not in (*PHASES, "both"):
        raise typer.BadParameter(f"{ue_phases!r}: choose one of {', '.join(PHASES)} or both", param_hint="--ue-phases")
    result = run_bench(_config(config, bandwidth_khz), ues=ues, messages=messages)
    runs = PHASES if ue_phases == "both" else (ue_phases,)
    for phases in runs if emulator_seconds > 0 else ():
        name = "emulator" if phases == "independent" else "emulator_synchronous"
        result[name] = measure_overhead(ues=ues, seconds=emulator_seconds, phases=phases,
                                        priority=load_config(config).channel.realtime_priority)
    if as_json:
        typer.echo(json.dumps(result))
        return
    typer.echo(f"channel model, {result['ues']} UEs, {result['bandwidth_hz'] / 1e3:g} kHz {result['mode']}, {result['deliveries']} deliveries")
    typer.echo("  cost per message, a frame of all UEs per call: mean {mean:.0f} us, p50 {p50:.0f} us, p99 {p99:.0f} us".format(**result["cost_us"])
               + " ({})".format(", ".join(f"{size} {cost:.0f} us" for size, cost in result["cost_us_by_size"].items())))
    typer.echo("  cost per message, one per call: mean {mean:.0f} us, p50 {p50:.0f} us, p99 {p99:.0f} us".format(**result["cost_one_by_one_us"]))
    typer.echo("  per-UE rate: mean {mean:.3g} +- {std:.3g}, min {min:.3g}, p10 {p10:.3g}, p50 {p50:.3g}, p90 {p90:.3g}, max {max:.3g} bit/s"
               .format(**result["rate_bps"]))
    for size, stats in result["delay_ms"].items():
        lost = result["lost_share"][size]
        typer.echo(f"  {size:>4} delay: mean {stats['mean']:.1f} +- {stats['std']:.1f}, p10 {stats['p10']:.1f}, p50 {stats['p50']:.1f}, "
                   f"p90 {stats['p90']:.1f}, p99 {stats['p99']:.1f}, max {stats['max']:.1f} ms (lost {lost:.2%})")
    for name in ("emulator", "emulator_synchronous"):
        _echo_emulator(result.get(name))


def _echo_emulator(emulator: dict | None) -> None:
    if emulator and emulator["overhead_ms"]:
        typer.echo("  real-time emulator, {phases} UE phases ({messages_delivered} of {messages_sent} messages delivered, {bytes_per_message} B), ".format(**emulator)
                   + "overhead from the second frame on: p50 {p50:.2f} ms, p99 {p99:.2f} ms".format(**emulator["overhead_ms"])
                   + "; emulator CPU {emulator_cpu_us_per_message:.0f} us per message, load average {load_average_1min:.1f}".format(**emulator)
                   + "; emulator under {emulator_scheduling}, this bench under {driver_scheduling} scheduling".format(**emulator))
        for name, what in (("uplink_hop_ms", "the hop to the emulator took"), ("emulator_late_ms", "the emulator put reports out late by")):
            if emulator.get(name):
                typer.echo(f"  of which {what} " + "p50 {p50:.2f} ms, p99 {p99:.2f} ms, max {max:.2f} ms".format(**emulator[name]))
        if emulator.get("first_frame_overhead_ms"):
            typer.echo("  overhead in the first frame (every UE new to the emulator): p50 {p50:.2f} ms, max {max:.2f} ms".format(
                **emulator["first_frame_overhead_ms"]))


def register(app: typer.Typer, bench: typer.Typer, channel: typer.Typer) -> None:
    """Add `channel plot` to the `channel` app and `channel` to the `bench` app (`app` is unused)."""
    channel.command("plot")(plot)
    bench.command("channel")(bench_channel)
