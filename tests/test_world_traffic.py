"""The town's layout and traffic: seeded layouts, vehicles that never overlap, drive and turn."""

from __future__ import annotations

import numpy as np
import pytest

from adamap.config import TownConfig
from adamap.world.lanes import build_lane_graph
from adamap.world.layout import build_layout
from adamap.world.traffic import TrafficHistory, TrafficSim, overlapping_pairs


def _history(config: TownConfig) -> TrafficHistory:
    layout = build_layout(config)
    graph = build_lane_graph(layout)
    sim = TrafficSim(layout=layout, graph=graph, num_vehicles=config.num_vehicles,
                     num_parked=config.num_parked, seed=config.seed, dt_s=1.0 / config.rate_hz)
    return TrafficHistory(sim)


@pytest.fixture(scope="module")
def default_traffic():
    """The default town (400 m, 150 driving vehicles) with 20 parked ones, 100 frames."""
    history = _history(TownConfig(seed=0, num_parked=20))
    return history, history.trajectories(100)


def test_no_two_vehicles_overlap_over_100_frames(default_traffic):
    history, trajectories = default_traffic
    sizes = np.array([spec.size for spec in history.specs])
    assert len(history.specs) == 170
    for frame in range(100):
        pairs = overlapping_pairs(trajectories.centers_xy[frame], sizes, trajectories.yaws[frame])
        assert pairs == [], f"frame {frame}: vehicles {pairs} overlap"


def test_overlap_check_finds_overlaps():
    centers = np.array([[0.0, 0.0], [4.0, 0.5], [20.0, 0.0]])
    sizes = np.array([[4.6, 1.8, 1.5], [4.6, 1.8, 1.5], [4.6, 1.8, 1.5]])
    assert overlapping_pairs(centers, sizes, np.array([0.0, 0.3, 0.0])) == [(0, 1)]
    assert overlapping_pairs(centers + [[0, 0], [1.0, 0], [0, 0]], sizes, np.zeros(3)) == []


def test_vehicles_drive_their_lanes_and_turn(default_traffic):
    history, trajectories = default_traffic
    driving = slice(0, 150)
    speeds = trajectories.speeds[:, driving]
    assert speeds.mean() > 2.0, "traffic hardly moves"
    assert speeds.max() <= 13.5 + 1e-6
    moved = np.linalg.norm(trajectories.centers_xy[-1, driving] - trajectories.centers_xy[0, driving], axis=1)
    assert np.mean(moved > 10.0) > 0.5
    heading_change = np.abs(np.angle(np.exp(1j * (trajectories.yaws[-1, driving] - trajectories.yaws[0, driving]))))
    assert np.sum(np.abs(heading_change - np.pi / 2) < 0.2) >= 5, "few vehicles turned at an intersection"
    parked = trajectories.centers_xy[:, 150:]
    assert np.allclose(parked, parked[0])


def test_every_vehicle_stays_on_the_road(default_traffic):
    history, trajectories = default_traffic
    layout = build_layout(TownConfig(seed=0))
    for frame in (0, 50, 99):
        assert layout.on_road(trajectories.centers_xy[frame]).all()


def test_traffic_is_deterministic_and_any_length():
    config = TownConfig(seed=4, size_m=240.0, num_vehicles=30, num_parked=3)
    first = _history(config).trajectories(120)
    second = _history(config)
    second.extend_to(60)
    again = second.trajectories(120)
    assert np.array_equal(first.centers_xy, again.centers_xy)
    assert np.array_equal(first.yaws, again.yaws)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_seeds_give_different_layouts_that_connect(seed):
    layout = build_layout(TownConfig(seed=seed))
    other = build_layout(TownConfig(seed=seed + 10))
    assert not (np.array_equal(layout.xs, other.xs) and np.array_equal(layout.ys, other.ys))
    assert abs(layout.xs).max() < 200 and abs(layout.ys).max() < 200
    graph = build_lane_graph(layout)
    assert all(edge.next_ids for edge in graph.edges), "a dead end in the lane graph"
    assert any(edge.movement == "left" for edge in graph.edges)
    assert any(edge.movement == "right" for edge in graph.edges)


def test_small_dense_town_has_no_overlaps():
    config = TownConfig(seed=5, size_m=240.0, num_vehicles=60, num_parked=10)
    history = _history(config)
    trajectories = history.trajectories(150)
    sizes = np.array([spec.size for spec in history.specs])
    for frame in range(150):
        assert overlapping_pairs(trajectories.centers_xy[frame], sizes, trajectories.yaws[frame]) == []
