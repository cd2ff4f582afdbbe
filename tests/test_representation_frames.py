"""Box frame transforms and resampling."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from adamap.representation.frames import from_box_frame, resample, to_box_frame, to_metric_box_frame


def test_box_corners_map_to_unit_cube():
    center, size, yaw = np.array([10.0, -5.0, 0.8]), np.array([4.0, 2.0, 1.6]), 0.7
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    world = from_box_frame(corners, center=center, size=size, yaw=yaw)
    np.testing.assert_allclose(to_box_frame(world, center=center, size=size, yaw=yaw), corners, atol=1e-12)
    front = from_box_frame(np.array([[1.0, 0, 0]]), center=center, size=size, yaw=yaw)[0]
    np.testing.assert_allclose(front - center, [2 * np.cos(yaw), 2 * np.sin(yaw), 0], atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(st.floats(-np.pi, np.pi), st.integers(0, 1000))
def test_round_trip_and_metric_distances(yaw, seed):
    rng = np.random.default_rng(seed)
    center, size = rng.normal(size=3) * 50, rng.uniform(1, 12, 3)
    points = rng.normal(size=(20, 3)) + center
    box = to_box_frame(points, center=center, size=size, yaw=yaw)
    np.testing.assert_allclose(from_box_frame(box, center=center, size=size, yaw=yaw), points, atol=1e-9)
    metric = to_metric_box_frame(box, size=size)
    np.testing.assert_allclose(np.linalg.norm(metric[0] - metric[1]), np.linalg.norm(points[0] - points[1]), rtol=1e-9)


def test_bad_size_is_refused():
    with pytest.raises(ValueError):
        to_box_frame(np.zeros((1, 3)), center=np.zeros(3), size=np.array([1.0, 0, 1]), yaw=0.0)


def test_resample():
    rng = np.random.default_rng(0)
    few = rng.normal(size=(30, 3))
    up = resample(few, 1024, rng=rng)
    assert up.shape == (1024, 3)
    assert len(np.unique(up, axis=0)) == 30
    many = rng.normal(size=(5000, 3))
    down = resample(many, 1024, rng=rng)
    assert len(np.unique(down, axis=0)) == 1024
    with pytest.raises(ValueError):
        resample(np.zeros((0, 3)), 4, rng=rng)
