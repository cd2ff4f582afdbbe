"""What the CLI shows of a source: a bird's-eye preview, a summary, and the LiDAR benchmark."""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path

import numpy as np

from adamap.geometry import transform_points
from adamap.world.source import VEHICLE_TYPES

TYPE_COLOURS = {"sedan": "#1f77b4", "suv": "#2ca02c", "van": "#9467bd", "truck": "#ff7f0e", "bus": "#d62728"}
"""Colour of each vehicle type in previews."""
RANGE_M = 50.0
"""Range within which an object counts as in view of a CAV."""


def _box_corners(center, size, yaw) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    half = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * np.asarray(size[:2]) / 2
    return np.asarray(center[:2]) + half @ np.array([[c, s], [-s, c]])


def _draw_town(ax, source) -> None:
    from matplotlib.patches import Circle, Rectangle

    layout = source.layout
    xs, ys = layout.xs, layout.ys
    road = dict(color="#d9d9d9", zorder=0, lw=0)
    for i, r in enumerate(layout.ns_roads):
        for j in range(len(ys) - 1):
            if layout.ns_segment[i, j]:
                ax.add_patch(Rectangle((r.offset_m - r.half_width_m, ys[j]), 2 * r.half_width_m, ys[j + 1] - ys[j], **road))
    for j, r in enumerate(layout.ew_roads):
        for i in range(len(xs) - 1):
            if layout.ew_segment[j, i]:
                ax.add_patch(Rectangle((xs[i], r.offset_m - r.half_width_m), xs[i + 1] - xs[i], 2 * r.half_width_m, **road))
    from adamap.world.scenery import KINDS

    style = {"building": ("#8c8c8c", 1), "wall": ("#5a5a5a", 2), "pole": ("#333333", 3), "trunk": ("#6b4e2e", 3),
             "crown": ("#7fbf7f", 2)}
    for low, high, kind in zip(source.scenery.lows, source.scenery.highs, source.scenery.kinds):
        colour, z = style[KINDS[kind]]
        if KINDS[kind] == "crown":
            ax.add_patch(Circle(((low[0] + high[0]) / 2, (low[1] + high[1]) / 2), (high[0] - low[0]) / 2,
                                color=colour, alpha=0.6, zorder=z, lw=0))
        elif KINDS[kind] != "trunk":
            ax.add_patch(Rectangle((low[0], low[1]), high[0] - low[0], high[1] - low[1], color=colour, zorder=z, lw=0))


