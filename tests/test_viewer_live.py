"""The live viewer loop over the in-memory bus: snapshot first, latest-only, stop tick."""

from __future__ import annotations

import json
import uuid

import numpy as np
import pytest
import rerun as rr

from adamap import keys
from adamap.schema import Tick
from adamap.testing import MemoryBus
from adamap.viewer import MapLogger, MapState, ViewerLoop, run_viewer
from adamap.viewer.synthetic import synthetic_run


@pytest.fixture(autouse=True)
def strict():
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(False)


def _logger(tmp_path) -> MapLogger:
    rec = rr.RecordingStream("adamap-test", recording_id=str(uuid.uuid4()))
    rec.save(str(tmp_path / "live.rrd"))
    return MapLogger(rec)


def _expected(run) -> MapState:
    state = MapState()
    for frame in run:
        state.apply(frame.update)
    return state


def test_late_joiner_catches_up_from_a_snapshot_and_stops_on_the_tick(tmp_path):
    run = synthetic_run(frames=8, cars=8, cavs=3, snapshot_every=100)
    snapshot_state = _expected(run[:5])
    bus = MemoryBus()
    asked = []

    def answer_snapshot():
        # The fleet goes on while the viewer catches up: frames 5.. arrive after the snapshot of frame 4.
        asked.append(True)
        if len(asked) == 1:
            for frame in run[3:]:  # 3 and 4 are older than the snapshot: skipped
                bus.put(keys.map_updates(), frame.update.encode())
                bus.put(keys.records("edge"), json.dumps(frame.edge_row).encode())
            bus.put(keys.clock(), Tick(frame=0, stamp_ns=0, run_id="t", stop=True).encode())
        return _snapshot_of(snapshot_state, run[4]).encode()

    bus.serve(keys.map_snapshot(0), answer_snapshot)
    logger = _logger(tmp_path)
    stats = run_viewer(bus, logger, latest_only=16)
    want = _expected(run)
    assert stats.stopped_by_tick and stats.snapshots == 1 and stats.skipped_stale == 2
    assert stats.updates == 3 and stats.edge_records == 5
    assert set(logger.state.objects) == set(want.objects)
    for object_id, obj in want.objects.items():
        np.testing.assert_allclose(logger.state.objects[object_id].center_m, obj.center_m)
    assert len(bus.published) == 5 + 5 + 1  # only what the fleet put: the viewer puts nothing


def test_latest_only_drops_the_backlog_and_resyncs_from_a_snapshot(tmp_path):
    run = synthetic_run(frames=10, cars=6, cavs=2, snapshot_every=100)
    bus = MemoryBus()
    newest = {"state": _expected(run[:1]), "frame": run[0]}
    bus.serve(keys.map_snapshot(0), lambda: _snapshot_of(newest["state"], newest["frame"]).encode())
    loop = ViewerLoop(bus, _logger(tmp_path), latest_only=2)
    assert loop.catch_up() and loop.applied_frame == 0
    for frame in run[1:]:  # the viewer is busy: 9 updates arrive, the inbox keeps the newest 2
        bus.put(keys.map_updates(), frame.update.encode())
    newest.update(state=_expected(run[:8]), frame=run[7])
    assert loop.step(timeout_s=0.0)
    assert loop.stats.dropped == 7 and loop.stats.resyncs == 1
    assert loop.stats.snapshots == 2 and loop.stats.updates == 2
    want = _expected(run)
    assert set(loop.logger.state.objects) == set(want.objects)
    for object_id, obj in want.objects.items():
        np.testing.assert_allclose(loop.logger.state.objects[object_id].center_m, obj.center_m)
    bus.put(keys.clock(), Tick(frame=0, stamp_ns=0, run_id="t", stop=True).encode())
    assert not loop.step(timeout_s=0.0)


def test_the_viewer_only_subscribes(tmp_path):
    run = synthetic_run(frames=3)
    bus = MemoryBus()
    loop = ViewerLoop(bus, _logger(tmp_path), latest_only=4, reports=True)
    for frame in run:
        for report in frame.reports:
            bus.put(keys.vehicle_descriptors(report.vehicle_id), report.encode())
        bus.put(keys.map_updates(), frame.update.encode())
    bus.put(keys.map_updates(), b"not a map update")
    published = len(bus.published)
    loop.step(timeout_s=0.0)
    assert len(bus.published) == published  # the viewer puts nothing
    assert loop.stats.reports == sum(len(f.reports) for f in run) and loop.refusals.total == 1


def _snapshot_of(state: MapState, frame):
    from adamap.schema import MapUpdate

    return MapUpdate(frame=frame.update.frame, stamp_ns=frame.update.stamp_ns, kind="snapshot", cell_id=0,
                     objects=list(state.objects.values()), removed=[], vehicles=list(state.vehicles.values()))


def test_over_zenoh_the_viewer_catches_up_and_follows(tmp_path, client_bus):
    import threading
    import time

    run = synthetic_run(frames=4, cars=6, cavs=2, snapshot_every=100)
    edge, viewer_bus = client_bus(), client_bus()
    edge.serve(keys.map_snapshot(0), lambda: _snapshot_of(_expected(run[:2]), run[1]).encode())
    time.sleep(0.3)
    logger = _logger(tmp_path)
    result = {}
    thread = threading.Thread(target=lambda: result.update(stats=run_viewer(viewer_bus, logger, poll_s=0.05)))
    thread.start()
    deadline = time.monotonic() + 10
    while logger.state.frame < 1 and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.3)  # the viewer's subscriptions reach the router
    for frame in run[2:]:
        edge.put(keys.map_updates(), frame.update.encode())
    while logger.state.frame < 3 and time.monotonic() < deadline:
        time.sleep(0.05)
    edge.put(keys.clock(), Tick(frame=0, stamp_ns=0, run_id="t", stop=True).encode())
    thread.join(timeout=10)
    assert not thread.is_alive()
    assert result["stats"].snapshots == 1 and result["stats"].stopped_by_tick
    assert set(logger.state.objects) == set(_expected(run).objects)
