"""The viewer's logger: a short synthetic run logged in strict mode, read back from the .rrd."""

from __future__ import annotations

import uuid

import numpy as np
import pytest
import rerun as rr

from adamap.schema import MapObject, MapUpdate, VehicleState
from adamap.viewer import MapLogger, MapState, MapUpdateLog, default_blueprint, read_map_updates
from adamap.viewer.readback import latest, recording_rows
from adamap.viewer.synthetic import synthetic_layout, synthetic_run


@pytest.fixture(autouse=True)
def strict():
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(False)


def _recording(path):
    rec = rr.RecordingStream("adamap-test", recording_id=str(uuid.uuid4()))
    rec.save(str(path))
    return rec


def _log_run(path, run, *, reports=True):
    rec = _recording(path)
    rec.send_blueprint(default_blueprint())
    logger = MapLogger(rec)
    logger.log_layout(synthetic_layout())
    logger.log_base_stations([(0.0, 0.0)])
    for frame in run:
        if reports:
            for report in frame.reports:
                logger.log_report(report)
        logger.log_update(frame.update)
        logger.log_edge_record(frame.edge_row)
    rec.flush()
    rec.disconnect()
    return logger


def _boxes(rows, entity):
    centers = latest(rows, entity, "Boxes3D:centers")
    halves = latest(rows, entity, "Boxes3D:half_sizes")
    return np.array(centers, float), np.array(halves, float)


def test_entities_boxes_and_series_match_the_map(tmp_path):
    run = synthetic_run(frames=6, cars=8, cavs=3)
    logger = _log_run(tmp_path / "run.rrd", run)
    rows = recording_rows(tmp_path / "run.rrd")
    final = MapState()
    for frame in run:
        final.apply(frame.update)
    assert set(final.objects) == set(logger.state.objects)
    for object_id, obj in final.objects.items():
        centers, halves = _boxes(rows, f"/world/objects/{object_id}")
        np.testing.assert_allclose(centers[0], obj.center_m, atol=1e-4)
        np.testing.assert_allclose(halves[0], np.asarray(obj.size_m) / 2, atol=1e-4)
        label = latest(rows, f"/world/objects/{object_id}", "Boxes3D:labels")[0]
        assert f"#{object_id}" in label and "p=0." in label
        assert latest(rows, f"/world/objects/{object_id}/cloud", "Points3D:positions") is not None
    for vehicle_id in final.vehicles:
        assert f"/world/cavs/{vehicle_id}" in rows
        assert len(latest(rows, f"/world/cavs/{vehicle_id}/range", "LineStrips3D:strips")[0]) == 73
        series = [r for r in rows[f"/metrics/latency_ms/{vehicle_id}"] if r.get("Scalars:scalars") is not None]
        assert [r["frame"] for r in series] == list(range(len(run)))
    assert rows["/world/town/roads"][0]["static"]
    assert len(latest(rows, "/world/town/buildings", "Boxes3D:centers")) == 4
    assert "/world/base_stations" in rows
    assert len([r for r in rows["/metrics/edge/total_ms_max"] if r.get("Scalars:scalars")]) == len(run)


def test_latency_is_the_sum_of_the_reported_parts(tmp_path):
    run = synthetic_run(frames=3, cars=6, cavs=2)
    _log_run(tmp_path / "run.rrd", run)
    rows = recording_rows(tmp_path / "run.rrd")
    last = run[-1]
    for state, report in zip(last.update.vehicles, last.reports):
        logged = latest(rows, f"/metrics/latency_ms/{state.vehicle_id}", "Scalars:scalars")[0]
        want = state.transmission_ms + state.edge_ms + report.timings_ms["compute_ms"]
        assert logged == pytest.approx(want, rel=1e-6)


