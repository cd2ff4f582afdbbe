"""The secure profile: a real mTLS router with the ACL, and client processes with and without rights.

One router process (tests/fault/procs/secure_router.py) listens on tls/127.0.0.1:<free port>
with mutual TLS and the ACL of `adamap.security.access_control`. A viewer process subscribes to
`adamap/**` (the viewer may receive everything), and client processes put what they may and
what they may not; the viewer's log shows what the router let through.
"""

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from adamap import keys, security
from adamap.config import TransportConfig, load_config
from adamap.testing.ports import free_port
from adamap.transport import Bus, zenoh_config

PROCS = Path(__file__).parent / "procs"
ROUTER, CLIENT = PROCS / "secure_router.py", PROCS / "secure_client.py"
VEHICLES = (1, 2)
PUTS = 5  # secure_client.py puts each of its keys this many times


def _start(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, *map(str, args)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_ready(proc: subprocess.Popen, what: str) -> None:
    line = proc.stdout.readline().strip()
    if line != "ready":
        proc.kill()
        raise AssertionError(f"{what} did not start: {line!r} {proc.stderr.read()[-2000:]}")


def _stop(proc: subprocess.Popen) -> str:
    """Close its stdin (the word to finish) and return the rest of its stdout."""
    try:
        out, _ = proc.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out


@pytest.fixture(scope="module")
def cert_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("certs")
    security.make_certificates(out, vehicle_ids=VEHICLES)
    security.write_access_control(out / "router-acl.json", security.access_control(vehicle_ids=VEHICLES))
    return out


@pytest.fixture(scope="module")
def router(cert_dir):
    """The secure router process; yields its endpoint."""
    endpoint = f"tls/127.0.0.1:{free_port()}"
    proc = _start(ROUTER, cert_dir, endpoint, cert_dir / "router-acl.json")
    _wait_ready(proc, "router")
    yield endpoint
    _stop(proc)
    assert proc.returncode == 0


@pytest.fixture(scope="module")
def observed(cert_dir, router):
    """What a viewer received while the clients below put: [(key, payload)], and the stranger's outcome."""
    viewer = _start(CLIENT, "listen", cert_dir, "viewer", router, f"{keys.ROOT}/**")
    _wait_ready(viewer, "viewer")
    puts = {
        "vehicle-1": [keys.vehicle_descriptors(1), keys.vehicle_descriptors(2), keys.map_updates()],
        "emulator": [keys.map_updates(), keys.delivered_uplink(0, 1)],
        "edge-0": [keys.map_updates()],
    }
    clients = [_start(CLIENT, "put", cert_dir, name, router, *put_keys) for name, put_keys in puts.items()]
    stranger = _start(CLIENT, "stranger", cert_dir, router, keys.vehicle_descriptors(1))
    outputs = {name: _stop(proc) for name, proc in zip(puts, clients)}
    stranger_out = _stop(stranger)
    time.sleep(0.3)  # the last puts reach the viewer
    rows = [json.loads(line) for line in _stop(viewer).splitlines() if line.strip()]
    for name, out in outputs.items():
        assert out.strip() == "done", f"{name} failed: {out!r}"
    assert viewer.returncode == 0 and stranger.returncode == 0, stranger.stderr.read()
    return [(row["key"], row["payload"]) for row in rows], json.loads(stranger_out)


def _from(received, sender: str, key: str) -> int:
    return sum(1 for got_key, payload in received if got_key == key and payload.split()[0] == sender)


@pytest.mark.slow
def test_a_certified_vehicle_reaches_a_subscriber_on_its_own_key(observed):
    received, _ = observed
    assert _from(received, "vehicle-1", keys.vehicle_descriptors(1)) == PUTS  # every put of the client


@pytest.mark.slow
def test_a_client_without_a_valid_certificate_cannot_connect(observed):
    received, stranger = observed
    assert stranger["no_certificate"].startswith("refused")
    assert stranger["other_ca"].startswith("refused")  # a certificate of another CA is no better
    assert not [payload for _, payload in received if payload == "stranger"]


@pytest.mark.slow
def test_a_vehicle_cannot_put_on_another_vehicles_key(observed):
    received, _ = observed
    assert _from(received, "vehicle-1", keys.vehicle_descriptors(2)) == 0
    assert _from(received, "vehicle-1", keys.vehicle_descriptors(1)) == PUTS  # while its own key works


@pytest.mark.slow
def test_only_the_edge_puts_map_updates(observed):
    received, _ = observed
    assert _from(received, "vehicle-1", keys.map_updates()) == 0
    assert _from(received, "emulator", keys.map_updates()) == 0
    assert _from(received, "emulator", keys.delivered_uplink(0, 1)) == PUTS  # the emulator's own right
    assert _from(received, "edge-0", keys.map_updates()) == PUTS


@pytest.mark.slow
def test_presence_snapshots_ticks_and_frame_done_follow_the_roles(cert_dir):
    """In one process (every session still over its own mTLS link): the other flows of a fleet."""
    certs = security.load_certificates(cert_dir)
    endpoint = f"tls/127.0.0.1:{free_port()}"

    def client(name: str) -> Bus:
        return Bus(security.client_transport(certs, name, connect=endpoint))

    with Bus(security.router_transport(certs, listen=endpoint, acl_file=cert_dir / "router-acl.json")), \
            client("edge-0") as edge, client("clock") as clock, client("vehicle-1") as v1, \
            client("vehicle-2") as v2, client("viewer") as viewer:
        presence = edge.watch_presence(keys.all_vehicle_presence())
        edge.serve(keys.map_snapshot(0), lambda: b"snapshot")
        ticks, done = v1.subscribe(keys.clock()), clock.subscribe(keys.all_frame_done())
        v1.declare_token(keys.vehicle_presence(1))
        v1.declare_token(keys.vehicle_presence(2))  # not its token
        time.sleep(0.5)
        assert v1.query(keys.map_snapshot(0), timeout_s=1.0) == [b"snapshot"]
        assert viewer.query(keys.map_snapshot(0), timeout_s=0.3) == []  # the viewer only subscribes
        clock.put(keys.clock(), b"tick")
        v2.put(keys.clock(), b"forged tick")
        v1.put(keys.frame_done(security.vehicle_name(1)), b"done-1")
        v1.put(keys.frame_done(security.vehicle_name(2)), b"forged done-2")
        time.sleep(0.5)
        assert [item.key for item in presence.drain()] == [keys.vehicle_presence(1)]
        assert [item.payload for item in ticks.drain()] == [b"tick"]
        assert [item.payload for item in done.drain()] == [b"done-1"]


def test_the_acl_denies_by_default_and_names_each_identity():
    acl = security.access_control(vehicle_ids=[3, 7], edges=(0, 1))
    assert acl["enabled"] and acl["default_permission"] == "deny"
    assert [s["cert_common_names"] for s in acl["subjects"]] == [
        ["edge-0"], ["edge-1"], ["emulator"], ["clock"], ["viewer"], ["vehicle-3"], ["vehicle-7"]]
    rules = {rule["id"]: rule for rule in acl["rules"]}
    for policy in acl["policies"]:  # a policy only names rules of its own subject
        assert all(rule_id.startswith(policy["subjects"][0] + "/") for rule_id in policy["rules"])

    def ingress(name: str, message: str) -> set[str]:
        policy = next(p for p in acl["policies"] if p["subjects"] == [name])
        return {key for rule_id in policy["rules"] for key in rules[rule_id]["key_exprs"]
                if rules[rule_id]["flows"] == ["ingress"] and message in rules[rule_id]["messages"]}

    assert ingress("vehicle-7", "put") == {keys.vehicle_descriptors(7), keys.frame_done("vehicle-7")}
    assert ingress("vehicle-7", "liveliness_token") == {keys.vehicle_presence(7)}
    assert ingress("edge-1", "put") == {keys.map_updates(), keys.records("edge")}
    assert ingress("edge-1", "declare_queryable") == {keys.map_snapshot(1)}
    assert ingress("emulator", "put") == {"adamap/cell/*/uplink/*"}
    assert ingress("clock", "put") == {keys.clock()}
    assert ingress("viewer", "put") == set()
    with pytest.raises(ValueError, match="known roles"):
        security.access_control(vehicle_ids=[1], extra=("intruder",))


def test_tls_settings_reach_the_zenoh_config(cert_dir):
    certs = security.load_certificates(cert_dir)
    router = security.router_transport(certs, listen="tls/127.0.0.1:7447", acl_file=cert_dir / "router-acl.json")
    conf = zenoh_config(router)
    assert json.loads(conf.get_json("transport/link/tls/enable_mtls")) is True
    assert json.loads(conf.get_json("transport/link/tls/listen_certificate")) == str(certs.of("router").certificate)
    assert json.loads(conf.get_json("access_control/default_permission")) == "deny"
    with pytest.raises(ValueError, match="tls_certificate"):
        zenoh_config(TransportConfig(tls_root_ca_certificate=str(certs.ca_certificate), tls_mtls=True))
    with pytest.raises(ValueError, match="access_control_file"):
        zenoh_config(TransportConfig(access_control_file=str(cert_dir / "missing.json")))
    with pytest.raises(ValueError, match="tls/HOST:PORT"):
        security.client_transport(certs, "vehicle-1", connect="tcp/127.0.0.1:7447")


def test_security_certs_command_writes_a_ready_profile(tmp_path):
    import typer

    from launch import cmd_security

    app = typer.Typer()
    cmd_security.register(app)
    app.callback()(lambda: None)
    runner = CliRunner()
    out = tmp_path / "profile"
    result = runner.invoke(app, ["security", "certs", "--out", str(out), "--vehicles", "0-2"])
    assert result.exit_code == 0, result.output
    certs = security.load_certificates(out)
    assert set(certs.identities) == {"router", "edge-0", "emulator", "clock", "viewer",
                                     "vehicle-0", "vehicle-1", "vehicle-2"}
    acl = json.loads((out / "router-acl.json").read_text())
    assert acl == security.access_control(vehicle_ids=[0, 1, 2])
    loaded = load_config(out / "transport-vehicle-2.toml").transport
    assert loaded == security.client_transport(certs, "vehicle-2", connect="tls/127.0.0.1:7447")
    assert (out / "vehicle-2.key").stat().st_mode & 0o077 == 0
    again = runner.invoke(app, ["security", "certs", "--out", str(out), "--vehicles", "0-2"])
    assert again.exit_code == 1 and "--force" in again.output
    for bad in (["--vehicles", "x"], ["--vehicles", "1", "--router", "tcp/1.2.3.4:7447"],
                ["--vehicles", "1", "--extra", "intruder"]):
        result = runner.invoke(app, ["security", "certs", "--out", str(tmp_path / "bad"), *bad])
        assert result.exit_code == 2, (bad, result.output)
    assert not (tmp_path / "bad").exists()
