"""A spinning multi-channel LiDAR, ray cast with Open3D against a frame's whole scene.

The scene of a frame is one `RaycastingScene` with two geometries: the static scenery (ground,
buildings, walls, poles, trees) and every vehicle of that frame. Each CAV's scan casts its rays from
the sensor origin; returns on the CAV's own body are dropped (as a real sensor masks them).

Only rays that can meet something other than the ground are cast: a polar map of the nearest
obstacle footprint per azimuth tells which rays reach the ground (solved exactly) or leave the
range before anything stands in their way. The result equals casting every ray (tested).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from adamap.config import LidarConfig
from adamap.world.layout import Ground
from adamap.world.meshes import Mesh

DEPTH_MARGIN_M = 0.3
"""Safety margin of the polar obstacle map, metres."""
AZIMUTH_MARGIN_BINS = 2
"""Safety margin of the polar obstacle map, azimuth steps on each side."""
COMPACT_BELOW = 0.9
"""Cast only the rays that need it when they are fewer than this share (else cast all: cheaper)."""


@dataclass
class RayPattern:
    """The fixed rays of a LiDAR: `directions` (R, 3) float32 unit vectors in the LiDAR frame,
    channel-major; `azimuth_bins` (R,) int64 azimuth step of each ray."""

    directions: np.ndarray
    azimuth_bins: np.ndarray
    azimuth_steps: int
    sin_elevations: np.ndarray
    cos_elevations: np.ndarray
    azimuths: np.ndarray


def ray_pattern(config: LidarConfig) -> RayPattern:
    """channels x azimuth_steps rays spread evenly over the vertical and horizontal fields of view."""
    elevations = np.deg2rad(np.linspace(config.fov_up_deg, config.fov_down_deg, config.channels))
    azimuths = np.arange(config.azimuth_steps) * (2 * np.pi / config.azimuth_steps)
    el, az = np.meshgrid(elevations, azimuths, indexing="ij")
    directions = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)
    bins = np.broadcast_to(np.arange(config.azimuth_steps), el.shape).reshape(-1).astype(np.int64)
    directions = directions.reshape(-1, 3).astype(np.float32)
    return RayPattern(directions, bins, config.azimuth_steps, directions[:: config.azimuth_steps, 2].copy(),
                      np.cos(elevations).astype(np.float32), azimuths)


@dataclass
class FrameScene:
    """The ray-casting scene of one frame.

    `vehicle_of_triangle` (T,) int64: the vehicle id owning each triangle of the vehicle geometry;
    `reflectivity`: per-triangle reflectivity (float32, 0..1), static triangles first, then vehicle
    triangles.
    """

    scene: o3d.t.geometry.RaycastingScene
    static_geometry: int
    vehicle_geometry: int
    vehicle_of_triangle: np.ndarray
    num_static_triangles: int
    reflectivity: np.ndarray

    @property
    def owner_of_triangle(self) -> np.ndarray:
        """(static + vehicle triangles,) vehicle id of each triangle, -1 for static ones."""
        if self._owners is None:
            self._owners = np.concatenate([np.full(self.num_static_triangles, -1, np.int64), self.vehicle_of_triangle])
        return self._owners

    _owners: np.ndarray | None = None


def build_scene(static: Mesh, vehicles: Mesh, vehicle_of_triangle: np.ndarray) -> FrameScene:
    """A scene of the static mesh and the (already posed) vehicle mesh."""
    scene = o3d.t.geometry.RaycastingScene()
    ids = []
    for vertices, triangles, _ in (static, vehicles):
        ids.append(scene.add_triangles(
            o3d.core.Tensor(np.ascontiguousarray(vertices, np.float32)),
            o3d.core.Tensor(np.ascontiguousarray(triangles, np.uint32)),
        ))
    reflectivity = np.concatenate([static[2], vehicles[2]]).astype(np.float32)
    return FrameScene(scene, ids[0], ids[1], vehicle_of_triangle, len(static[1]), reflectivity)


@dataclass
class Obstacles:
    """What may stand above the ground: `footprints` (M, 4, 2) world xy corners of every vehicle
    and static object, `owners` (M,) vehicle id or -1. Of them, the axis-aligned buildings are
    also listed as boxes, `building_rows` (K,) into the footprints, `building_lows` /
    `building_highs` (K, 3) corners and `building_triangles` (K,) a triangle of each in the
    static mesh; a level LiDAR finds its hits on them without casting."""

    footprints: np.ndarray
    owners: np.ndarray
    building_rows: np.ndarray | None = None
    building_lows: np.ndarray | None = None
    building_highs: np.ndarray | None = None
    building_triangles: np.ndarray | None = None


@dataclass
class Scan:
    """One scan's returns: `points_in_lidar` (N, 4) float32 x, y, z, intensity; `hit_vehicle` (N,) int64;
    `rays_cast` how many rays went to Open3D; `ray_index` (N,) int64 the ray (channel * azimuth_steps
    + azimuth step) of each point."""

    points_in_lidar: np.ndarray
    hit_vehicle: np.ndarray
    rays_cast: int
    ray_index: np.ndarray


def polar_depth(footprints_in_lidar: np.ndarray, *, steps: int, range_m: float) -> np.ndarray:
    """(steps,) smallest horizontal distance of any footprint (M, 4, 2), LiDAR-frame xy, per azimuth bin."""
    depth = np.full(steps, np.inf)
    corners = footprints_in_lidar
    nearest = _footprint_distance(corners)
    near = np.flatnonzero(nearest < range_m + DEPTH_MARGIN_M)
    if len(near) == 0:
        return depth
    angles = np.arctan2(corners[near, :, 1], corners[near, :, 0])
    reference = angles[:, :1]
    relative = (angles - reference + np.pi) % (2 * np.pi) - np.pi
    lo = (reference[:, 0] + relative.min(1)) * steps / (2 * np.pi)
    hi = (reference[:, 0] + relative.max(1)) * steps / (2 * np.pi)
    lo_bins = np.floor(lo).astype(np.int64) - AZIMUTH_MARGIN_BINS
    hi_bins = np.ceil(hi).astype(np.int64) + AZIMUTH_MARGIN_BINS
    wide = (relative.max(1) - relative.min(1)) > np.pi * 0.9
    for k, a, b, full in zip(near, lo_bins, hi_bins, wide):
        d = nearest[k]
        if full or b - a >= steps:
            np.minimum(depth, d, out=depth)
            continue
        a %= steps
        b %= steps
        if a <= b:
            np.minimum(depth[a:b + 1], d, out=depth[a:b + 1])
        else:
            np.minimum(depth[a:], d, out=depth[a:])
            np.minimum(depth[:b + 1], d, out=depth[:b + 1])
    return depth


def _footprint_distance(corners: np.ndarray) -> np.ndarray:
    """(M,) distance from the origin to each quadrilateral (M, 4, 2); 0 when it contains the origin."""
    a = corners
    b = np.roll(corners, -1, axis=1)
    ab = b - a
    t = np.clip(-np.einsum("mkd,mkd->mk", a, ab) / np.maximum(np.einsum("mkd,mkd->mk", ab, ab), 1e-12), 0, 1)
    closest = a + t[..., None] * ab
    distance = np.linalg.norm(closest, axis=2).min(1)
    cross = ab[..., 0] * (-a[..., 1]) - ab[..., 1] * (-a[..., 0])
    inside = np.all(cross >= 0, axis=1) | np.all(cross <= 0, axis=1)
    return np.where(inside, 0.0, distance)


def own_body_rays(pattern: RayPattern, *, length_m: float, width_m: float, mount_m: float) -> np.ndarray:
    """(R,) True for the rays that meet the CAV's own box below the sensor (LiDAR frame).

    The sensor sits `mount_m` above the roof over the box's centre, so a ray meets the box exactly
    when it crosses the roof plane inside the footprint.
    """
    dz = pattern.sin_elevations.astype(np.float64)
    with np.errstate(divide="ignore"):
        reach = np.where(dz < 0, mount_m * pattern.cos_elevations / -dz, 1e9)  # horizontal, at the roof plane
    x = reach[:, None] * np.cos(pattern.azimuths)[None, :]
    y = reach[:, None] * np.sin(pattern.azimuths)[None, :]
    return ((np.abs(x) <= length_m / 2) & (np.abs(y) <= width_m / 2)).reshape(-1)


def _ground_hits(origin: np.ndarray, directions_world: np.ndarray, ground: Ground) -> np.ndarray:
    """(R,) float32 distance along each world ray to the ground: inf for rays that never meet it,
    nan where the solver could not tell (those rays are cast)."""
    g = ground.gradient(origin[None, :2])[0].astype(np.float32)
    h0 = float(ground.height(origin[None, :2])[0])
    descent = -directions_world[:, 2]
    if g[0] or g[1]:
        descent = descent + directions_world[:, 0] * g[0] + directions_world[:, 1] * g[1]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(descent > 1e-6, np.float32(origin[2] - h0) / descent, np.float32(np.inf))
    if max(ground.amplitudes_m) > 0:
        finite = np.flatnonzero(np.isfinite(t))
        d = directions_world[finite].astype(np.float64)
        tf = t[finite].astype(np.float64)
        for _ in range(4):  # Newton on z(t) - h(x(t), y(t))
            xy = origin[:2] + tf[:, None] * d[:, :2]
            f = origin[2] + tf * d[:, 2] - ground.height(xy)
            slope = d[:, 2] - np.einsum("ij,ij->i", ground.gradient(xy), d[:, :2])
            tf = tf - f / np.where(np.abs(slope) > 1e-9, slope, -1e-9)
        xy = origin[:2] + tf[:, None] * d[:, :2]
        residual = np.abs(origin[2] + tf * d[:, 2] - ground.height(xy))
        t[finite] = np.where((residual < 1e-4) & (tf > 0), tf, np.nan)
    return t


def building_distance(origin: np.ndarray, yaw: float, azimuths: np.ndarray, lows: np.ndarray,
                      highs: np.ndarray, *, range_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Per azimuth (S,) of a level sensor: horizontal distance to the first building face along it
    (inf for none) and which building (-1). Boxes are world-axis-aligned, (K, 2+) corners."""
    steps = len(azimuths)
    best = np.full(steps, np.inf)
    which = np.full(steps, -1, np.int64)
    if len(lows) == 0:
        return best, which
    rel_lo, rel_hi = lows[:, :2] - origin[:2], highs[:, :2] - origin[:2]
    nearest = np.linalg.norm(np.clip(0.0, rel_lo, rel_hi), axis=1)
    corners = np.stack([rel_lo, np.stack([rel_hi[:, 0], rel_lo[:, 1]], 1), rel_hi,
                        np.stack([rel_lo[:, 0], rel_hi[:, 1]], 1)], axis=1)
    angles = (np.arctan2(corners[..., 1], corners[..., 0]) - yaw) % (2 * np.pi)
    reference = angles[:, :1]
    relative = (angles - reference + np.pi) % (2 * np.pi) - np.pi
    lo_bins = np.floor((reference[:, 0] + relative.min(1)) * steps / (2 * np.pi)).astype(np.int64) - 1
    hi_bins = np.ceil((reference[:, 0] + relative.max(1)) * steps / (2 * np.pi)).astype(np.int64) + 1
    world_angles = azimuths + yaw
    cos_all, sin_all = np.cos(world_angles), np.sin(world_angles)
    for k in np.flatnonzero(nearest < range_m):
        bins = np.arange(lo_bins[k], hi_bins[k] + 1) % steps
        dx, dy = cos_all[bins], sin_all[bins]
        with np.errstate(divide="ignore", invalid="ignore"):
            tx1, tx2 = rel_lo[k, 0] / dx, rel_hi[k, 0] / dx
            ty1, ty2 = rel_lo[k, 1] / dy, rel_hi[k, 1] / dy
        t_near = np.fmax(np.fmin(tx1, tx2), np.fmin(ty1, ty2))
        t_far = np.fmin(np.fmax(tx1, tx2), np.fmax(ty1, ty2))
        hit = (t_far >= t_near) & (t_near > 0) & (t_near < best[bins])
        best[bins[hit]] = t_near[hit]
        which[bins[hit]] = k
    return best, which


