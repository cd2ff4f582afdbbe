"""Transport: in-process buses through a real router, and two processes exchanging a report."""

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from adamap import keys
from adamap.schema import VehicleReport
from adamap.testing import MemoryBus
from adamap.testing.messages import sample_report
from adamap.transport import Bus, QueuedInbox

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


def test_a_queued_inbox_stamps_each_sample_when_the_router_took_it_in(client_bus):
    """A queued inbox (Zenoh's own queue, no Python callback) through a real router: every
    sample in order, stamped by the router between its put and its pull."""
    sender, receiver = client_bus(), client_bus()
    inbox = receiver.subscribe(keys.all_vehicle_descriptors(), queued=True)
    time.sleep(0.3)
    put_ns = []
    for i in range(20):
        put_ns.append(time.monotonic_ns())
        sender.put(keys.vehicle_descriptors(i), bytes([i]) * 100)
    time.sleep(0.3)  # every sample waits in the queue, unstamped by Python
    pulled_ns = time.monotonic_ns()
    got = [inbox.get(timeout_s=5) for _ in range(20)]
    assert [g.key for g in got] == [keys.vehicle_descriptors(i) for i in range(20)]
    assert [g.payload for g in got] == [bytes([i]) * 100 for i in range(20)]
    assert inbox.stamped == 20 and inbox.unstamped == 0
    slack_ns = 1_000_000  # realtime against monotonic, converted once per pull
    assert all(put - slack_ns <= g.received_ns < pulled_ns - 100_000_000 for put, g in zip(put_ns, got))
    start = time.monotonic()
    assert inbox.get(timeout_s=0.05) is None and time.monotonic() - start >= 0.05
    assert len(inbox) == 0 and inbox.drain() == []


def test_a_queued_inbox_stamps_a_sample_without_a_timestamp_when_it_takes_it():
    class Stamp:
        def get_time_as_ntp64(self):
            return type("NTP64", (), {"as_nanos": lambda _: time.time_ns() - 5_000_000})()

    class Sample:
        def __init__(self, key, stamp):
            self.key_expr, self.timestamp = key, stamp
            self.payload = type("Payload", (), {"to_bytes": lambda _: b"p"})()

    class Handler:
        def __init__(self, samples):
            self.samples = samples

        def try_recv(self):
            return self.samples.pop(0) if self.samples else None

    inbox = QueuedInbox(Handler([Sample("a", Stamp()), Sample("b", None)]), clock_ns=lambda: 42)
    stamped, unstamped = inbox.drain()
    assert abs(time.monotonic_ns() - 5_000_000 - stamped.received_ns) < 2_000_000  # 5 ms before now, monotonic
    assert unstamped.received_ns == 42 and (inbox.stamped, inbox.unstamped) == (1, 1)
    with pytest.raises(ValueError, match="latest_only"):
        Bus.subscribe(None, "k", latest_only=2, queued=True)
