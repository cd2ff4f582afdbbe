"""The secure deployment profile: a CA, one certificate per identity, and the router's ACL.

Every process of a secure fleet connects to one router over mutual TLS (`tls/HOST:PORT`
endpoints). The router verifies each client's certificate against the adamap CA and matches its
common name against the subjects of a Zenoh `access_control` policy (default deny):

    vehicle-{vid}   puts only adamap/vehicle/{vid}/descriptors and adamap/clock/done/vehicle-{vid},
                    holds only the token adamap/presence/vehicle/{vid}; receives ticks and map
                    updates; may ask any cell's snapshot
    edge-{cell}     receives its cell's delivered uplink, the ticks and vehicle presence; alone
                    puts map updates and edge records; serves its cell's snapshot
    emulator        receives every raw uplink and the ticks; alone puts the delivered uplink
    clock           alone puts ticks; receives map updates, records and frame-done words
    viewer          receives everything, puts nothing

A multi-vehicle agent cannot speak for several vehicles with one certificate: in this profile an
agent hosts one vehicle and names itself `vehicle-{vid}` (its frame-done key).
Certificates are made with the `openssl` command line (see docs/security.md for the commands).
"""

from __future__ import annotations

import ipaddress
import json
import os
import re
import secrets
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

from adamap import keys
from adamap.config import TransportConfig

ROLES = ("emulator", "clock", "viewer")
"""Identities besides vehicles and edges that the ACL knows."""
ROUTER = "router"
"""Common name of the router's certificate."""
_HOSTNAME = re.compile(r"[A-Za-z0-9]([A-Za-z0-9-]*[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]*[A-Za-z0-9])?)*")


def vehicle_name(vehicle_id: int) -> str:
    """Common name (and frame-done agent name) of a vehicle: `vehicle-7`."""
    return f"vehicle-{int(vehicle_id)}"


def edge_name(cell_id: int) -> str:
    """Common name of a cell's edge: `edge-0`."""
    return f"edge-{int(cell_id)}"


@dataclass(frozen=True)
class Identity:
    """One certificate: its common name and the PEM files of the certificate and its key."""

    common_name: str
    certificate: Path
    private_key: Path


@dataclass(frozen=True)
class Certificates:
    """A CA and the identities it signed, all under `out_dir`."""

    out_dir: Path
    ca_certificate: Path
    ca_private_key: Path
    identities: dict[str, Identity] = field(default_factory=dict)
    """By common name."""

    def of(self, common_name: str) -> Identity:
        """The identity named `common_name`; KeyError naming the known ones otherwise."""
        try:
            return self.identities[common_name]
        except KeyError:
            raise KeyError(f"no certificate for {common_name!r} (have: {', '.join(self.identities)})") from None


# ---------------------------------------------------------------------------------------------
# Certificates


def _openssl(*args: str) -> None:
    try:
        subprocess.run(["openssl", *args], check=True, capture_output=True, text=True)
    except FileNotFoundError:
        raise RuntimeError("the openssl command is not installed") from None
    except subprocess.CalledProcessError as error:
        raise RuntimeError(f"openssl {args[0]} failed: {error.stderr.strip()}") from None


_NEW_KEY = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes")
"""A new P-256 key, written as unencrypted PKCS#8 PEM."""


def _private_file(path: Path) -> Path:
    """An empty file only its owner can read, for openssl to write a key into (no readable window)."""
    os.close(os.open(path, os.O_CREAT | os.O_WRONLY | os.O_TRUNC, 0o600))
    path.chmod(0o600)
    return path


def _make_ca(out_dir: Path, *, days: int) -> tuple[Path, Path]:
    key, cert = _private_file(out_dir / "ca.key"), out_dir / "ca.pem"
    _openssl("req", "-x509", *_NEW_KEY, "-keyout", str(key), "-sha256", "-days", str(days),
             "-subj", "/CN=adamap-ca", "-out", str(cert))
    return cert, key


