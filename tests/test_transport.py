"""Transport: in-process buses through a real router, and two processes exchanging a report."""

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from adamap import keys
from adamap.schema import VehicleReport
from adamap.testing import MemoryBus
from adamap.testing.messages import sample_report

PEER = Path(__file__).parent / "procs" / "report_peer.py"


def test_two_processes_exchange_a_report_through_a_router(zenoh_router):
    receiver = subprocess.Popen([sys.executable, str(PEER), "receive", zenoh_router],
                                stdout=subprocess.PIPE, text=True)
    try:
        assert receiver.stdout.readline().strip() == "ready"
        sender = subprocess.run([sys.executable, str(PEER), "send", zenoh_router, "11"],
                                capture_output=True, text=True, timeout=60, check=True)
        sent = json.loads(sender.stdout.strip().splitlines()[-1])
        got = json.loads(receiver.stdout.readline())
    finally:
        receiver.wait(timeout=30)
    assert got["key"] == keys.vehicle_descriptors(5)
    assert got["sha_wire"] == sent["sha"]  # the bytes that arrived are the bytes that were sent
    assert got["sha"] == sent["sha"]  # and decoding then re-encoding gives them back exactly
    assert got["objects"] == 12


def test_client_buses_pub_sub_presence_and_query(client_bus):
    a, b = client_bus(), client_bus()
    inbox = b.subscribe(keys.all_vehicle_descriptors())
    presence = b.watch_presence(keys.all_vehicle_presence())
    b.serve(keys.map_snapshot(0), lambda: b"snapshot-bytes")
    token = a.declare_token(keys.vehicle_presence(3))
    joined = presence.get(timeout_s=5)
    assert joined.key == keys.vehicle_presence(3) and not joined.deleted
    payload = sample_report(np.random.default_rng(0), objects=3, vehicle_id=3).encode()
    time.sleep(0.2)
    a.put(keys.vehicle_descriptors(3), payload)
    a.put(keys.delivered_uplink(0, 3), b"not for this subscriber")
    got = inbox.get(timeout_s=5)
    assert got.payload == payload and VehicleReport.decode(got.payload).vehicle_id == 3
    assert inbox.get(timeout_s=0.3) is None
    assert a.query(keys.map_snapshot(0)) == [b"snapshot-bytes"]
    token.undeclare()
    left = presence.get(timeout_s=5)
    assert left.deleted


def test_latest_only_inbox_keeps_the_newest():
    with MemoryBus() as bus:
        inbox = bus.subscribe(keys.map_updates(), latest_only=2)
        for i in range(5):
            bus.put(keys.map_updates(), bytes([i]))
        assert [r.payload for r in inbox.drain()] == [b"\x03", b"\x04"]
        assert inbox.dropped == 3


def test_memory_bus_presence_and_wildcards():
    with MemoryBus() as bus:
        token = bus.declare_token(keys.vehicle_presence(1))
        watch = bus.watch_presence(keys.all_vehicle_presence())
        assert watch.get(0).key == keys.vehicle_presence(1)
        token.undeclare()
        assert watch.get(0).deleted
