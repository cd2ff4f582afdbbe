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


def lidar_from_box(world_from_lidar: np.ndarray, *, center: np.ndarray, yaw: float) -> np.ndarray:
    """(4, 4) from a box's true-scale frame (centre `center`, heading `yaw`) to the LiDAR frame."""
    return lidar_from_boxes(np.asarray(world_from_lidar)[None], centers=np.asarray(center)[None], yaws=np.array([yaw]))[0]


def lidar_from_boxes(world_from_lidar: np.ndarray, *, centers: np.ndarray, yaws: np.ndarray) -> np.ndarray:
    """`lidar_from_box` of K boxes at once: (K, 4, 4) from their LiDARs' T_l2g (K, 4, 4), their
    centres (K, 3) and headings (K,)."""
    world_from_lidar = np.asarray(world_from_lidar, np.float64)
    c, s = np.cos(yaws), np.sin(yaws)
    box = np.zeros((len(c), 3, 3))
    box[:, 0, 0], box[:, 0, 1], box[:, 1, 0], box[:, 1, 1], box[:, 2, 2] = c, -s, s, c, 1.0
    to_lidar = world_from_lidar[:, :3, :3].transpose(0, 2, 1)
    out = np.zeros((len(c), 4, 4))
    out[:, :3, :3] = to_lidar @ box
    out[:, :3, 3] = np.einsum("kij,kj->ki", to_lidar, np.asarray(centers, np.float64)[:, :3] - world_from_lidar[:, :3, 3])
    out[:, 3, 3] = 1.0
    return out


def snap_to_rays(points_lidar: np.ndarray, lidar: LidarConfig) -> np.ndarray:
    """Points (..., 3) in the LiDAR frame moved to the nearest of the LiDAR's rays, range kept."""
    p = np.asarray(points_lidar)
    p = p if p.dtype in (np.float32, np.float64) else p.astype(np.float64)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    planar = np.hypot(x, y)
    distance = np.sqrt(planar * planar + z * z)
    ray = _rays(lidar, p.dtype)
    up, gap = ray["up"], ray["gap"]
    channel = np.clip(np.rint((up - np.arctan2(z, planar)) / gap), 0, lidar.channels - 1).astype(np.intp)
    step = np.rint(np.arctan2(y, x) * ray["per_rad"]).astype(np.intp) % lidar.azimuth_steps
    across = distance * ray["cos_elevation"][channel]
    out = np.empty_like(p)
    out[..., 0] = across * ray["cos_azimuth"][step]
    out[..., 1] = across * ray["sin_azimuth"][step]
    out[..., 2] = distance * ray["sin_elevation"][channel]
    return out


_RAYS: dict = {}


def _rays(lidar: LidarConfig, dtype) -> dict:
    """The channels' elevations and the azimuth steps of `lidar`, their sines and cosines as
    `dtype` (cached)."""
    key = (lidar.channels, lidar.azimuth_steps, lidar.fov_up_deg, lidar.fov_down_deg, np.dtype(dtype).name)
    if key not in _RAYS:
        up, down = np.radians(lidar.fov_up_deg), np.radians(lidar.fov_down_deg)
        gap = (up - down) / max(lidar.channels - 1, 1)
        elevation = up - np.arange(lidar.channels) * gap
        azimuth = np.arange(lidar.azimuth_steps) * (2 * np.pi / lidar.azimuth_steps)
        _RAYS[key] = {"up": up, "gap": gap, "per_rad": lidar.azimuth_steps / (2 * np.pi),
                      "cos_elevation": np.cos(elevation).astype(dtype), "sin_elevation": np.sin(elevation).astype(dtype),
                      "cos_azimuth": np.cos(azimuth).astype(dtype), "sin_azimuth": np.sin(azimuth).astype(dtype)}
    return _RAYS[key]


def snap_box_clouds(clouds: np.ndarray, *, sizes: np.ndarray, lidar_from_box: np.ndarray, lidar: LidarConfig) -> np.ndarray:
    """Box-frame clouds (K, N, 3) of boxes with full `sizes` (K, 3), each snapped to the rays of
    its scan's LiDAR (`lidar_from_box` (K, 4, 4)); box-frame clouds (K, N, 3) float32."""
    half = np.asarray(sizes, np.float32)[:, None, :] / 2.0
    transform = np.asarray(lidar_from_box, np.float32)
    rotation, shift = transform[:, :3, :3], transform[:, None, :3, 3]
    in_lidar = (np.asarray(clouds, np.float32) * half) @ rotation.transpose(0, 2, 1) + shift
    snapped = snap_to_rays(in_lidar, lidar)
    return ((snapped - shift) @ rotation) / half


def snapper(sizes: np.ndarray, lidar_from_box: np.ndarray | None, lidar: LidarConfig):
    """`clouds -> snapped clouds` for objects with these `sizes` and LiDAR poses; None without poses."""
    if lidar_from_box is None:
        return None
    return lambda clouds: snap_box_clouds(clouds, sizes=sizes, lidar_from_box=lidar_from_box, lidar=lidar)
