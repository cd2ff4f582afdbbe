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


def ray_pattern(config: LidarConfig) -> RayPattern:
    """channels x azimuth_steps rays spread evenly over the vertical and horizontal fields of view."""
    elevations = np.deg2rad(np.linspace(config.fov_up_deg, config.fov_down_deg, config.channels))
    azimuths = np.arange(config.azimuth_steps) * (2 * np.pi / config.azimuth_steps)
    el, az = np.meshgrid(elevations, azimuths, indexing="ij")
    directions = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)
    bins = np.broadcast_to(np.arange(config.azimuth_steps), el.shape).reshape(-1).astype(np.int64)
    return RayPattern(directions.reshape(-1, 3).astype(np.float32), bins, config.azimuth_steps)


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
    and static object, `owners` (M,) vehicle id or -1."""

    footprints: np.ndarray
    owners: np.ndarray


@dataclass
class Scan:
    """One scan's returns: `points_in_lidar` (N, 4) float32 x, y, z, intensity; `hit_vehicle` (N,) int64;
    `rays_cast` how many rays went to Open3D."""

    points_in_lidar: np.ndarray
    hit_vehicle: np.ndarray
    rays_cast: int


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


def own_body_rays(directions: np.ndarray, *, length_m: float, width_m: float, height_m: float,
                  mount_m: float) -> np.ndarray:
    """(R,) True for rays (LiDAR frame) that pass through the CAV's own box below the sensor."""
    low = np.array([-length_m / 2, -width_m / 2, -(height_m + mount_m)])
    high = np.array([length_m / 2, width_m / 2, -mount_m])
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / directions.astype(np.float64)
        t1, t2 = low * inv, high * inv
    t_near = np.nanmax(np.minimum(t1, t2), axis=1)
    t_far = np.nanmin(np.maximum(t1, t2), axis=1)
    return t_far >= np.maximum(t_near, 0.0)


def _ground_hits(origin: np.ndarray, directions_world: np.ndarray, ground: Ground) -> np.ndarray:
    """(R,) float32 distance along each world ray to the ground (inf for rays that never meet it)."""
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
        for _ in range(3):  # Newton on z(t) - h(x(t), y(t))
            xy = origin[:2] + tf[:, None] * d[:, :2]
            f = origin[2] + tf * d[:, 2] - ground.height(xy)
            slope = d[:, 2] - np.einsum("ij,ij->i", ground.gradient(xy), d[:, :2])
            tf = tf - f / np.where(np.abs(slope) > 1e-9, slope, -1e-9)
        t[finite] = np.where(tf > 0, tf, np.inf)
    return t


def _need_cast(origin, rotation, world_dirs, pattern, obstacles, own_vehicle_id, ground, own_rays, range_m):
    """(R,) True for rays that could meet something above the ground within range, and the ground distances."""
    t_ground = _ground_hits(origin, world_dirs, ground)
    corners = obstacles.footprints[obstacles.owners != own_vehicle_id] - origin[:2]
    depth = polar_depth(corners @ rotation[:2, :2], steps=pattern.azimuth_steps, range_m=range_m)
    depth = np.maximum(depth - DEPTH_MARGIN_M, 0.0).astype(np.float32)
    level = np.float32(1.0) - world_dirs[:, 2] * world_dirs[:, 2]
    reach = np.minimum(t_ground, np.float32(range_m))
    # horizontal reach before the ground or the range, compared squared to the obstacle distance
    horizontal = (reach * reach * level).reshape(-1, pattern.azimuth_steps)
    blocked = (depth[None, :] ** 2 < horizontal).reshape(-1)
    if own_rays is not None:
        blocked |= own_rays
    return blocked, t_ground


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
    rays = _world_rays(directions, world_from_lidar)
    world_dirs = rays[:, 3:]
    t_hit = np.full(count, np.inf, np.float32)
    triangle = np.full(count, -1, np.int64)
    cast = None
    if ground is not None and obstacles is not None:
        blocked, t_ground = _need_cast(origin, rotation, world_dirs, pattern, obstacles, own_vehicle_id,
                                       ground, own_rays, config.range_m)
        free = ~blocked & (t_ground <= config.range_m)
        t_hit[free] = t_ground[free]
        triangle[free] = 0  # a ground triangle of the static mesh: same reflectivity
        if blocked.mean() < COMPACT_BELOW:
            cast = np.flatnonzero(blocked)
            rays = rays[cast]
    result = frame_scene.scene.cast_rays(o3d.core.Tensor(rays), nthreads=nthreads)
    t_cast = result["t_hit"].numpy()
    hit = np.flatnonzero(t_cast <= config.range_m)
    rows = hit if cast is None else cast[hit]
    t_hit[rows] = t_cast[hit]
    geometry = result["geometry_ids"].numpy()[hit]
    primitive = result["primitive_ids"].numpy()[hit].astype(np.int64)
    triangle[rows] = primitive + (geometry == frame_scene.vehicle_geometry) * frame_scene.num_static_triangles
    return _returns(frame_scene, directions, t_hit, triangle, config=config,
                    own_vehicle_id=own_vehicle_id, rng=rng, rays_cast=len(rays))


def _world_rays(directions: np.ndarray, world_from_lidar: np.ndarray) -> np.ndarray:
    """(R, 6) float32 rays: the sensor origin and the directions rotated to the world (no BLAS threads)."""
    rays = np.empty((len(directions), 6), np.float32)
    rays[:, :3] = world_from_lidar[:3, 3]
    rotation = world_from_lidar[:3, :3].astype(np.float32)
    scratch = np.empty(len(directions), np.float32)
    for row in range(3):
        out = rays[:, 3 + row]
        np.multiply(directions[:, 0], rotation[row, 0], out=out)
        for col in (1, 2):
            np.multiply(directions[:, col], rotation[row, col], out=scratch)
            out += scratch
    return rays


def _returns(frame_scene, directions, t_hit, triangle, *, config, own_vehicle_id, rng, rays_cast) -> Scan:
    """Points of the rays that returned within range, without the own body, after dropout and noise.

    Intensity is the surface's reflectivity, fading linearly to half at the maximum range.
    """
    keep = np.flatnonzero(t_hit <= config.range_m)
    tri = triangle[keep]
    owner = frame_scene.owner_of_triangle[tri]
    chosen = owner != own_vehicle_id
    if config.dropout > 0:
        chosen &= rng.random(len(keep)) >= config.dropout
    keep, tri, owner = keep[chosen], tri[chosen], owner[chosen]
    distance = t_hit[keep]
    if config.range_noise_m > 0:
        distance = distance + rng.normal(0.0, config.range_noise_m, len(distance)).astype(np.float32)
    points = np.empty((len(keep), 4), np.float32)
    np.multiply(directions[keep], distance[:, None], out=points[:, :3])
    points[:, 3] = frame_scene.reflectivity[tri] * (1.0 - 0.5 / config.range_m * distance)
    return Scan(points, owner, rays_cast)
