"""Across machines: router, emulator and edge in one network namespace, the vehicles and the clock
in another, joined by a veth pair (root only; skipped with a reason elsewhere)."""

import os
import subprocess
import sys
import uuid

import pytest

from adamap.records import read_records

pytestmark = [pytest.mark.slow, pytest.mark.netns]

CAVS, FRAMES = 4, 4
SUBNET = "10.203.{}.{}"


def _ip(*args, check=True):
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check)


@pytest.fixture
def two_hosts():
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root")
    tag = uuid.uuid4().hex[:6]
    edge_ns, vehicle_ns = f"adamap-e-{tag}", f"adamap-v-{tag}"
    third = int(tag[:2], 16) % 200 + 20
    try:
        _ip("netns", "add", edge_ns)
    except (FileNotFoundError, subprocess.CalledProcessError) as error:
        pytest.skip(f"cannot create network namespaces here: {error}")
    try:
        _ip("netns", "add", vehicle_ns)
        _ip("link", "add", f"ve-{tag}", "type", "veth", "peer", "name", f"vv-{tag}")
        _ip("link", "set", f"ve-{tag}", "netns", edge_ns)
        _ip("link", "set", f"vv-{tag}", "netns", vehicle_ns)
        for ns, dev, host in ((edge_ns, f"ve-{tag}", 1), (vehicle_ns, f"vv-{tag}", 2)):
            _ip("-n", ns, "addr", "add", f"{SUBNET.format(third, host)}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield edge_ns, vehicle_ns, SUBNET.format(third, 1)
    finally:
        for ns in (edge_ns, vehicle_ns):
            _ip("netns", "del", ns, check=False)


def _start(ns, args, log):
    return subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-m", "launch", *args],
                            stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "OMP_NUM_THREADS": "1"})


def test_fleet_across_two_namespaces(two_hosts, tmp_path, vae_config):
    edge_ns, vehicle_ns, edge_address = two_hosts
    endpoint = f"tcp/{edge_address}:7447"
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    common = ["--config", str(vae_config(cavs=CAVS, frames=FRAMES)), "--run-dir", str(run_dir)]
    procs = []
    with open(tmp_path / "processes.log", "w") as log:
        try:
            procs.append(_start(edge_ns, ["emulator", "--listen", endpoint, *common], log))
            procs.append(_start(edge_ns, ["edge", "--connect", endpoint, "--score", "town", *common], log))
            procs.append(_start(vehicle_ns, ["vehicle", "--connect", endpoint, "--vehicles", f"0-{CAVS - 1}", *common], log))
            clock = subprocess.run(["ip", "netns", "exec", vehicle_ns, sys.executable, "-m", "launch", "clock",
                                    "--connect", endpoint, "--vehicles", f"0-{CAVS - 1}", "--frames", str(FRAMES),
                                    "--config", common[1], "--run-dir", str(tmp_path / "clock")],
                                   capture_output=True, text=True, timeout=400)
            assert clock.returncode == 0, clock.stdout + clock.stderr
            for proc in procs:
                assert proc.wait(timeout=60) == 0
        finally:
            for proc in procs:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
    records = read_records(run_dir)
    assert {(r.vehicle_id, r.frame) for r in records} == {(v, f) for v in range(CAVS) for f in range(FRAMES)}
    assert all(r.transmission_ms > 0 and not r.lost for r in records)
