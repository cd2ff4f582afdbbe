"""Restart the router (the channel emulator is the router): every agent reconnects and goes on.

The Zenoh clients keep retrying their endpoint (`connect/timeout_ms: -1`); after the router is
back they re-declare their subscriptions and liveliness tokens by themselves, the edge and the
clock see the vehicles again, and the frames go on with reports delivered by the new emulator.
"""

import re
import signal
import time

import pytest

from adamap.records import read_jsonl, read_records
from harness import drive, fault_config, log_text, running_fleet

pytestmark = pytest.mark.slow

FRAMES, RESTART_AT = 6, 3


@pytest.fixture(scope="module")
def rerouted(tmp_path_factory, weights):
    config = fault_config(tmp_path_factory.mktemp("router"), weights, frames=FRAMES)
    with running_fleet(config, label="router-restart") as (fleet, bus, clock):
        before = drive(clock, range(RESTART_AT))
        fleet.kill("emulator", sig=signal.SIGKILL)
        time.sleep(1.0)
        fleet.start("emulator")
        start = time.monotonic()
        fleet.wait_ready(bus, timeout_s=120.0)
        clock.poll()
        reconnect_s = time.monotonic() - start
        _edge_sees(fleet, timeout_s=60.0)
        after = drive(clock, range(RESTART_AT, FRAMES))
    return fleet, before, after, reconnect_s


def _edge_sees(fleet, *, timeout_s: float) -> None:
    """Wait until the edge's log has every vehicle present again after it saw its token go: a
    frame the edge closed without a vehicle it does not see yet would drop that vehicle's report."""
    deadline = time.monotonic() + timeout_s
    while True:
        state = {}
        for vehicle_id, event in re.findall(r"vehicle (\d+) (left|present)", log_text(fleet.run_dir, "edge")):
            state[int(vehicle_id)] = event
        gone = [v for v in fleet.cav_ids if state.get(v) != "present"]
        if not gone:
            return
        assert time.monotonic() < deadline, f"the edge does not see vehicles {gone} again"
        time.sleep(0.1)


def test_agents_reconnect_and_go_on(rerouted):
    fleet, before, after, reconnect_s = rerouted
    assert all(before.updated.values()) and all(after.updated.values()), (before.updated, after.updated)
    assert reconnect_s < 60
    assert all(p.returncode == 0 for p in fleet.procs.procs.values())
    assert ("emulator", -signal.SIGKILL) in fleet.procs.retired


def test_reports_after_the_restart_are_delivered(rerouted):
    fleet, _, _, _ = rerouted
    records = {(r.vehicle_id, r.frame) for r in read_records(fleet.run_dir)}
    assert {(v, f) for v in fleet.cav_ids for f in range(FRAMES)} == records
    emulated = {(row["vehicle_id"], row["frame"]) for row in read_jsonl(fleet.run_dir / "emulator-messages.jsonl")}
    assert emulated == records
