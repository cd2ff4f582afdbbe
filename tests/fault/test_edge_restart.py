"""Kill the edge agent mid-run and start it again (with `--resume`).

The vehicles keep running while the edge is down (the clock goes on once every live vehicle
published a frame), the restarted edge restores its map from the run folder's map-update log,
keeps the old object ids, sends a snapshot with its first update, and the fleet is back to a map
update per frame within 3 frames of the edge's return.
"""

import signal
import time

import pytest

from adamap.schema import MapUpdate
from adamap.viewer import MAP_UPDATES, read_map_updates
from harness import drive, edge_frames, fault_config, log_text, running_fleet

pytestmark = pytest.mark.slow

KILL_AT = 3
"""The edge is killed after the map update of frame KILL_AT - 1."""
FRAMES = 40
"""Frames of the fleet: room for the frames run while the edge is down and four after its return."""
DOWN_FRAMES = 5
"""Frames the vehicles run with the edge down before the clock waits for it to come back."""


@pytest.fixture(scope="module")
def restarted(tmp_path_factory, weights):
    # Objects are kept 10 s unseen, so that the map from before the kill outlives the restart
    # and the restored objects meet their next reports. The vehicles run DOWN_FRAMES frames with
    # no edge, then the clock waits for it: how far the objects moved meanwhile (what the restored
    # map must predict) does not depend on how long the edge took to start on a loaded machine.
    config = fault_config(tmp_path_factory.mktemp("edge"), weights, frames=FRAMES, mapping__remove_after_s=10.0)
    with running_fleet(config, label="edge-restart") as (fleet, bus, clock):
        before = drive(clock, range(KILL_AT))
        fleet.kill("edge", sig=signal.SIGKILL)
        killed_s = time.monotonic()
        while clock.edge_live and time.monotonic() - killed_s < 10:  # the killed edge's token is gone
            time.sleep(0.02)
            clock.poll()
        fleet.start("edge", resume=True)
        frame, back_at, during = KILL_AT, None, {}
        while back_at is None or frame < back_at + 4:
            clock.poll()
            if back_at is None and clock.edge_live:
                back_at = frame
            if back_at is None and frame >= KILL_AT + DOWN_FRAMES:
                time.sleep(0.02)  # the vehicles have run on long enough: wait for the edge
                assert time.monotonic() - killed_s < 180, "the edge did not come back"
                continue
            seen = drive(clock, [frame])
            during[frame] = seen.updated[frame]
            if back_at is None and during[frame]:
                back_at = frame  # the edge came up while this frame ran
            frame += 1
            assert frame < FRAMES - 2 and time.monotonic() - killed_s < 180, "the edge did not come back"
    return fleet, before, during, back_at


def test_vehicles_keep_running_while_the_edge_is_down(restarted):
    fleet, _, during, back_at = restarted
    from adamap.records import vehicle_diagnostics

    frames = {(row["vehicle_id"], row["frame"]) for row in vehicle_diagnostics(fleet.run_dir)}
    assert {(v, f) for v in fleet.cav_ids for f in during} <= frames
    assert back_at > KILL_AT  # some frames ran with no edge at all
    assert not any(during[f] for f in range(KILL_AT, back_at))


def test_fleet_continues_within_three_frames(restarted):
    fleet, before, during, back_at = restarted
    assert all(before.updated.values())
    first = min(f for f, ok in during.items() if ok)
    assert first <= back_at + 3
    assert all(during[f] for f in during if f >= first)
    assert all(code == 0 for code in (p.returncode for p in fleet.procs.procs.values()))
    assert ("edge", -signal.SIGKILL) in fleet.procs.retired


def test_restarted_edge_resumes_its_map(restarted):
    fleet, _, during, _ = restarted
    updates = [MapUpdate.decode(p) for p in read_map_updates(fleet.run_dir / MAP_UPDATES)]
    old = [u for u in updates if u.frame < KILL_AT]
    new = [u for u in updates if u.frame >= KILL_AT]
    first_new = min(u.frame for u in new)
    assert "snapshot" in [u.kind for u in new if u.frame == first_new]
    old_ids = {o.object_id for u in old for o in u.objects}
    kept = {o.object_id for u in new if u.frame == first_new and u.kind == "snapshot" for o in u.objects} & old_ids
    assert kept, "no object of the map before the kill came back under its id"
    matched_again = {o.object_id for u in new if u.frame > first_new for o in u.objects
                     if o.last_seen_ns is not None and o.last_seen_ns >= first_new * 100_000_000} & kept
    assert matched_again, "no restored object was matched by a report after the restart"
    fresh = {o.object_id for u in new for o in u.objects} - old_ids
    assert all(i > max(old_ids) for i in fresh)  # new objects never reuse an old id
    assert "resumed from" in log_text(fleet.run_dir, "edge")
    rows = edge_frames(fleet.run_dir)
    assert {f for f, ok in during.items() if ok} <= {r["frame"] for r in rows}
