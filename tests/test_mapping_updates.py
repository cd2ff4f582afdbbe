"""Map updates: deltas plus snapshots rebuild the edge's state, for early and late joiners alike."""

import math

import numpy as np

from adamap.config import MappingConfig
from adamap.mapping import GlobalMap, LocalMap, UpdatePublisher
from adamap.mapping.local_map import _plain, predicted_center
from adamap.mapping.updates import KINEMATICS, object_delta
from adamap.mapping.synthetic import SyntheticTraffic, frame_stamp_ns, observe, observation_at
from adamap.schema import MapUpdate, VehicleState

CONFIG = MappingConfig(snapshot_every_frames=4)


def run(frames, *, cavs=12, vehicles=40):
    """Yield (global map, encoded update) per frame of a small synthetic scene."""
    scene = SyntheticTraffic(num_vehicles=vehicles, area_m=150.0, seed=3)
    gmap, publisher = GlobalMap(CONFIG), UpdatePublisher(CONFIG)
    cav_ids = np.arange(cavs)
    for frame in range(frames):
        truth = scene.truth(frame)
        observations = observe(truth, cav_ids, frame=frame, seed=3, per_cav=8)
        if frame in (5, 6):  # a few CAVs go silent: objects get lost, some removed
            observations = [obs for obs in observations if obs.vehicle_id < 6]
        gmap.ingest(frame=frame, stamp_ns=frame_stamp_ns(frame), observations=observations)
        gmap.set_vehicles([VehicleState(int(v), np.append(truth.centers[v], [0, 0, truth.yaws[v]]), frame,
                                        12.5, 3.0, 900, 1.2e6) for v in cav_ids])
        update = publisher.publish(gmap, frame=frame, stamp_ns=frame_stamp_ns(frame), edge_ms=4.0)
        payload = update.encode()
        yield gmap, payload


def test_everything_published_round_trips_through_the_codec():
    for gmap, payload in run(8):
        decoded = MapUpdate.decode(payload)
        assert decoded.encode() == payload


def test_deltas_stay_within_tolerance_of_the_full_state():
    local = LocalMap()
    kinds = []
    for gmap, payload in run(14):
        update = MapUpdate.decode(payload)
        kinds.append(update.kind)
        local.apply(update)
        stamp_ns = update.stamp_ns
        truth = {obj.object_id: obj for obj in gmap.map_objects()}
        assert set(truth) == {obj.object_id for obj in local.objects()}
        for obj in local.objects():
            full = truth[obj.object_id]
            drift = np.abs(predicted_center(obj, now_ns=stamp_ns) - predicted_center(full, now_ns=stamp_ns)).max()
            assert drift <= CONFIG.delta_position_m + 1e-9
            assert abs(math.remainder(obj.yaw_rad - full.yaw_rad, 2 * math.pi)) <= CONFIG.delta_yaw_rad + 1e-9
            assert obj.state == full.state and obj.viewers == full.viewers
            assert obj.shape_quality == full.shape_quality
    assert kinds[0] == "snapshot" and kinds[4] == "snapshot" and kinds[1] == "delta"


def test_late_joiner_equals_the_edge_and_an_early_joiner():
    early, late = LocalMap(), LocalMap()
    edge = None
    for frame, (gmap, payload) in enumerate(run(14)):
        update = MapUpdate.decode(payload)
        early.apply(update)
        if frame >= 6 and (late.has_snapshot or update.kind == "snapshot"):  # joins at 6, catches up at 8
            late.apply(update)
        edge = gmap
    assert late.has_snapshot and late.objects()
    assert late.state_equal(edge.published) and early.state_equal(edge.published)
    assert late.vehicles() and late.vehicle(3).transmission_ms == 12.5


def test_a_delta_before_any_snapshot_is_kept_partial():
    gmap = GlobalMap(MappingConfig())
    gmap.ingest(frame=0, stamp_ns=frame_stamp_ns(0), observations=[observation_at(1, 0.0, 0.0, vx=5.0)])
    gmap.snapshot(0, frame_stamp_ns(0))
    gmap.ingest(frame=1, stamp_ns=frame_stamp_ns(1), observations=[observation_at(1, 0.5, 0.0, vx=6.0, frame=1)])
    delta = MapUpdate.decode(gmap.delta(1, frame_stamp_ns(1)).encode())
    local = LocalMap()
    local.apply(delta)
    (obj,) = local.objects()
    assert obj.object_id == 0 and obj.state == "confirmed" and obj.size_m is None
    assert not local.has_snapshot


