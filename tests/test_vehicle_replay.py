"""Sensor replay: a vehicle agent's pre-computed frames are the source's own."""

import numpy as np
import pytest

from adamap.config import TownConfig
from adamap.world.sources import open_source
from vehicle_agent.main import ReplaySource, replays


def test_replayed_frames_equal_live_ones():
    town = TownConfig(num_vehicles=12, num_cavs=3, num_frames=3)
    live = open_source("town", seed=4, cavs=3, frames=3, town=town)
    replay = ReplaySource(open_source("town", seed=4, cavs=3, frames=3, town=town), [live.cav_ids[1]], frames=2)
    vehicle = live.cav_ids[1]
    for index in range(3):  # the third frame is past the replay: computed on demand
        a, b = live.frame(vehicle, index), replay.frame(vehicle, index)
        np.testing.assert_array_equal(a.points_in_lidar, b.points_in_lidar)
        np.testing.assert_array_equal(a.world_from_lidar, b.world_from_lidar)
    assert replay.cav_ids == live.cav_ids and replay.num_frames == live.num_frames


def test_replay_modes():
    assert replays("auto", clock="realtime") and not replays("auto", clock="lockstep")
    assert replays("on", clock="lockstep") and not replays("off", clock="realtime")
    with pytest.raises(ValueError, match="fleet.replay"):
        replays("sometimes", clock="lockstep")
