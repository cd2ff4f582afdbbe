"""`adamap router`: a Zenoh router alone (for sites where the emulator is not the router, e.g. the
secure profile, or to mesh sites)."""

from __future__ import annotations

import time

import typer

from adamap import keys
from adamap.refusals import Refusals
from adamap.schema import Tick
from adamap.transport import Bus, transport_config
from launch import common


def register(app: typer.Typer) -> None:
    app.command("router")(router)


def router(
    listen: list[str] = typer.Option([], "--listen", help="Endpoint to listen on (repeatable), e.g. tcp/0.0.0.0:7447 or tls/0.0.0.0:7447."),
    connect: list[str] = typer.Option([], "--connect", help="Another site's router to mesh with (repeatable)."),
    config: str = typer.Option(None, "--config", help="TOML file; its [transport] section carries TLS and the access-control file."),
    stop_on_tick: bool = typer.Option(True, "--stop-on-tick/--forever", help="Stop on the fleet's stop tick (default) or run until Ctrl-C."),
) -> None:
    """Run a Zenoh router until the fleet's stop tick or Ctrl-C."""
    resolved = common.load(config)
    if not listen and not resolved.transport.listen:
        raise typer.BadParameter("give --listen (or [transport] listen in --config)", param_hint="--listen")
    with Bus(transport_config(mode="router", listen=listen, connect=connect, base=resolved.transport)) as bus:
        ticks = bus.subscribe(keys.clock())
        refusals = Refusals("router")
        typer.echo("router up", err=True)
        try:
            while True:
                item = ticks.get(timeout_s=0.5)
                tick = refusals.decode(Tick, item.key, item.payload) if item else None
                if stop_on_tick and tick is not None and tick.stop:
                    break
        except KeyboardInterrupt:
            pass
        time.sleep(0.2)
