"""Rigid transforms between a vehicle's LiDAR frame and the world frame.

The paper's perspective transformation (Sec. 3.3): a point P_l = [X, Y, Z, 1] in the LiDAR frame
maps to the world as P_g = T_l2g P_l (column vectors), with

    T_l2g = [[cp*cy, -cr*sy + cy*sp*sr,  cr*cy*sp + sr*sy, X],
             [cp*sy,  cr*cy + sp*sr*sy,  cr*sp*sy - cy*sr, Y],
             [-sp,    cp*sr,             cp*cr,            Z],
             [0,      0,                 0,                1]]

for pitch p, roll r and yaw y (radians). The world frame is right-handed, z up, metres.
"""

from __future__ import annotations

import numpy as np


def world_from_lidar(x: float, y: float, z: float, *, roll: float, pitch: float, yaw: float) -> np.ndarray:
    """The paper's 4x4 T_l2g for a sensor at (x, y, z) with roll, pitch, yaw in radians."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.array(
        [
            [cp * cy, -cr * sy + cy * sp * sr, cr * cy * sp + sr * sy, x],
            [cp * sy, cr * cy + sp * sr * sy, cr * sp * sy - cy * sr, y],
            [-sp, cp * sr, cp * cr, z],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def invert(transform: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform."""
    rotation = transform[:3, :3]
    inverse = np.eye(4)
    inverse[:3, :3] = rotation.T
    inverse[:3, 3] = -rotation.T @ transform[:3, 3]
    return inverse


def transform_points(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to an (N, 3) array of points."""
    points = np.asarray(points, dtype=np.float64)
    return points @ transform[:3, :3].T + transform[:3, 3]


def transform_vectors(transform: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Rotate (N, 3) direction vectors (velocities) by a 4x4 transform, without translation."""
    return np.asarray(vectors, dtype=np.float64) @ transform[:3, :3].T


def transform_yaw(transform: np.ndarray, yaw: np.ndarray | float) -> np.ndarray:
    """A heading in the source frame (about z) as a heading in the target frame."""
    heading = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(np.asarray(yaw, float))], axis=-1)
    rotated = heading @ transform[:3, :3].T
    return np.arctan2(rotated[..., 1], rotated[..., 0])


def wrap_angle(angle):
    """An angle in radians wrapped to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def yaw_rotation(yaw: float) -> np.ndarray:
    """2x2 rotation matrix of a heading."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


def lidar_from_world(world_from_lidar_matrix: np.ndarray) -> np.ndarray:
    """The inverse of T_l2g: maps world points into the LiDAR frame."""
    return invert(world_from_lidar_matrix)


def transform_boxes(
    transform: np.ndarray, centers: np.ndarray, yaws: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Box centres (N, 3) and headings (N,) moved by a 4x4 transform; sizes are unchanged.

    Returns (centers (N, 3), yaws (N,)), the yaws wrapped to [-pi, pi).
    """
    centers = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    yaws = np.asarray(yaws, dtype=np.float64).reshape(-1)
    return transform_points(transform, centers), wrap_angle(transform_yaw(transform, yaws))


def box_corners_2d(center_xy: np.ndarray, length_m: float, width_m: float, yaw: float) -> np.ndarray:
    """(4, 2) footprint corners of a box, counter-clockwise from front-left."""
    half = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * [length_m / 2, width_m / 2]
    return half @ yaw_rotation(yaw).T + np.asarray(center_xy)[:2]
