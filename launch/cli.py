"""The `adamap` command line: demo, fleets, each process, evaluation, training, viewer, benchmarks."""

from __future__ import annotations

import json

import typer

from adamap import config as configs
from launch import common

app = typer.Typer(
    name="adamap",
    help="adamap: real-time cooperative perception at the edge (vehicles, edge, 5G channel over Zenoh).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
bench = typer.Typer(help="Benchmarks of each part; --json prints machine-readable figures.", no_args_is_help=True)
scenario = typer.Typer(help="The sensor source: preview, describe, export.", no_args_is_help=True)
train = typer.Typer(help="Train the models adamap ships.", no_args_is_help=True)
channel = typer.Typer(help="The 5G channel model.", no_args_is_help=True)
fleet = typer.Typer(help="Launch a whole fleet of processes.", no_args_is_help=True)
config_app = typer.Typer(help="Inspect the configuration.", no_args_is_help=True)


@config_app.command("show")
def config_show(
    config: str = typer.Option(None, "--config", help="A TOML file to apply over the defaults."),
    docs: bool = typer.Option(False, "--docs", help="Print every field with its description."),
) -> None:
    """Print the resolved configuration (defaults plus --config) as TOML or with descriptions."""
    resolved = common.load(config)
    if not docs:
        import tomli_w

        typer.echo(tomli_w.dumps(configs.to_dict(resolved)))
        return
    for section in configs.AdaMapConfig.__dataclass_fields__:
        part = getattr(resolved, section)
        typer.echo(f"[{section}]  {type(part).__doc__.splitlines()[0]}")
        for name, doc in configs.field_docs(type(part)).items():
            typer.echo(f"  {name} = {json.dumps(configs.to_dict(part)[name])}\n      {doc}")


def _register_parts() -> None:
    from launch import (
        cmd_channel,
        cmd_clock,
        cmd_control,
        cmd_evaluate,
        cmd_fleet,
        cmd_foundation,
        cmd_mapping,
        cmd_perception,
        cmd_representation,
        cmd_router,
        cmd_security,
        cmd_viewer,
        cmd_world,
    )

    cmd_foundation.register(app, bench)
    cmd_channel.register(app, bench, channel)
    cmd_fleet.register(app, fleet)
    cmd_clock.register(app)
    cmd_router.register(app)
    cmd_evaluate.register(app)
    cmd_perception.register(app, bench)
    cmd_control.register(app, bench)
    cmd_mapping.register(app, bench)
    cmd_world.register(app, bench, scenario)
    cmd_representation.register(app, bench, train)
    cmd_viewer.register(app)
    cmd_security.register(app)


_register_parts()
app.add_typer(config_app, name="config")
for group, name in ((bench, "bench"), (scenario, "scenario"), (train, "train"), (channel, "channel"), (fleet, "fleet")):
    if group.registered_commands or group.registered_groups:
        app.add_typer(group, name=name)


if __name__ == "__main__":  # `python -m launch.cli` as well as `python -m launch` and `adamap`
    app()
