"""Backpressure: a slow viewer and a stalled vehicle agent do not hold up the edge or the others.

A viewer whose Zenoh callback sleeps 3 s per map update (the worst a subscriber can do) joins
the fleet: the edge's frame times stay those of the clean run, while the viewer falls behind.
Then one vehicle agent is paused (SIGSTOP) for two frames: the edge closes those frames at its
deadline, the other agent's vehicles report every frame with their usual compute, and when the
paused agent goes on it skips the frames that closed without it (latest-only ticks) instead of
working through stale ones (at most one stale frame).
"""

import signal
import statistics
import subprocess
import sys
from pathlib import Path

import pytest

from harness import DEADLINE_MS, drive, edge_frames, running_fleet, with_changes
from adamap.records import vehicle_diagnostics
from adamap.records import read_jsonl

pytestmark = pytest.mark.slow

FRAMES, STALL = 8, (4, 5)
SLOW_S = 3.0
PAUSED = "vehicles-1"
SUBSCRIBER = Path(__file__).parent / "procs" / "slow_subscriber.py"


@pytest.fixture(scope="module")
def pressed(baseline):
    config = with_changes(baseline[0], fleet__frames=FRAMES)

    def slow_viewer(fleet):
        return [subprocess.Popen([sys.executable, str(SUBSCRIBER), fleet.endpoint, str(SLOW_S),
                                  str(fleet.run_dir / "slow-viewer.jsonl")], start_new_session=True)]

    def before(frame):
        if frame == STALL[0]:
            fleet.kill(PAUSED, sig=signal.SIGSTOP)
        if frame == STALL[-1] + 1:
            fleet.kill(PAUSED, sig=signal.SIGCONT)

    with running_fleet(config, label="backpressure", also=slow_viewer) as (fleet, bus, clock):
        seen = drive(clock, range(FRAMES), before=before)
        published = len(edge_frames(fleet.run_dir))
        viewer_got = len(read_jsonl(fleet.run_dir / "slow-viewer.jsonl"))
    return fleet, seen, published, viewer_got


def test_slow_viewer_does_not_delay_the_edge(baseline, pressed):
    _, baseline_dir, _, _ = baseline
    fleet, _, published, viewer_got = pressed
    clean = [r["wall_ms"] for r in edge_frames(baseline_dir)][1:STALL[0]]
    slowed = [r["wall_ms"] for r in edge_frames(fleet.run_dir)][1:STALL[0]]
    assert viewer_got < published  # the viewer really fell behind...
    assert statistics.median(slowed) < 1.5 * statistics.median(clean) + 300  # ...and the edge did not wait for it


def test_stalled_agent_is_bounded_by_the_deadline(pressed):
    fleet, seen, _, _ = pressed
    assert all(seen.updated.values()), seen.updated
    for frame in STALL:
        assert DEADLINE_MS / 1e3 <= seen.wall_s[frame] < 1.5 * DEADLINE_MS / 1e3 + 1.0
    assert all(p.returncode == 0 for p in fleet.procs.procs.values())


def test_others_keep_their_pace_and_the_stalled_agent_skips_stale_frames(pressed):
    fleet, _, _, _ = pressed
    rows = vehicle_diagnostics(fleet.run_dir)
    paused, others = set(fleet.groups[1]), set(fleet.groups[0])
    assert {(r["vehicle_id"], r["frame"]) for r in rows if r["vehicle_id"] in others} == {(v, f) for v in others for f in range(FRAMES)}
    paused_frames = {r["frame"] for r in rows if r["vehicle_id"] in paused}
    # On waking, the paused agent may still take one stale tick whose map update Zenoh had not yet
    # handed it; after that it skips to the current frame.
    assert set(range(STALL[0])) | set(range(STALL[-1] + 1, FRAMES)) <= paused_frames
    assert len(paused_frames & set(STALL)) <= 1
    log = (fleet.run_dir / f"{PAUSED}.out").read_text()
    assert "skips frame" in log or "ticks skipped" in log
