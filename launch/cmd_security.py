"""Commands of the secure deployment profile: `adamap security certs`."""

from __future__ import annotations

from pathlib import Path

import typer

from launch import common


def register(app: typer.Typer) -> None:
    security_app = typer.Typer(help="The secure profile: mTLS certificates and the router's access control.",
                               no_args_is_help=True)
    security_app.command("certs")(certs)
    app.add_typer(security_app, name="security")


def _cell_ids(text: str) -> list[int]:
    try:
        return common.parse_vehicle_ids(text)
    except typer.BadParameter:
        raise typer.BadParameter(f"{text!r} is not a list of cell ids: write e.g. 0 or 0-2", param_hint="--edges") from None


def _roles(text: str) -> list[str]:
    from adamap import security

    roles = [part.strip() for part in text.split(",") if part.strip()]
    unknown = sorted(set(roles) - set(security.ROLE_GRANTS))
    if unknown:
        raise typer.BadParameter(f"unknown roles {unknown}; known: {', '.join(security.ROLE_GRANTS)}",
                                 param_hint="--extra")
    return roles


def certs(
    out: Path = typer.Option(..., "--out", help="Folder to write the CA, the certificates, the ACL and the configs into."),
    vehicles: str = typer.Option(..., "--vehicles", help="Vehicle ids, e.g. 0-19 or 0,2,5-9: one certificate each."),
    edges: str = typer.Option("0", "--edges", help="Cell ids of the edges, e.g. 0 or 0-2."),
    extra: str = typer.Option("emulator,clock,viewer", "--extra", help="Other roles: emulator, clock, viewer."),
    router: str = typer.Option("tls/127.0.0.1:7447", "--router", help="The router's endpoint (tls/HOST:PORT); its certificate names HOST."),
    days: int = typer.Option(365, "--days", min=1, help="Validity of the certificates, in days."),
    force: bool = typer.Option(False, "--force", help="Replace a CA already in --out (its certificates stop working)."),
) -> None:
    """Make a CA, one certificate per identity, router-acl.json, and per identity a transport-NAME.toml."""
    from adamap import security

    vehicle_ids, cell_ids, roles = common.parse_vehicle_ids(vehicles), _cell_ids(edges), _roles(extra)
    try:
        host = security.endpoint_host(router)
    except ValueError as error:
        raise typer.BadParameter(str(error), param_hint="--router") from None
    if (out / "ca.pem").exists() and not force:
        typer.echo(f"{out} already holds a CA (ca.pem); pass --force to replace it and every certificate", err=True)
        raise typer.Exit(1)
    try:
        made = security.make_certificates(out, vehicle_ids=vehicle_ids, edges=cell_ids, extra=roles,
                                          router_hosts=tuple(dict.fromkeys((host, "127.0.0.1", "localhost"))), days=days)
    except (RuntimeError, ValueError, OSError) as error:
        typer.echo(f"cannot make the certificates: {error}", err=True)
        raise typer.Exit(1) from None
    acl = security.write_access_control(out / "router-acl.json",
                                        security.access_control(vehicle_ids=vehicle_ids, edges=cell_ids, extra=roles))
    written = security.write_transport_configs(made, endpoint=router, acl_file=acl)
    typer.echo(f"CA {made.ca_certificate} (keep {made.ca_private_key.name} off the vehicles)")
    typer.echo(f"{len(made.identities)} certificates: {', '.join(made.identities)}")
    typer.echo(f"router ACL {acl}; transport settings {out}/transport-NAME.toml ({len(written)} files)")
