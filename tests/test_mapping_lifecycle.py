"""Object lifecycle: tentative -> confirmed -> lost -> removed, on the configured timings."""

from adamap.config import MappingConfig
from adamap.mapping import GlobalMap
from adamap.mapping.synthetic import frame_stamp_ns, observation_at

CONFIG = MappingConfig(confirm_hits=3, lost_after_s=0.25, remove_after_s=0.55)


def states(gmap):
    return [obj.state for obj in gmap.map_objects()]


def test_confirm_lose_and_remove():
    gmap = GlobalMap(CONFIG)
    seen = []
    for frame in range(12):
        observations = [observation_at(1, 0.0, 0.0, frame=frame)] if frame < 4 else []
        stats = gmap.ingest(frame=frame, stamp_ns=frame_stamp_ns(frame), observations=observations)
        seen.append(states(gmap))
        if frame == 9:
            assert stats.removed == 1
    # seen at frames 0-3; unseen 0.3 s at frame 6 (> 0.25: lost); 0.6 s at frame 9 (> 0.55: removed)
    assert seen[:3] == [["tentative"], ["tentative"], ["confirmed"]]
    assert seen[5] == ["confirmed"] and seen[6] == ["lost"] and seen[8] == ["lost"]
    assert seen[9] == [] and len(gmap) == 0


def test_a_lost_object_seen_again_is_confirmed_with_its_id():
    gmap = GlobalMap(CONFIG)
    for frame in [0, 1, 2, 7]:
        gmap.ingest(frame=frame, stamp_ns=frame_stamp_ns(frame), observations=[observation_at(1, 0.0, 0.0, frame=frame)])
        if frame == 2:
            for silent in range(3, 7):
                gmap.ingest(frame=silent, stamp_ns=frame_stamp_ns(silent), observations=[])
            assert states(gmap) == ["lost"]
    (obj,) = gmap.map_objects()
    assert obj.state == "confirmed" and obj.object_id == 0


def test_a_tentative_object_unseen_is_removed_without_being_lost():
    gmap = GlobalMap(CONFIG)
    gmap.ingest(frame=0, stamp_ns=frame_stamp_ns(0), observations=[observation_at(1, 0.0, 0.0)])
    for frame in range(1, 4):
        gmap.ingest(frame=frame, stamp_ns=frame_stamp_ns(frame), observations=[])
    assert len(gmap) == 0
    assert gmap.delta(3, frame_stamp_ns(3)).removed == [0]
