"""Colours and sizes of the viewer: by RF, by selection, by map state, and the static scene."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

RF_COLORS: dict[int, tuple[int, int, int]] = {
    4: (68, 1, 84),
    8: (59, 82, 139),
    16: (33, 145, 140),
    32: (94, 201, 98),
    64: (253, 231, 37),
}
"""Representation factor -> RGB (viridis: dark = fine shape, many bytes; yellow = coarse)."""
SHAPE_REUSED = (230, 120, 40)
"""A descriptor sent without a latent (the edge keeps its shape): orange."""
NOT_SELECTED = (150, 150, 150)
"""An object no CAV sent in the newest frame the viewer saw: grey."""
STATE_COLORS: dict[str, tuple[int, int, int]] = {
    "confirmed": (40, 170, 230),
    "tentative": (240, 200, 60),
    "lost": (150, 150, 150),
}
"""Map-object state -> RGB, when no vehicle reports are subscribed."""
CAV_COLOR = (230, 60, 60)
RANGE_COLOR = (230, 60, 60, 90)
BASE_STATION_COLOR = (250, 250, 250)
ROAD_COLOR = (70, 70, 78)
BUILDING_COLOR = (170, 160, 150)
FURNITURE_COLOR = (90, 140, 90)
TRAIL_COLOR = (120, 200, 255)


@dataclass(frozen=True)
class ViewerStyle:
    """What the viewer draws and how large."""

    lidar_range_m: float = 50.0
    """Radius of each CAV's LiDAR range circle."""
    range_segments: int = 72
    """Segments of a range circle."""
    cav_size_m: tuple[float, float, float] = (4.6, 1.9, 1.6)
    """Box drawn for a CAV (the map does not carry CAV sizes)."""
    lidar_mount_m: float = 1.0
    """Height of the LiDAR (the CAV's pose) above its roof."""
    trail_length: int = 30
    """Recent centres kept per object for its trajectory."""
    match_radius_m: float = 2.5
    """A descriptor colours the map object whose centre is nearest, within this distance."""
    point_radius_m: float = 0.05
    """Radius of a fused-cloud point."""
    bs_height_m: float = 10.0
    """Drawn height of a base station mast."""


def rf_color(rf: int, shape_codec: str) -> tuple[int, int, int]:
    """The colour of a descriptor: its RF, or orange when it carried no latent."""
    if rf in RF_COLORS and shape_codec.startswith("vae"):
        return RF_COLORS[rf]
    if shape_codec == "none":
        return SHAPE_REUSED
    return RF_COLORS.get(rf, SHAPE_REUSED)


def circle_xy(center_xy: np.ndarray, radius_m: float, *, segments: int, z_m: float = 0.0) -> np.ndarray:
    """(segments + 1, 3) a closed circle in the plane z = `z_m`."""
    angles = np.linspace(0.0, 2 * np.pi, segments + 1)
    return np.stack(
        [center_xy[0] + radius_m * np.cos(angles), center_xy[1] + radius_m * np.sin(angles), np.full_like(angles, z_m)],
        axis=1,
    )