def test_removed_objects_leave_the_local_map():
    config = MappingConfig(lost_after_s=0.15, remove_after_s=0.35)
    gmap, local = GlobalMap(config), LocalMap()
    for frame in range(3):
        gmap.ingest(frame=frame, stamp_ns=frame_stamp_ns(frame), observations=[observation_at(1, 0.0, 0.0, frame=frame)])
        local.apply(MapUpdate.decode((gmap.snapshot if frame == 0 else gmap.delta)(frame, frame_stamp_ns(frame)).encode()))
    assert len(local.objects()) == 1
    for frame in range(3, 8):
        gmap.ingest(frame=frame, stamp_ns=frame_stamp_ns(frame), observations=[])
        local.apply(MapUpdate.decode(gmap.delta(frame, frame_stamp_ns(frame)).encode()))
    assert local.objects() == [] and len(gmap) == 0


def test_a_constant_velocity_object_needs_no_kinematic_updates_but_that_it_is_still_seen():
    """A delta carries an object on track only when the subscribers' last-seen time of it is
    `delta_seen_s` old (its kinematics go together: they are referred to that time)."""
    def published(config):
        gmap, fields = GlobalMap(config), []
        for frame in range(10):
            x = 10.0 * frame * 0.1
            gmap.ingest(frame=frame, stamp_ns=frame_stamp_ns(frame), observations=[observation_at(1, x, 0.0, vx=10.0, frame=frame)])
            update = (gmap.snapshot if frame == 0 else gmap.delta)(frame, frame_stamp_ns(frame))
            fields.append(sorted(name for obj in update.objects for name in obj.changed_fields()))
        return fields

    assert published(MappingConfig(delta_covariance_rel=10.0, delta_seen_s=10.0))[-3:] == [[], [], []]
    fields = published(MappingConfig(delta_covariance_rel=10.0, delta_seen_s=0.2))[-4:]
    assert sorted(fields) == [[], [], sorted(KINEMATICS), sorted(KINEMATICS)] and fields[0] != fields[1] != fields[2]  # every 0.2 s


def test_publisher_sends_snapshots_periodically_and_on_request():
    publisher = UpdatePublisher(MappingConfig(snapshot_every_frames=3))
    gmap = GlobalMap(MappingConfig())
    kinds = []
    for frame in range(8):
        if frame == 4:
            publisher.request_snapshot()
        kinds.append(publisher.publish(gmap, frame=frame, stamp_ns=frame_stamp_ns(frame)).kind)
    assert kinds == ["snapshot", "delta", "delta", "snapshot", "snapshot", "delta", "delta", "snapshot"]


def test_the_map_wide_delta_follows_the_per_object_rules():
    """`GlobalMap.delta` (every object at once) carries exactly what `object_delta` gives per object."""
    config = MappingConfig(shape_resends_per_delta=0)  # no resends: map_objects() is then what delta sends
    scene = SyntheticTraffic(num_vehicles=40, area_m=150.0, seed=5)
    gmap, cav_ids = GlobalMap(config), np.arange(10)
    changed_fields = set()
    for frame in range(12):
        stamp_ns = frame_stamp_ns(frame)
        observations = observe(scene.truth(frame), cav_ids, frame=frame, seed=5, per_cav=8)
        if frame in (4, 5, 6):  # some CAVs go silent: objects age, get lost, come back
            observations = [obs for obs in observations if obs.vehicle_id < 4]
        gmap.ingest(frame=frame, stamp_ns=stamp_ns, observations=observations)
        expected = {}
        for current in gmap.map_objects():
            change = object_delta(current, gmap.published.object(current.object_id), now_ns=stamp_ns, config=config)
            if change is not None:
                expected[change.object_id] = change
        update = gmap.delta(frame, stamp_ns)
        got = {obj.object_id: obj for obj in update.objects}
        assert set(got) == set(expected), frame
        for object_id, obj in got.items():
            assert _plain(obj) == _plain(expected[object_id]), (frame, object_id)
            if frame:
                changed_fields |= set(obj.changed_fields())
    # the scene exercises more than the kinematics
    assert {"center_m", "kalman_covariance", "state", "viewers", "shape_points"} <= changed_fields
