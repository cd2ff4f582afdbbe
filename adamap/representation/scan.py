"""Decoded clouds put back on the scan pattern of the LiDAR that saw them.

A LiDAR return lies on one of the sensor's rays: its elevation is one of the channels' and its
azimuth one of the azimuth steps'. The VAE's decoder knows neither: far from the sensor it
spreads points over the surface between the scan lines (64 channels over 26.8 degrees are
0.28 m apart at 38 m), where the input has none. The edge knows the pose of the LiDAR that made
each report (its `ego_pose`) and the fleet's LiDAR model (`LidarConfig`), so it moves every
decoded point to the nearest ray at the same range: the elevation to the nearest channel's, the
azimuth to the nearest step. A true return stays where it is.

Clouds are in the box frame (`frames.py`); `lidar_from_box` (K, 4, 4) maps an object's box
frame in true scale (centred, yaw-aligned, metres) into the LiDAR frame of its scan.
"""

from __future__ import annotations

import numpy as np

from adamap.config import LidarConfig
from adamap.geometry import invert


def lidar_from_box(world_from_lidar: np.ndarray, *, center: np.ndarray, yaw: float) -> np.ndarray:
    """(4, 4) from a box's true-scale frame (centre `center`, heading `yaw`) to the LiDAR frame."""
    c, s = np.cos(yaw), np.sin(yaw)
    world_from_box = np.array([[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    world_from_box[:3, 3] = np.asarray(center, np.float64)[:3]
    return invert(np.asarray(world_from_lidar, np.float64)) @ world_from_box


def snap_to_rays(points_lidar: np.ndarray, lidar: LidarConfig) -> np.ndarray:
    """Points (..., 3) in the LiDAR frame moved to the nearest of the LiDAR's rays, range kept."""
    p = np.asarray(points_lidar, np.float64)
    planar = np.hypot(p[..., 0], p[..., 1])
    distance = np.sqrt(planar**2 + p[..., 2] ** 2)
    up, down = np.radians(lidar.fov_up_deg), np.radians(lidar.fov_down_deg)
    gap = (up - down) / max(lidar.channels - 1, 1)
    channel = np.clip(np.round((up - np.arctan2(p[..., 2], planar)) / gap), 0, lidar.channels - 1)
    elevation = up - channel * gap
    step = 2 * np.pi / lidar.azimuth_steps
    azimuth = np.round(np.arctan2(p[..., 1], p[..., 0]) / step) * step
    out = np.empty_like(p)
    out[..., 0] = distance * np.cos(elevation) * np.cos(azimuth)
    out[..., 1] = distance * np.cos(elevation) * np.sin(azimuth)
    out[..., 2] = distance * np.sin(elevation)
    return out


def snap_box_clouds(clouds: np.ndarray, *, sizes: np.ndarray, lidar_from_box: np.ndarray, lidar: LidarConfig) -> np.ndarray:
    """Box-frame clouds (K, N, 3) of boxes with full `sizes` (K, 3), each snapped to the rays of
    its scan's LiDAR (`lidar_from_box` (K, 4, 4)); box-frame clouds (K, N, 3) float32."""
    half = np.asarray(sizes, np.float64)[:, None, :] / 2.0
    transform = np.asarray(lidar_from_box, np.float64)
    rotation, shift = transform[:, :3, :3], transform[:, None, :3, 3]
    in_lidar = np.einsum("kij,knj->kni", rotation, np.asarray(clouds, np.float64) * half) + shift
    snapped = snap_to_rays(in_lidar, lidar)
    return (np.einsum("kji,knj->kni", rotation, snapped - shift) / half).astype(np.float32)


def snapper(sizes: np.ndarray, lidar_from_box: np.ndarray | None, lidar: LidarConfig):
    """`clouds -> snapped clouds` for objects with these `sizes` and LiDAR poses; None without poses."""
    if lidar_from_box is None:
        return None
    return lambda clouds: snap_box_clouds(clouds, sizes=sizes, lidar_from_box=lidar_from_box, lidar=lidar)