BUILDING_MARGIN_M = 0.05
"""Band around a building face (or the ground's reach) where a ray is cast rather than solved."""


def _plan_level(origin, rotation, pattern, obstacles, own_vehicle_id, ground, own_rays, range_m):
    """`_plan` for a level LiDAR over flat ground: ground and building hits solved per channel and azimuth."""
    others = obstacles.owners != own_vehicle_id
    if obstacles.building_rows is not None:
        others[obstacles.building_rows] = False
    yaw = float(np.arctan2(rotation[1, 0], rotation[0, 0]))
    corners = obstacles.footprints[others] - origin[:2]
    depth = polar_depth(corners @ rotation[:2, :2], steps=pattern.azimuth_steps, range_m=range_m)
    depth = np.maximum(depth - DEPTH_MARGIN_M, 0.0)
    dz, cos_el = pattern.sin_elevations.astype(np.float64), pattern.cos_elevations.astype(np.float64)
    height = origin[2] - float(ground.height(origin[None, :2])[0])
    with np.errstate(divide="ignore"):
        t_ground = np.where(dz < 0, height / -dz, np.inf)
    reach = np.minimum(t_ground, range_m) * cos_el  # horizontal reach before the ground or the range
    shape = (len(dz), pattern.azimuth_steps)
    ground_first = reach[:, None] < depth[None, :]
    on_building = None
    if obstacles.building_rows is not None and len(obstacles.building_rows):
        tall = obstacles.building_highs[:, 2] > origin[2] + range_m * max(float(np.max(dz)), 0.0) + 0.5
        distance, which = building_distance(origin, yaw, pattern.azimuths, obstacles.building_lows[tall],
                                            obstacles.building_highs[tall], range_m=range_m)
        ground_first &= reach[:, None] < distance[None, :] - BUILDING_MARGIN_M
        on_building = (distance < depth)[None, :] & (distance[None, :] < reach[:, None] - BUILDING_MARGIN_M)
    ground_hit = ground_first & (t_ground <= range_m)[:, None]
    t_hit = np.where(ground_hit, t_ground.astype(np.float32)[:, None], np.float32(np.inf))
    if on_building is None:
        blocked = ~ground_first
        triangle = np.zeros(shape, np.int64)
    else:
        blocked = ~(ground_first | on_building)
        t_building = (distance[None, :] / cos_el[:, None]).astype(np.float32)
        t_hit = np.where(on_building, t_building, t_hit)
        triangles = obstacles.building_triangles[tall][np.maximum(which, 0)]
        triangle = np.where(on_building, triangles[None, :], 0)
    if own_rays is not None:
        own = own_rays.reshape(shape)
        blocked |= own
        t_hit[own] = np.inf
    return blocked.reshape(-1), t_hit.reshape(-1), triangle.reshape(-1)