def _extensions(common_name: str, hosts: tuple[str, ...]) -> str:
    names = [f"DNS:{common_name}"]
    for host in hosts:
        try:
            names.append(f"IP:{ipaddress.ip_address(host)}")
        except ValueError:
            if not _HOSTNAME.fullmatch(host):
                raise ValueError(f"{host!r} is neither an IP address nor a host name") from None
            names.append(f"DNS:{host}")
    return ("basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature,keyEncipherment\n"
            f"extendedKeyUsage=serverAuth,clientAuth\nsubjectAltName={','.join(names)}\n")


def _sign(out_dir: Path, common_name: str, ca: tuple[Path, Path], *, hosts: tuple[str, ...], days: int) -> Identity:
    key, csr, cert = (out_dir / f"{common_name}.{ext}" for ext in ("key", "csr", "pem"))
    ext = out_dir / f"{common_name}.ext"
    _private_file(key)
    _openssl("req", "-new", *_NEW_KEY, "-keyout", str(key), "-subj", f"/CN={common_name}", "-out", str(csr))
    ext.write_text(_extensions(common_name, hosts))
    _openssl("x509", "-req", "-in", str(csr), "-CA", str(ca[0]), "-CAkey", str(ca[1]),
             "-set_serial", str(secrets.randbits(62) + 1), "-days", str(days), "-sha256",
             "-extfile", str(ext), "-out", str(cert))
    csr.unlink()
    ext.unlink()
    return Identity(common_name, cert, key)


def identity_names(*, vehicle_ids, edges=(0,), extra=ROLES) -> list[str]:
    """Common names of a fleet: the router, the edges, the extra roles, then the vehicles."""
    names = [ROUTER, *(edge_name(c) for c in edges), *extra, *(vehicle_name(v) for v in vehicle_ids)]
    for name in names:
        if not name or not all(ch.isalnum() or ch in "-_." for ch in name):
            raise ValueError(f"{name!r} cannot be a certificate common name (letters, digits, - _ .)")
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate identities in {names}")
    return names


def make_certificates(out_dir, *, vehicle_ids, edges=(0,), extra=ROLES,
                      router_hosts=("127.0.0.1", "localhost"), days: int = 365) -> Certificates:
    """Create a CA and one certificate per identity under `out_dir` with openssl.

    Identities: `router` (its certificate also names `router_hosts`, which clients verify when
    they connect), `edge-{cell}` per edge, each of `extra`, and `vehicle-{vid}` per vehicle.
    Keys are P-256, PKCS#8 PEM, mode 0600. The CA key `ca.key` is written too, to sign later
    identities: keep it off the vehicles.
    """
    names = identity_names(vehicle_ids=vehicle_ids, edges=edges, extra=extra)
    _extensions(ROUTER, tuple(router_hosts))  # refuse a bad host before writing anything
    out_dir = Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    ca = _make_ca(out_dir, days=days)
    identities = {}
    for name in names:
        hosts = tuple(router_hosts) if name == ROUTER else ()
        identities[name] = _sign(out_dir, name, ca, hosts=hosts, days=days)
    return Certificates(out_dir, ca[0], ca[1], identities)


def load_certificates(out_dir) -> Certificates:
    """The certificates `make_certificates` wrote under `out_dir` (every NAME.pem with its NAME.key)."""
    out_dir = Path(out_dir).resolve()
    ca_certificate = out_dir / "ca.pem"
    if not ca_certificate.is_file():
        raise FileNotFoundError(f"{out_dir}: no ca.pem (make the certificates first: adamap security certs)")
    identities = {}
    for cert in sorted(out_dir.glob("*.pem")):
        key = cert.with_suffix(".key")
        if cert != ca_certificate and key.is_file():
            identities[cert.stem] = Identity(cert.stem, cert, key)
    return Certificates(out_dir, ca_certificate, out_dir / "ca.key", identities)


# ---------------------------------------------------------------------------------------------
# Access control