def render_preview(source, *, vehicle_id: int, frame: int, out_path: str | Path) -> Path:
    """A bird's-eye PNG: roads, buildings, vehicles by type, one CAV's LiDAR points, the base station."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Polygon

    scan = source.frame(vehicle_id, frame)
    truth = scan.truth
    figure = Figure(figsize=(10, 10), dpi=110)
    FigureCanvasAgg(figure)
    ax = figure.add_subplot(1, 1, 1)
    if hasattr(source, "layout"):
        _draw_town(ax, source)
    points = transform_points(scan.world_from_lidar, scan.points_in_lidar[:, :3])
    step = max(len(points) // 60000, 1)
    ax.scatter(points[::step, 0], points[::step, 1], s=0.2, c=points[::step, 2], cmap="viridis", zorder=4, lw=0)
    for k, vid in enumerate(truth.vehicle_ids):
        colour = TYPE_COLOURS[VEHICLE_TYPES[truth.type_codes[k]]]
        edge = "black" if vid == vehicle_id else colour
        ax.add_patch(Polygon(_box_corners(truth.centers[k], truth.sizes[k], truth.yaws[k]), closed=True,
                             facecolor=colour, edgecolor=edge, lw=1.5 if vid == vehicle_id else 0.5, zorder=5, alpha=0.85))
    ax.plot([0], [0], marker="^", color="red", markersize=12, zorder=6)
    origin = scan.world_from_lidar[:3, 3]
    ax.add_patch(_range_circle(origin))
    handles = [Line2D([], [], marker="s", ls="", color=c, label=n) for n, c in TYPE_COLOURS.items()]
    handles.append(Line2D([], [], marker="^", ls="", color="red", label="base station"))
    ax.legend(handles=handles, loc="upper right", fontsize=8)
    extent = getattr(source, "town", None)
    half = extent.size_m / 2 if extent is not None else float(np.abs(truth.centers[:, :2]).max(initial=50) + 10)
    ax.set_xlim(-half, half)
    ax.set_ylim(-half, half)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"frame {frame}, CAV {vehicle_id}: {len(points)} points, {len(truth)} vehicles")
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out)
    return out


def _range_circle(origin):
    from matplotlib.patches import Circle

    return Circle((origin[0], origin[1]), RANGE_M, fill=False, ls="--", color="black", lw=0.8, zorder=6)


def objects_in_range(source, *, index: int, range_m: float = RANGE_M) -> list[int]:
    """For each CAV at frame `index`, how many other vehicles have their centre within `range_m`."""
    truth = source.truth(index)
    counts = []
    for vehicle_id in source.cav_ids:
        k = truth.index_of(vehicle_id)
        distance = np.linalg.norm(truth.centers[:, :2] - truth.centers[k, :2], axis=1)
        counts.append(int(np.sum(distance <= range_m)) - 1)
    return counts


def _points_per_object(scan, range_m: float) -> list[tuple[float, int]]:
    """(distance, points) of each other vehicle within `range_m` of the sensor that got a point."""
    origin = scan.world_from_lidar[:3, 3]
    truth = scan.truth
    ids, counts = np.unique(scan.hit_vehicle[scan.hit_vehicle >= 0], return_counts=True)
    found = dict(zip(ids.tolist(), counts.tolist()))
    out = []
    for k, vid in enumerate(truth.vehicle_ids):
        distance = float(np.linalg.norm(truth.centers[k, :2] - origin[:2]))
        if vid != scan.vehicle_id and distance <= range_m and vid in found:
            out.append((distance, found[int(vid)]))
    return out


def _sample(source, scans: int) -> list[tuple[int, int]]:
    """`scans` (vehicle_id, frame) pairs spread over up to 4 frames and over the CAVs."""
    cavs, frames = source.cav_ids, source.num_frames
    if not cavs:
        raise ValueError("the source has no CAVs")
    if scans < 1:
        raise ValueError(f"scans must be at least 1, got {scans}")
    frame_count = min(frames, 4, scans)
    per_frame = int(np.ceil(scans / frame_count))
    stride = max(len(cavs) // per_frame, 1)
    pairs = []
    for n, index in enumerate(np.linspace(0, frames - 1, frame_count).astype(int)):
        for m in range(per_frame):
            pairs.append((cavs[(m * stride + n) % len(cavs)], int(index)))
    return pairs[:scans]


def scenario_info(source, *, sample_scans: int = 5) -> dict:
    """A summary: CAVs, frames, vehicles with boxes and their types, points per scan, objects in range."""
    truth = source.truth(0)
    in_range = objects_in_range(source, index=0) if source.cav_ids else []
    points = [len(source.frame(v, k).points_in_lidar) for v, k in _sample(source, sample_scans)] if source.cav_ids else []
    types = Counter(VEHICLE_TYPES[c] for c in truth.type_codes)
    return {
        "source": type(source).__name__,
        "num_cavs": len(source.cav_ids),
        "num_frames": int(source.num_frames),
        "rate_hz": float(source.rate_hz),
        "num_vehicles": len(truth),
        "vehicle_types": {name: int(types.get(name, 0)) for name in VEHICLE_TYPES},
        "points_per_scan_median": float(np.median(points)) if points else 0.0,
        "scans_sampled": len(points),
        "range_m": RANGE_M,
        "objects_in_range_median": float(np.median(in_range)) if in_range else 0.0,
        "objects_in_range_mean": float(np.mean(in_range)) if in_range else 0.0,
    }


def _single_threaded():
    """Limit BLAS pools to one thread where threadpoolctl is available."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        import contextlib

        return contextlib.nullcontext()
    return threadpool_limits(1)