def _plan(origin, rotation, pattern, obstacles, own_vehicle_id, ground, own_rays, range_m):
    """Which rays to cast, and the answer for the others.

    Returns `blocked` (R,) bool, True for rays that could meet something above the ground within
    range and must be cast; `t_hit` (R,) float32, the distance of the rays answered without
    casting (inf for no return, and for blocked rays); `triangle` (R,) int64, the static triangle
    each answered ray hit.
    """
    level = abs(rotation[2, 0]) < 1e-9 and abs(rotation[2, 1]) < 1e-9
    if level and max(ground.amplitudes_m) == 0.0:
        return _plan_level(origin, rotation, pattern, obstacles, own_vehicle_id, ground, own_rays, range_m)
    corners = obstacles.footprints[obstacles.owners != own_vehicle_id] - origin[:2]
    depth = polar_depth(corners @ rotation[:2, :2], steps=pattern.azimuth_steps, range_m=range_m)
    depth = np.maximum(depth - DEPTH_MARGIN_M, 0.0).astype(np.float32)
    world_dirs = _world_rays(pattern.directions, rotation, origin)[:, 3:]
    t_ground = _ground_hits(origin, world_dirs, ground)
    reach = np.minimum(t_ground, np.float32(range_m))
    horizontal = (reach * reach * (np.float32(1.0) - world_dirs[:, 2] ** 2)).reshape(-1, pattern.azimuth_steps)
    blocked = (depth[None, :] ** 2 < horizontal).reshape(-1) | np.isnan(t_ground)
    if own_rays is not None:
        blocked |= own_rays
    ground_t = np.where(~blocked & (t_ground <= range_m), t_ground, np.float32(np.inf)).astype(np.float32)
    return blocked, ground_t, np.zeros(len(blocked), np.int64)


