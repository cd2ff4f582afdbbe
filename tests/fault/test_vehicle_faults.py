"""A vehicle agent killed mid-run, over an uplink that loses 10 % of the reports.

Killed: its vehicles' liveliness tokens go, the edge stops waiting for them (frames close
without a deadline), and objects only they saw age out of the map. Losses: every frame is
processed all the same, each loss is counted (emulator log, edge records, summary) and latency
is reported for what arrived.
"""

import signal

import pytest

from adamap.edge import published_state
from adamap.records import read_jsonl, read_records, summarize
from adamap.schema import MapUpdate
from adamap.viewer import MAP_UPDATES, read_map_updates
from harness import DEADLINE_MS, drive, fault_config, log_text, running_fleet

pytestmark = pytest.mark.slow

FRAMES, KILL_AT = 10, 4
KILLED = "vehicles-1"


@pytest.fixture(scope="module")
def lossy(tmp_path_factory, weights):
    # 8 CAVs (4 per agent): about 56 reports, so a 10 % loss rate loses none with odds of 0.3 %
    config = fault_config(tmp_path_factory.mktemp("vehicles"), weights, cavs=8, per_process=4, frames=FRAMES,
                          channel__loss_rate=0.1, mapping__lost_after_s=0.2, mapping__remove_after_s=0.4)
    with running_fleet(config, label="vehicle-faults") as (fleet, bus, clock):
        seen = drive(clock, range(FRAMES), before=lambda f: fleet.kill(KILLED, sig=signal.SIGKILL) if f == KILL_AT else None)
    return fleet, seen


def test_every_frame_is_processed(lossy):
    fleet, seen = lossy
    assert all(seen.updated.values()), seen.updated
    survivors = [name for name in fleet.procs.procs if name != KILLED]
    assert all(fleet.procs.procs[name].returncode == 0 for name in survivors)


def test_killed_vehicles_leave_and_are_not_waited_for(lossy):
    fleet, seen = lossy
    killed = fleet.groups[1]
    edge_log = log_text(fleet.run_dir, "edge")
    assert all(f"vehicle {v} left" in edge_log for v in killed)
    assert "deadline passed" not in edge_log
    assert max(seen.wall_s[f] for f in range(KILL_AT, FRAMES)) < DEADLINE_MS / 1e3
    frames_of = {v: {r.frame for r in read_records(fleet.run_dir) if r.vehicle_id == v} for v in fleet.cav_ids}
    for v in killed:
        assert frames_of[v] == set(range(KILL_AT))
    for v in fleet.groups[0]:
        assert frames_of[v] == set(range(FRAMES))


def test_objects_only_the_killed_vehicles_saw_age_out(lossy):
    fleet, _ = lossy
    killed = set(fleet.groups[1])
    updates = [MapUpdate.decode(p) for p in read_map_updates(fleet.run_dir / MAP_UPDATES)]
    at_kill = published_state([u for u in updates if u.frame < KILL_AT])
    theirs = {o.object_id for o in at_kill.objects() if o.viewers and set(o.viewers) <= killed}
    assert theirs, "no object was seen only by the killed vehicles"
    final = published_state(updates)
    for object_id in theirs:
        obj = final.object(object_id)
        assert obj is None or set(obj.viewers or []) - killed, f"object {object_id} did not age out"


def test_losses_are_counted_and_latency_reported_for_the_rest(lossy):
    fleet, _ = lossy
    emulated = read_jsonl(fleet.run_dir / "emulator-messages.jsonl")
    records = read_records(fleet.run_dir)
    lost = sum(row["lost"] for row in emulated)
    assert 0 < lost < len(emulated)
    assert sum(r.lost for r in records) == lost
    assert {(r.vehicle_id, r.frame) for r in records} == {(row["vehicle_id"], row["frame"]) for row in emulated}
    summary = summarize(records)
    assert summary["lost"] == lost
    arrived = [r for r in records if not r.lost]
    assert all(r.total_ms > 0 and r.edge_ms > 0 for r in arrived)
    assert all(r.edge_ms == 0 and r.objects_sent == 0 for r in records if r.lost)