@dataclass(frozen=True)
class Grant:
    """What one identity may do, as key expressions per operation (seen from the router)."""

    publish: tuple[str, ...] = ()
    """Keys it may put on."""
    subscribe: tuple[str, ...] = ()
    """Keys it may subscribe to (and receive puts on)."""
    tokens: tuple[str, ...] = ()
    """Liveliness tokens it may declare."""
    watch: tuple[str, ...] = ()
    """Liveliness it may watch (subscribe and query, with history)."""
    serve: tuple[str, ...] = ()
    """Queryables it may declare and answer."""
    query: tuple[str, ...] = ()
    """Queryables it may ask."""


def _any(key: str) -> str:
    """A key of `adamap.keys` built with `{placeholder}` segments, each turned into `*`."""
    return "/".join("*" if part.startswith("{") and part.endswith("}") else part for part in key.split("/"))


EVERYTHING = f"{keys.ROOT}/**"
"""Every adamap key."""

# (grant field, messages the client sends: ingress, messages it receives: egress). A publisher
# also receives every subscriber declaration (declarations only, never data): a client sends a
# put only while it knows of a matching subscriber, and the ACL passes a declared subscription
# (`adamap/**`, `adamap/vehicle/*/descriptors`) only under a key that includes it.
_OPERATIONS = (
    ("publish", ("put",), ()),
    ("subscribe", ("declare_subscriber",), ("put",)),
    ("tokens", ("liveliness_token",), ()),
    ("watch", ("declare_liveliness_subscriber", "liveliness_query"), ("liveliness_token", "reply")),
    ("serve", ("declare_queryable", "reply"), ("query",)),
    ("query", ("query",), ("reply", "declare_queryable")),
)


def vehicle_grant(vehicle_id: int) -> Grant:
    """A vehicle: its own report, frame-done word and token; ticks and map updates in; whether an
    edge or the emulator came up (its next report then carries its pose)."""
    return Grant(publish=(keys.vehicle_descriptors(vehicle_id), keys.frame_done(vehicle_name(vehicle_id))),
                 tokens=(keys.vehicle_presence(vehicle_id),),
                 subscribe=(keys.clock(), keys.map_updates()),
                 watch=(_any(keys.edge_presence("{cell}")), keys.emulator_presence()),
                 query=(_any(keys.map_snapshot("{cell}")),))


def edge_grant(cell_id: int) -> Grant:
    """A cell's edge: its cell's delivered uplink in; map updates and records out; snapshots."""
    return Grant(subscribe=(keys.cell_delivered_uplink(cell_id), keys.clock()),
                 watch=(keys.all_vehicle_presence(),),
                 publish=(keys.map_updates(), keys.records("edge")),
                 serve=(keys.map_snapshot(cell_id),),
                 tokens=(keys.edge_presence(cell_id),))


ROLE_GRANTS = {
    "emulator": Grant(subscribe=(keys.all_vehicle_descriptors(), keys.clock()),
                      publish=(_any(keys.delivered_uplink("{cell}", "{vid}")),),
                      tokens=(keys.records("emulator"), keys.emulator_presence())),
    "clock": Grant(publish=(keys.clock(),),
                   subscribe=(keys.map_updates(), keys.all_records(), keys.all_frame_done()),
                   watch=(keys.all_vehicle_presence(), _any(keys.edge_presence("{cell}")), keys.all_records())),
    "viewer": Grant(subscribe=(EVERYTHING,), watch=(EVERYTHING,)),
}
"""The grants of the identities that are neither vehicles nor edges."""


def _rules(rule_id: str, grant: Grant) -> list[dict]:
    rules = []
    for name, ingress, egress in _OPERATIONS:
        key_exprs = list(getattr(grant, name))
        for flow, messages in (("ingress", ingress), ("egress", egress)):
            if key_exprs and messages:
                rules.append(_allow(f"{rule_id}/{name}/{flow}", flow, messages, key_exprs))
    if grant.publish:
        rules.append(_allow(f"{rule_id}/publish/matching", "egress", ("declare_subscriber",), [EVERYTHING]))
    return rules