def test_a_removed_object_is_cleared(tmp_path):
    run = synthetic_run(frames=6, cars=8, cavs=3)
    removed = {oid for frame in run for oid in frame.update.removed}
    assert removed, "the synthetic run removes a car"
    _log_run(tmp_path / "run.rrd", run)
    rows = recording_rows(tmp_path / "run.rrd")
    for object_id in removed:
        last = rows[f"/world/objects/{object_id}"][-1]
        assert last.get("Clear:is_recursive") == [True]
        removal_frame = next(f.update.frame for f in run if object_id in f.update.removed)
        assert last["frame"] == removal_frame


def test_boxes_coloured_by_the_rf_of_the_matching_descriptor(tmp_path):
    run = synthetic_run(frames=2, cars=6, cavs=2)
    logger = _log_run(tmp_path / "run.rrd", run)
    rows = recording_rows(tmp_path / "run.rrd")
    from adamap.viewer.style import NOT_SELECTED, rf_color

    last = run[-1]
    sent = {}
    for report in last.reports:
        for d in report.objects:
            sent[100 + d.track_id] = rf_color(d.rf, d.shape_codec)
    for object_id in logger.state.objects:
        color = latest(rows, f"/world/objects/{object_id}", "Boxes3D:colors")[0]
        rgb = tuple((color >> shift) & 0xFF for shift in (24, 16, 8))
        if object_id in sent:
            assert logger.matched[object_id][2] == last.update.frame
            assert rgb == sent[object_id]
        else:
            assert rgb == NOT_SELECTED
    reported = latest(rows, f"/world/cavs/{last.reports[0].vehicle_id}/reported", "Boxes3D:centers")
    assert len(reported) == len(last.reports[0].objects)


def test_snapshot_replaces_and_delta_sets_fields():
    state = MapState()
    box = dict(center_m=np.zeros(3), yaw_rad=0.0, size_m=np.ones(3), label="sedan", state="confirmed")
    state.apply(MapUpdate(frame=0, stamp_ns=0, kind="snapshot", cell_id=0,
                          objects=[MapObject(object_id=1, **box), MapObject(object_id=2, **box)], removed=[], vehicles=[]))
    changes = state.apply(MapUpdate(frame=1, stamp_ns=1, kind="delta", cell_id=0,
                                    objects=[MapObject(object_id=1, center_m=np.array([1.0, 0, 0]))], removed=[2],
                                    vehicles=[VehicleState(vehicle_id=5, pose=np.zeros(6), frame=1, transmission_ms=1.0,
                                                           edge_ms=1.0, size_bytes=10, rate_bps=1.0)]))
    assert changes.changed == {1} and changes.removed == {2} and changes.vehicles == {5}
    assert state.objects[1].label == "sedan" and state.objects[1].center_m[0] == 1.0
    assert len(state.trail(1)) == 2
    changes = state.apply(MapUpdate(frame=2, stamp_ns=2, kind="snapshot", cell_id=0,
                                    objects=[MapObject(object_id=3, **box)], removed=[], vehicles=[]))
    assert set(state.objects) == {3} and changes.removed == {1} and changes.vehicles_gone == {5}
    cloud = np.zeros((4, 3), np.float16)
    again = MapUpdate(frame=3, stamp_ns=3, kind="snapshot", cell_id=0,
                      objects=[MapObject(object_id=3, shape_points=cloud, **box)], removed=[], vehicles=[])
    assert state.apply(again).shape_changed == {3}
    assert state.apply(again).shape_changed == set()  # the same cloud again: not re-logged


def test_map_update_log_round_trip_ignores_a_torn_tail(tmp_path):
    run = synthetic_run(frames=3)
    path = tmp_path / "map-updates.msgpack"
    with MapUpdateLog(path) as log:
        for frame in run:
            log.append(frame.update.encode())
    with open(path, "ab") as f:
        f.write(b"\x10\x00\x00\x00abc")
    payloads = read_map_updates(path)
    assert [MapUpdate.decode(p).frame for p in payloads] == [0, 1, 2]