def cast_scan(
    frame_scene: FrameScene,
    *,
    world_from_lidar: np.ndarray,
    pattern: RayPattern,
    config: LidarConfig,
    own_vehicle_id: int,
    rng: np.random.Generator,
    ground: Ground | None = None,
    obstacles: Obstacles | None = None,
    own_rays: np.ndarray | None = None,
    nthreads: int = 1,
) -> Scan:
    """The returns of every ray of the LiDAR at pose `world_from_lidar`; noise and dropout from `rng`.

    With `ground` and `obstacles` (and `own_rays`, the rays through the own body) only the rays that
    could meet something above the ground are cast; without them, every ray is.
    """
    directions = pattern.directions
    rotation = world_from_lidar[:3, :3]
    origin = world_from_lidar[:3, 3]
    count = len(directions)
    cast = None
    if ground is None or obstacles is None:
        t_hit = np.full(count, np.inf, np.float32)
        triangle = np.zeros(count, np.int64)
    else:
        blocked, t_hit, triangle = _plan(origin, rotation, pattern, obstacles, own_vehicle_id, ground,
                                         own_rays, config.range_m)
        if blocked.mean() < COMPACT_BELOW:
            cast = np.flatnonzero(blocked)
    rays = _world_rays(directions if cast is None else np.take(directions, cast, axis=0), rotation, origin)
    result = frame_scene.scene.cast_rays(o3d.core.Tensor(rays), nthreads=nthreads)
    t_cast = result["t_hit"].numpy()
    hit = np.flatnonzero(t_cast <= config.range_m)
    rows = hit if cast is None else cast[hit]
    t_hit[rows] = t_cast[hit]
    geometry = result["geometry_ids"].numpy()[hit]
    primitive = result["primitive_ids"].numpy()[hit].astype(np.int64)
    on_vehicle = geometry == frame_scene.vehicle_geometry
    triangle[rows] = primitive + on_vehicle * frame_scene.num_static_triangles
    mine = on_vehicle & (frame_scene.vehicle_of_triangle[np.where(on_vehicle, primitive, 0)] == own_vehicle_id)
    t_hit[rows[mine]] = np.inf  # a sensor masks returns from its own body
    return _returns(frame_scene, directions, t_hit, triangle, config=config, rng=rng, rays_cast=len(rays))