def _allow(rule_id: str, flow: str, messages, key_exprs) -> dict:
    return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": list(messages),
            "key_exprs": list(key_exprs)}


def grants(*, vehicle_ids, edges=(0,), extra=ROLES) -> dict[str, Grant]:
    """The grant of every identity, by common name; ValueError for a role the ACL does not know."""
    unknown = sorted(set(extra) - set(ROLE_GRANTS))
    if unknown:
        raise ValueError(f"no access rules for {unknown} (known roles: {', '.join(ROLE_GRANTS)})")
    table = {edge_name(c): edge_grant(c) for c in edges}
    table.update({role: ROLE_GRANTS[role] for role in extra})
    table.update({vehicle_name(v): vehicle_grant(v) for v in vehicle_ids})
    return table


def access_control(*, vehicle_ids, edges=(0,), extra=ROLES) -> dict:
    """The router's Zenoh `access_control` object: default deny, one subject per common name."""
    rules, subjects, policies = [], [], []
    for name, grant in grants(vehicle_ids=vehicle_ids, edges=edges, extra=extra).items():
        own = _rules(name, grant)
        rules.extend(own)
        subjects.append({"id": name, "cert_common_names": [name]})
        policies.append({"id": name, "rules": [rule["id"] for rule in own], "subjects": [name]})
    return {"enabled": True, "default_permission": "deny",
            "rules": rules, "subjects": subjects, "policies": policies}


def write_access_control(path, acl: dict) -> Path:
    """Write an `access_control` object as JSON (what `access_control_file` reads)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(acl, indent=1) + "\n")
    return path


# ---------------------------------------------------------------------------------------------
# Transport settings


def router_transport(certs: Certificates, *, listen: str, acl_file) -> TransportConfig:
    """The router's settings: mTLS on `listen` (a tls/ endpoint) with the ACL at `acl_file`."""
    _require_tls(listen)
    router = certs.of(ROUTER)
    return TransportConfig(mode="router", listen=(listen,), tls_root_ca_certificate=str(certs.ca_certificate),
                           tls_certificate=str(router.certificate), tls_private_key=str(router.private_key),
                           tls_mtls=True, access_control_file=str(acl_file))


def client_transport(certs: Certificates, common_name: str, *, connect: str) -> TransportConfig:
    """The settings of the client named `common_name`, connecting over mTLS to `connect`."""
    _require_tls(connect)
    identity = certs.of(common_name)
    return TransportConfig(mode="client", connect=(connect,), tls_root_ca_certificate=str(certs.ca_certificate),
                           tls_certificate=str(identity.certificate), tls_private_key=str(identity.private_key),
                           tls_mtls=True)


def transport_toml(transport: TransportConfig) -> str:
    """A `[transport]` TOML section that `adamap --config` loads back to `transport`."""
    import tomli_w

    from adamap.config import to_dict

    return tomli_w.dumps({"transport": to_dict(transport)})


def write_transport_configs(certs: Certificates, *, endpoint: str, acl_file) -> dict[str, Path]:
    """Write `transport-NAME.toml` per identity: the router listens on `endpoint`, the rest connect."""
    written = {}
    for name in certs.identities:
        if name == ROUTER:
            transport = router_transport(certs, listen=endpoint, acl_file=Path(acl_file).resolve())
        else:
            transport = client_transport(certs, name, connect=endpoint)
        path = certs.out_dir / f"transport-{name}.toml"
        path.write_text(transport_toml(transport))
        written[name] = path
    return written


def endpoint_host(endpoint: str) -> str:
    """The host of a `tls/HOST:PORT` endpoint (IPv6 in brackets); ValueError for any other."""
    _require_tls(endpoint)
    host, sep, port = endpoint[len("tls/"):].rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"{endpoint!r} is not tls/HOST:PORT")
    return host.strip("[]")


def _require_tls(endpoint: str) -> None:
    if not str(endpoint).startswith("tls/"):
        raise ValueError(f"{endpoint!r}: the secure profile uses tls/HOST:PORT endpoints")
