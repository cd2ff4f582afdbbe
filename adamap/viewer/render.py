"""A bird's-eye picture of the viewer's map state with matplotlib (for docs and reports).

It draws what the recording holds at its newest frame: roads and buildings, each object's box
(coloured as in the viewer) with its fused cloud and trajectory, the CAVs with their LiDAR range,
and the base stations.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from adamap.viewer import style as styles
from adamap.viewer.geometry import box_corners_xy, world_from_box
from adamap.viewer.logger import MapLogger
from adamap.viewer.town import StaticLayout


def _rgb(color) -> tuple[float, ...]:
    return tuple(c / 255.0 for c in color[:3])


def render_map_png(logger: MapLogger, path: str | Path, *, layout: StaticLayout | None = None,
                   base_stations_xy=((0.0, 0.0),), extent_m: float | None = None, dpi: int = 110,
                   title: str | None = None) -> Path:
    """Draw `logger`'s current map (and `layout`) from above into a PNG at `path`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 8), dpi=dpi)
    ax.set_facecolor((0.12, 0.12, 0.14))
    if layout is not None:
        _draw_layout(ax, layout)
    state = logger.state
    for vehicle in state.vehicles.values():
        pose = np.asarray(vehicle.pose)
        circle = styles.circle_xy(pose[:2], logger.style.lidar_range_m, segments=logger.style.range_segments)
        ax.plot(circle[:, 0], circle[:, 1], color=_rgb(styles.CAV_COLOR), alpha=0.35, lw=0.8)
        corners = box_corners_xy(center_m=pose[:3], size_m=logger.style.cav_size_m, yaw_rad=pose[5])
        ax.fill(corners[:, 0], corners[:, 1], color=_rgb(styles.CAV_COLOR), zorder=4)
    for obj in state.objects.values():
        if obj.center_m is None or obj.size_m is None:
            continue
        yaw = obj.yaw_rad or 0.0
        trail = state.trail(obj.object_id)
        if len(trail) >= 2:
            ax.plot(trail[:, 0], trail[:, 1], color=_rgb(styles.TRAIL_COLOR), lw=0.8, alpha=0.7, zorder=3)
        if obj.shape_points is not None and len(obj.shape_points):
            cloud = world_from_box(obj.shape_points, center_m=obj.center_m, size_m=obj.size_m, yaw_rad=yaw)
            ax.scatter(cloud[:, 0], cloud[:, 1], s=0.3, color="white", alpha=0.6, zorder=5, linewidths=0)
        corners = box_corners_xy(center_m=obj.center_m, size_m=obj.size_m, yaw_rad=yaw)
        ax.plot(corners[:, 0], corners[:, 1], color=_rgb(logger._object_color(obj)), lw=1.2, zorder=6)
    xy = np.asarray(base_stations_xy, dtype=float).reshape(-1, 2)
    ax.scatter(xy[:, 0], xy[:, 1], marker="^", s=90, color="white", edgecolors="black", zorder=7, label="base station")
    _legend(ax, reports=logger.newest_report_frame >= 0)
    if extent_m is not None:
        ax.set_xlim(-extent_m / 2, extent_m / 2)
        ax.set_ylim(-extent_m / 2, extent_m / 2)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or f"adamap map at frame {state.frame}: {len(state.objects)} objects, {len(state.vehicles)} CAVs")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _draw_layout(ax, layout: StaticLayout) -> None:
    for strip, half_width in zip(layout.road_strips, layout.road_half_widths_m):
        direction = strip[-1, :2] - strip[0, :2]
        normal = np.array([-direction[1], direction[0]]) / max(np.linalg.norm(direction), 1e-9) * half_width
        a, b = strip[0, :2], strip[-1, :2]
        ribbon = np.array([a + normal, b + normal, b - normal, a - normal])
        ax.fill(ribbon[:, 0], ribbon[:, 1], color=_rgb(styles.ROAD_COLOR), zorder=1, lw=0)
    for center, half, building in zip(layout.box_centers_m, layout.box_half_sizes_m, layout.box_is_building):
        color = styles.BUILDING_COLOR if building else styles.FURNITURE_COLOR
        ax.add_patch(_rect(center, half, _rgb(color)))


def _rect(center, half, color):
    from matplotlib.patches import Rectangle

    return Rectangle((center[0] - half[0], center[1] - half[1]), 2 * half[0], 2 * half[1], color=color, zorder=2, lw=0)


def _legend(ax, *, reports: bool) -> None:
    from matplotlib.lines import Line2D

    if reports:
        entries = [(f"RF {rf}", color) for rf, color in styles.RF_COLORS.items()]
        entries += [("sent, no shape", styles.SHAPE_REUSED), ("not sent", styles.NOT_SELECTED)]
    else:
        entries = list(styles.STATE_COLORS.items())
    handles = [Line2D([0], [0], color=_rgb(color), lw=2, label=name) for name, color in entries]
    handles.append(Line2D([0], [0], color=_rgb(styles.CAV_COLOR), lw=6, label="CAV (50 m range)"))
    ax.legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.8)
