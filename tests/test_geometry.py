"""T_l2g and the perspective transformation of points, vectors, headings and boxes."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from adamap.geometry import (
    box_corners_2d, invert, lidar_from_world, transform_boxes, transform_points, transform_vectors,
    transform_yaw, world_from_lidar,
)

angles = st.floats(-np.pi, np.pi, allow_nan=False)


def test_identity_pose_is_identity():
    assert np.allclose(world_from_lidar(0, 0, 0, roll=0, pitch=0, yaw=0), np.eye(4))


def test_pure_translation_moves_points():
    T = world_from_lidar(10.0, -5.0, 2.0, roll=0, pitch=0, yaw=0)
    assert np.allclose(transform_points(T, [[1.0, 2.0, 3.0]]), [[11.0, -3.0, 5.0]])


def test_yaw_of_90_degrees_turns_x_into_y():
    T = world_from_lidar(1.0, 2.0, 0.0, roll=0, pitch=0, yaw=np.pi / 2)
    # A point 3 m ahead of a sensor facing +y lies 3 m north of it.
    assert np.allclose(transform_points(T, [[3.0, 0.0, 0.0]]), [[1.0, 5.0, 0.0]])
    assert np.allclose(transform_points(T, [[0.0, 1.0, 0.0]]), [[0.0, 2.0, 0.0]])


def test_pitch_tilts_forward_axis_down():
    # The paper's matrix: third row is [-sp, cp*sr, cp*cr]; a positive pitch sends +x down.
    T = world_from_lidar(0, 0, 0, roll=0, pitch=np.pi / 6, yaw=0)
    assert np.allclose(transform_points(T, [[2.0, 0.0, 0.0]]), [[2 * np.cos(np.pi / 6), 0.0, -1.0]])


def test_roll_turns_y_into_z():
    T = world_from_lidar(0, 0, 0, roll=np.pi / 2, pitch=0, yaw=0)
    assert np.allclose(transform_points(T, [[0.0, 1.0, 0.0]]), [[0.0, 0.0, 1.0]])


@settings(max_examples=50, deadline=None)
@given(roll=angles, pitch=angles, yaw=angles)
def test_rotation_is_orthonormal_and_inverse_undoes(roll, pitch, yaw):
    T = world_from_lidar(3.0, -2.0, 1.0, roll=roll, pitch=pitch, yaw=yaw)
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
    assert np.isclose(np.linalg.det(T[:3, :3]), 1.0)
    assert np.allclose(invert(T) @ T, np.eye(4), atol=1e-9)
    points = np.array([[1.0, 2.0, 3.0], [-4.0, 0.5, 0.0]])
    assert np.allclose(transform_points(lidar_from_world(T), transform_points(T, points)), points)


def test_vectors_rotate_without_translation():
    T = world_from_lidar(100.0, 50.0, 3.0, roll=0, pitch=0, yaw=np.pi / 2)
    assert np.allclose(transform_vectors(T, [[5.0, 0.0, 0.0]]), [[0.0, 5.0, 0.0]])


def test_boxes_move_centre_and_heading():
    T = world_from_lidar(10.0, 0.0, 0.0, roll=0, pitch=0, yaw=np.pi / 2)
    centers, yaws = transform_boxes(T, [[2.0, 0.0, 0.7]], [np.pi / 4])
    assert np.allclose(centers, [[10.0, 2.0, 0.7]])
    assert np.allclose(yaws, [3 * np.pi / 4])
    assert np.allclose(transform_yaw(T, 0.0), np.pi / 2)


def test_box_corners():
    corners = box_corners_2d([1.0, 1.0], 4.0, 2.0, np.pi / 2)
    assert np.allclose(corners[0], [0.0, 3.0])
    assert pytest.approx(np.ptp(corners[:, 1])) == 4.0
