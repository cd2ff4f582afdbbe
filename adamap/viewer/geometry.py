"""Box-frame clouds to world points, for rendering outside Rerun."""

from __future__ import annotations

import numpy as np


def world_from_box(points_in_box: np.ndarray, *, center_m, size_m, yaw_rad: float) -> np.ndarray:
    """(N, 3) world points of a box-frame cloud (unit half-sizes): R(yaw) (p * size / 2) + centre."""
    scaled = np.asarray(points_in_box, dtype=np.float64) * (np.asarray(size_m, dtype=np.float64) / 2.0)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return scaled @ rotation.T + np.asarray(center_m, dtype=np.float64)


def box_corners_xy(*, center_m, size_m, yaw_rad: float) -> np.ndarray:
    """(5, 2) the closed footprint of a box."""
    half = np.asarray(size_m, dtype=np.float64)[:2] / 2.0
    corners = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1], [1, 1]], dtype=np.float64) * half
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return corners @ np.array([[c, s], [-s, c]]) + np.asarray(center_m, dtype=np.float64)[:2]