def bench_lidar(source, *, scans: int = 20, reference: bool = True) -> dict:
    """Time `scans` LiDAR scans (one thread) and measure their points and objects.

    With `reference`, also time FACTS.md's yardstick cast in the same run (`reference_cast_ms`),
    which says how busy the machine was.

    For the synthetic town, `ms_per_scan_*` is the time of `frame()` with the frame's ray-casting
    scene already built (its build, shared by every CAV of the frame, is `ms_scene_build_median`:
    over flat ground the posed vehicles only, the static scenery's scene being built once) and
    with the CAV's own once-per-CAV data computed (`ms_cav_setup_median`: the rays through its
    own body and where they meet it).
    """
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    pairs = _sample(source, scans)
    source.truth(max(index for _, index in pairs))  # the traffic up to the last frame, not timed
    timings, cpu_times, build, setup, points, per_object, in_range, rays_cast = [], [], [], [], [], [], [], []
    with _single_threaded():
        for vehicle_id, index in pairs:
            if hasattr(source, "prepare_frame"):
                start = time.perf_counter()
                if source.prepare_frame(index):
                    build.append(time.perf_counter() - start)
            if hasattr(source, "prepare_cav"):
                start = time.perf_counter()
                if source.prepare_cav(vehicle_id):
                    setup.append(time.perf_counter() - start)
            start, cpu = time.perf_counter(), time.thread_time()
            scan = source.frame(vehicle_id, index)
            timings.append(time.perf_counter() - start)
            cpu_times.append(time.thread_time() - cpu)
            points.append(len(scan.points_in_lidar))
            per_object += _points_per_object(scan, RANGE_M)
            in_range.append(_in_range(scan, RANGE_M))
            if hasattr(source, "cast"):
                rays_cast.append(source.cast(vehicle_id, index, rng=np.random.default_rng(0)).rays_cast)
    ms = np.array(timings) * 1e3
    pattern = getattr(source, "pattern", None)
    distances = np.array([d for d, _ in per_object], float)
    per_object = np.array([n for _, n in per_object], float)
    bands = {}
    for lo, hi in ((0, 10), (10, 25), (25, RANGE_M)):
        chosen = per_object[(distances >= lo) & (distances < hi)]
        bands[f"{lo}-{hi:g}m"] = {"objects": int(len(chosen)),
                                  "median": float(np.median(chosen)) if len(chosen) else 0.0,
                                  "mean": float(chosen.mean()) if len(chosen) else 0.0}
    return {
        "source": type(source).__name__,
        "scans": len(pairs),
        "nthreads": 1,
        "rays_per_scan": int(len(pattern.directions)) if pattern is not None else None,
        "rays_cast_median": float(np.median(rays_cast)) if rays_cast else None,
        "ms_per_scan_median": float(np.median(ms)),
        "ms_per_scan_p90": float(np.percentile(ms, 90)),
        "ms_per_scan_p99": float(np.percentile(ms, 99)),
        "ms_per_scan_min": float(ms.min()),
        "cpu_ms_per_scan_median": float(np.median(cpu_times) * 1e3),
        "reference_ms_115k_rays_150_boxes": reference_cast_ms() if reference else None,
        "ms_scene_build_median": float(np.median(build) * 1e3) if build else None,
        "ms_cav_setup_median": float(np.median(setup) * 1e3) if setup else None,
        "points_per_scan_median": float(np.median(points)),
        "points_per_object_median": float(np.median(per_object)) if len(per_object) else 0.0,
        "points_per_object_mean": float(per_object.mean()) if len(per_object) else 0.0,
        "points_per_object_std": float(per_object.std()) if len(per_object) else 0.0,
        "points_per_object_p10": float(np.percentile(per_object, 10)) if len(per_object) else 0.0,
        "points_per_object_p90": float(np.percentile(per_object, 90)) if len(per_object) else 0.0,
        "objects_detected": int(len(per_object)),
        "points_per_object_by_distance": bands,
        "objects_in_range_median": float(np.median(in_range)),
    }


def _in_range(scan, range_m: float) -> int:
    origin = scan.world_from_lidar[:3, 3]
    distance = np.linalg.norm(scan.truth.centers[:, :2] - origin[:2], axis=1)
    return int(np.sum((distance <= range_m) & (scan.truth.vehicle_ids != scan.vehicle_id)))


def reference_cast_ms(*, repeats: int = 7) -> float:
    """Median ms of Open3D casting 115 k rays against 150 boxes and a ground plane on one thread.

    The yardstick of FACTS.md (about 7 ms on a quiet machine): it tells how busy the machine was
    while `bench_lidar` ran.
    """
    import open3d as o3d

    from adamap.world.meshes import box, merge

    rng = np.random.default_rng(0)
    parts = [box(-200, 200, -200, 200, -0.1, 0.0, reflectivity=0.2)]
    for x, y in rng.uniform(-45, 45, (150, 2)):
        parts.append(box(x - 2.3, x + 2.3, y - 0.9, y + 0.9, 0.0, 1.5, reflectivity=0.7))
    vertices, triangles, _ = merge(parts)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(triangles.astype(np.uint32)))
    el = np.deg2rad(np.linspace(2.0, -24.8, 32))
    az = np.linspace(0, 2 * np.pi, 3600, endpoint=False)
    e, a = np.meshgrid(el, az, indexing="ij")
    rays = np.zeros((e.size, 6), np.float32)
    rays[:, 2] = 2.5
    rays[:, 3:] = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)
    tensor = o3d.core.Tensor(rays)
    scene.cast_rays(tensor, nthreads=1)
    timings = []
    for _ in range(repeats):
        start = time.perf_counter()
        scene.cast_rays(tensor, nthreads=1)
        timings.append(time.perf_counter() - start)
    return float(np.median(timings) * 1e3)
