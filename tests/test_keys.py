"""Key space: every key from one module, and subscriptions that match exactly what they should."""

import pytest

from adamap import keys
from adamap.testing.bus import key_matches


def test_raw_and_delivered_uplink_never_cross():
    raw = keys.vehicle_descriptors(7)
    delivered = keys.delivered_uplink(0, 7)
    assert key_matches(keys.all_vehicle_descriptors(), raw)
    assert not key_matches(keys.all_vehicle_descriptors(), delivered)
    assert key_matches(keys.cell_delivered_uplink(0), delivered)
    assert not key_matches(keys.cell_delivered_uplink(0), raw)


def test_cells_are_partitioned():
    assert not key_matches(keys.cell_delivered_uplink(1), keys.delivered_uplink(0, 3))
    assert keys.map_snapshot(0) != keys.map_snapshot(1)


def test_subscriptions_match_only_their_family():
    every_key = [
        keys.vehicle_descriptors(1), keys.delivered_uplink(0, 1), keys.map_updates(), keys.map_snapshot(0),
        keys.clock(), keys.frame_done("agent-0"), keys.vehicle_presence(1), keys.edge_presence(0),
        keys.records("edge"),
    ]
    subscriptions = {
        keys.all_vehicle_descriptors(): {keys.vehicle_descriptors(1)},
        keys.cell_delivered_uplink(0): {keys.delivered_uplink(0, 1)},
        keys.map_updates(): {keys.map_updates()},
        keys.clock(): {keys.clock()},
        keys.all_frame_done(): {keys.frame_done("agent-0")},
        keys.all_vehicle_presence(): {keys.vehicle_presence(1)},
        keys.all_records(): {keys.records("edge")},
    }
    for pattern, expected in subscriptions.items():
        assert {k for k in every_key if key_matches(pattern, k)} == expected, pattern


def test_vehicle_id_is_read_back_from_keys():
    assert keys.vehicle_id_of(keys.vehicle_descriptors(42)) == 42
    assert keys.vehicle_id_of(keys.delivered_uplink(3, 42)) == 42
    assert keys.vehicle_id_of(keys.vehicle_presence(42)) == 42
    with pytest.raises(ValueError):
        keys.vehicle_id_of(keys.map_updates())


@pytest.mark.parametrize("bad", ["", "a/b", "*", "x y", "$"])
def test_bad_segments_are_refused(bad):
    with pytest.raises(ValueError):
        keys.vehicle_descriptors(bad)