def _world_rays(directions: np.ndarray, rotation: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """(R, 6) float32 rays: the sensor origin and the directions rotated to the world (no BLAS threads)."""
    rays = np.empty((len(directions), 6), np.float32)
    rays[:, :3] = origin
    rotation = rotation.astype(np.float32)
    scratch = np.empty(len(directions), np.float32)
    for row in range(3):
        out = rays[:, 3 + row]
        np.multiply(directions[:, 0], rotation[row, 0], out=out)
        for col in (1, 2):
            np.multiply(directions[:, col], rotation[row, col], out=scratch)
            out += scratch
    return rays


def _returns(frame_scene, directions, t_hit, triangle, *, config, rng, rays_cast) -> Scan:
    """Points of the rays that returned within range, after dropout and noise.

    Intensity is the surface's reflectivity, fading linearly to half at the maximum range.
    """
    if config.dropout > 0:
        t_hit[rng.random(len(t_hit)) < config.dropout] = np.inf
    keep = np.flatnonzero(t_hit <= config.range_m)
    tri = triangle[keep]
    distance = t_hit[keep]
    if config.range_noise_m > 0:
        distance = distance + rng.normal(0.0, config.range_noise_m, len(distance)).astype(np.float32)
    points = np.empty((len(keep), 4), np.float32)
    unit = np.take(directions, keep, axis=0)  # np.take: several times faster than fancy row indexing
    for axis in range(3):
        np.multiply(unit[:, axis], distance, out=points[:, axis])
    fade = np.float32(1.0) - np.float32(0.5 / config.range_m) * distance
    np.multiply(np.take(frame_scene.reflectivity, tri), fade, out=points[:, 3])
    return Scan(points, np.take(frame_scene.owner_of_triangle, tri), rays_cast, keep)
