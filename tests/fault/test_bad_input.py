"""Bad input into a running fleet: a corpus of malformed messages on every key the agents
subscribe (raw uplink, delivered uplink, clock, map updates, presence), between every two frames.

Nothing crashes, each bad message is refused and counted in the run's `refused.jsonl` by every
process that receives it, and the map, frame by frame, equals the map of the same run without
them: the same objects with the same labels and states, their centres within 5 cm. (Not the
same ids to the millimetre: a lock-step report arrives at its measured compute time plus its
emulated delay on the slot grid, so a millisecond of compute jitter can move it into the edge's
next batch, and the object it creates then gets another id and a slightly different first fix.)
"""

import collections
import time

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from adamap import keys
from conftest import BASELINE_FRAMES
from corpus import corpus
from harness import drive, edge_frames, map_by_frame, refused, running_fleet

pytestmark = pytest.mark.slow

SUBSCRIBERS = {
    "vehicle": ["emulator"],
    "cell": ["edge"],
    "clock": ["edge", "emulator", "vehicles-0", "vehicles-1"],
    "map": ["vehicles-0", "vehicles-1"],
}
"""Which processes decode (and so must refuse) a message on each key family."""
BOGUS_TOKEN = "adamap/presence/vehicle/not-a-number"


def _family(key: str) -> str:
    return key.split("/")[1]


def _inject(bus, messages) -> None:
    for key, payload, _why in messages:
        bus.put(key, payload)
        if key == keys.clock():
            time.sleep(0.1)  # ticks are latest-only in the agents: let each one be read (and refused)


@pytest.fixture(scope="module")
def fuzzed(baseline):
    config, _, _, _ = baseline
    sent: collections.Counter = collections.Counter()
    with running_fleet(config, label="fuzzed") as (fleet, bus, clock):
        bus.declare_token(BOGUS_TOKEN)

        def before(frame):
            messages = corpus(vehicle_id=fleet.cav_ids[0], frame=frame, oversize=frame == 1)
            _inject(bus, messages)
            sent.update(key for key, _, _ in messages)

        seen = drive(clock, range(BASELINE_FRAMES), before=lambda f: before(f) if f > 0 else None)
        time.sleep(1.0)  # the last round's refusals reach the files
        clock_refused = clock.refusals.total
    return fleet, seen, sent, clock_refused


def test_nothing_crashes_and_every_frame_is_processed(fuzzed):
    fleet, seen, _, _ = fuzzed
    assert all(seen.updated.values()), seen.updated
    assert all(p.returncode == 0 for p in fleet.procs.procs.values()), {n: p.returncode for n, p in fleet.procs.procs.items()}
    assert [row["frame"] for row in edge_frames(fleet.run_dir)] == list(range(BASELINE_FRAMES))


def test_each_bad_message_is_refused_by_every_receiver(fuzzed):
    fleet, _, sent, clock_refused = fuzzed
    rows = refused(fleet.run_dir)
    got = collections.Counter((row["process"], row["key"]) for row in rows)
    expected = collections.Counter()
    for key, count in sent.items():
        for process in SUBSCRIBERS[_family(key)]:
            expected[(process, key)] += count
    expected[("edge", BOGUS_TOKEN)] += 1
    assert got == expected
    assert all(row["reason"] for row in rows)
    assert clock_refused == sent[keys.map_updates()] + 1  # the test's own clock refuses them too (and the token)


def test_map_equals_the_map_without_bad_messages(baseline, fuzzed):
    _, baseline_dir, _, _ = baseline
    fleet, _, _, _ = fuzzed
    clean, dirty = map_by_frame(baseline_dir), map_by_frame(fleet.run_dir)
    assert sorted(clean) == sorted(dirty) == list(range(BASELINE_FRAMES))
    for frame in clean:
        assert _same_objects(clean[frame], dirty[frame], tolerance_m=0.05), frame
    assert [len(r["object_ids"]) for r in edge_frames(fleet.run_dir)] == [len(r["object_ids"]) for r in edge_frames(baseline_dir)]


def _same_objects(a: dict, b: dict, *, tolerance_m: float) -> bool:
    """Whether two maps {id: (centre, label, state)} hold the same objects whatever their ids:
    paired by centre (an optimal assignment), equal labels and states, centres within `tolerance_m`."""
    if len(a) != len(b):
        return False
    left, right = list(a.values()), list(b.values())
    if not left:
        return True
    gaps = np.linalg.norm(np.array([c for c, _, _ in left])[:, None] - np.array([c for c, _, _ in right])[None], axis=2)
    rows, cols = linear_sum_assignment(gaps)
    return all(gaps[i, j] <= tolerance_m and left[i][1:] == right[j][1:] for i, j in zip(rows, cols))
