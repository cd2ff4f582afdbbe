"""Predictive matching: the predicted location, not the last observed one, decides."""

import numpy as np

from adamap.config import MappingConfig
from adamap.mapping import GlobalMap
from adamap.mapping.matching import cluster_unmatched, match_to_objects
from adamap.mapping.synthetic import frame_stamp_ns, observation_at


def ids_at(global_map, points):
    objects = {obj.object_id: obj for obj in global_map.map_objects()}
    result = []
    for x, y in points:
        distance = {oid: np.hypot(o.center_m[0] - x, o.center_m[1] - y) for oid, o in objects.items()}
        result.append(min(distance, key=distance.get))
    return result


def test_two_cars_crossing_keep_their_identities():
    """Cars on perpendicular roads pass the same point 0.1 s apart; nearest-last would swap them."""
    config = MappingConfig(match_gate_m=2.5)
    gmap = GlobalMap(config)
    speed = 10.0
    first = None
    for frame in range(12):
        t = frame * 0.1
        a = (-5.0 + speed * t, 0.0)  # eastbound, at the crossing at t = 0.5
        b = (0.0, -6.0 + speed * t)  # northbound, at the crossing at t = 0.6
        gmap.ingest(frame=frame, stamp_ns=frame_stamp_ns(frame), observations=[
            observation_at(1, *a, vx=speed, frame=frame), observation_at(2, *b, vy=speed, frame=frame)])
        ids = ids_at(gmap, [a, b])
        first = first or ids
        assert ids == first and ids[0] != ids[1]
    assert len(gmap) == 2


def test_car_unseen_for_three_frames_is_matched_ahead():
    """After a 3-frame gap a 15 m/s car is 6 m from its last sighting: only prediction matches it."""
    config = MappingConfig(match_gate_m=2.5)
    gmap = GlobalMap(config)
    speed = 15.0
    for frame in [0, 1, 2, 6, 7]:
        x = speed * frame * 0.1
        gmap.ingest(frame=frame, stamp_ns=frame_stamp_ns(frame), observations=[observation_at(1, x, 0.0, vx=speed, frame=frame)])
    assert len(gmap) == 1
    (obj,) = gmap.map_objects()
    assert obj.object_id == 0 and obj.state == "confirmed"
    assert abs(obj.center_m[0] - speed * 0.7) < 0.3


def test_views_from_several_cavs_merge_into_one_object_each():
    gmap = GlobalMap(MappingConfig())
    observations = [observation_at(v, 10.0 + 0.2 * v, 5.0) for v in range(4)]
    observations += [observation_at(v, 30.0, 5.0 - 0.1 * v) for v in range(3)]
    stats = gmap.ingest(frame=0, stamp_ns=frame_stamp_ns(0), observations=observations)
    assert stats.new_objects == 2 and len(gmap) == 2
    assert sorted(len(o.viewers) for o in gmap.map_objects()) == [3, 4]


def test_one_cav_never_gives_two_descriptors_to_one_object():
    predicted = np.array([[0.0, 0.0], [3.0, 0.0]])
    descriptors = np.array([[1.0, 0.0], [1.4, 0.0], [1.2, 0.1]])
    matches = match_to_objects(predicted, descriptors, np.array([7, 7, 8]), gate_m=2.5)
    assert sorted(matches[:2].tolist()) == [0, 1]
    assert matches[2] == 0


def test_unmatched_descriptors_of_one_cav_near_each_other_form_two_objects():
    xy = np.array([[0.0, 0.0], [2.0, 0.0], [0.1, 0.0], [2.1, 0.0]])
    labels = cluster_unmatched(xy, np.array([1, 1, 2, 2]), gate_m=2.5)
    assert labels[0] == labels[2] and labels[1] == labels[3] and labels[0] != labels[1]
