"""A spinning multi-channel LiDAR, ray cast with Open3D against a frame's whole scene.

Each CAV's scan casts its rays from the sensor origin against the static scenery (ground,
buildings, walls, poles, trees) and every vehicle of that frame; returns on the CAV's own body
are dropped (as a real sensor masks them).

Only rays that can meet something other than the ground are cast. A level LiDAR over flat ground
(`cast_level_scan`) keeps, per channel and azimuth, the nearest distance at which a vehicle and
a static object could stand in the ray's way (their footprints and heights), solves the ground
and the tall buildings exactly, and casts against two scenes: the posed vehicles of the frame
and the static objects (built once, without the ground), keeping the nearer hit. Other poses
(`cast_scan`) cast against one scene of everything with a polar map per azimuth. Both equal
casting every ray against one scene of everything (tested).
"""

from __future__ import annotations

import ctypes
import ctypes.util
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
HEIGHT_MARGIN_M = 0.1
"""Safety margin of the obstacle heights in the level LiDAR's map, metres."""


M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
"""glibc `mallopt` parameters."""
MMAP_THRESHOLD_BYTES = 32 << 20
"""Allocations under this size come from the heap (glibc's largest allowed value)."""
TRIM_THRESHOLD_BYTES = 128 << 20
"""Free memory at the heap's top beyond this is given back to the system."""


def retain_freed_memory() -> bool:
    """Let this process keep freed memory mapped, so that a scan's arrays of a few MB reuse it.

    Every scan allocates tens of MB of short-lived arrays; by default glibc maps each array
    over its dynamic threshold afresh and gives it back when freed, so every scan page-faults
    (about a third of a scan's CPU time here). Process-wide; True when glibc took the setting.
    """
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError):
        return False
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))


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
    tan_elevations: np.ndarray | None = None
    """(C,) float64 tangent of each channel's elevation, channel order (descending)."""
    direction_columns: np.ndarray | None = None
    """(3, R) float32 the x, y and z components of `directions`, each contiguous."""


def ray_pattern(config: LidarConfig) -> RayPattern:
    """channels x azimuth_steps rays spread evenly over the vertical and horizontal fields of view."""
    elevations = np.deg2rad(np.linspace(config.fov_up_deg, config.fov_down_deg, config.channels))
    azimuths = np.arange(config.azimuth_steps) * (2 * np.pi / config.azimuth_steps)
    el, az = np.meshgrid(elevations, azimuths, indexing="ij")
    directions = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)
    bins = np.broadcast_to(np.arange(config.azimuth_steps), el.shape).reshape(-1).astype(np.int64)
    directions = directions.reshape(-1, 3).astype(np.float32)
    return RayPattern(directions, bins, config.azimuth_steps, directions[:: config.azimuth_steps, 2].copy(),
                      np.cos(elevations).astype(np.float32), azimuths, np.tan(elevations),
                      np.ascontiguousarray(directions.T))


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
    bottoms: np.ndarray | None = None
    """(M,) lowest world z of each obstacle (None: unknown, the level LiDAR is not used)."""
    tops: np.ndarray | None = None
    """(M,) highest world z of each obstacle."""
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
    inside = np.zeros((len(reach), pattern.azimuth_steps), bool)
    # only channels reaching the roof within its half diagonal can cross it inside the footprint
    near = np.flatnonzero(reach <= np.hypot(length_m / 2, width_m / 2) * (1 + 1e-9))
    x = reach[near, None] * np.cos(pattern.azimuths)[None, :]
    y = reach[near, None] * np.sin(pattern.azimuths)[None, :]
    inside[near] = (np.abs(x) <= length_m / 2) & (np.abs(y) <= width_m / 2)
    return inside.reshape(-1)


@dataclass
class OwnHits:
    """The rays of a CAV's LiDAR that meet its own body, the same in every frame (the sensor is
    fixed to the body): `rows` (K,) int64 ascending ray indices, `t_m` (K,) float32 distances."""

    rows: np.ndarray
    t_m: np.ndarray


def own_body_hits(pattern: RayPattern, body: Mesh, *, sensor_height_m: float, own_rays: np.ndarray) -> OwnHits:
    """Cast the rays `own_rays` (see `own_body_rays`) against the CAV's `body` mesh (body frame),
    the sensor `sensor_height_m` above the body frame's origin."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(body[0], np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(body[1], np.uint32)))
    rows = np.flatnonzero(own_rays)
    rays = np.empty((len(rows), 6), np.float32)
    rays[:, :3] = (0.0, 0.0, sensor_height_m)
    rays[:, 3:] = np.take(pattern.directions, rows, axis=0)
    t = scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=1)["t_hit"].numpy()
    hit = np.isfinite(t)
    return OwnHits(rows[hit], t[hit].copy())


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
    return _returns(frame_scene, directions, t_hit, triangle, config=config, rng=rng, rays_cast=len(rays),
                    direction_columns=pattern.direction_columns)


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


def _returns(frame_scene, directions, t_hit, triangle, *, config, rng, rays_cast, direction_columns=None) -> Scan:
    """Points of the rays that returned within range, after dropout and noise.

    Intensity is the surface's reflectivity, fading linearly to half at the maximum range.
    """
    if config.dropout > 0:
        t_hit[rng.random(len(t_hit)) < config.dropout] = np.inf
    keep = np.flatnonzero(t_hit <= np.float32(config.range_m))
    tri = np.take(triangle, keep).astype(np.intp, copy=False)  # np.take: several times faster than fancy indexing, with intp indices
    distance = np.take(t_hit, keep)
    if config.range_noise_m > 0:
        distance = distance + rng.normal(0.0, config.range_noise_m, len(distance)).astype(np.float32)
    points = np.empty((len(keep), 4), np.float32)
    columns = directions.T if direction_columns is None else direction_columns
    for axis in range(3):
        np.multiply(np.take(columns[axis], keep), distance, out=points[:, axis])
    fade = np.float32(1.0) - np.float32(0.5 / config.range_m) * distance
    np.multiply(np.take(frame_scene.reflectivity, tri), fade, out=points[:, 3])
    return Scan(points, np.take(frame_scene.owner_of_triangle, tri), rays_cast, keep)


# --- a level LiDAR over flat ground: two scenes, a per-channel obstacle map ------------------------
@dataclass
class StaticScene:
    """The static objects as one ray-casting scene, built once per town: the static mesh's
    triangles from `first_triangle` on (the ground before them is solved without casting), so
    that primitive p of `scene` is triangle `first_triangle + p` of the static mesh."""

    scene: o3d.t.geometry.RaycastingScene
    first_triangle: int


def build_static_scene(static: Mesh, *, first_triangle: int) -> StaticScene:
    """The scene of `static`'s triangles from `first_triangle` on, its acceleration structure built."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(static[0], np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(static[1][first_triangle:], np.uint32)))
    _commit(scene)
    return StaticScene(scene, int(first_triangle))


@dataclass
class SplitScene:
    """A frame's ray-casting scenes: the shared static objects and the frame's posed vehicles.

    Triangles are numbered as in `FrameScene`: the whole static mesh (ground included) first,
    then the vehicle triangles. `vehicle_of_triangle` (T,) int64 vehicle id of each vehicle
    triangle; `reflectivity` (static + T,) float32; `owner_of_triangle` (static + T,) int64
    vehicle id, -1 for static triangles.
    """

    static: StaticScene
    vehicles: o3d.t.geometry.RaycastingScene
    vehicle_of_triangle: np.ndarray
    num_static_triangles: int
    reflectivity: np.ndarray
    owner_of_triangle: np.ndarray


def build_split_scene(static_scene: StaticScene, static_reflectivity: np.ndarray, vehicles: Mesh,
                      vehicle_of_triangle: np.ndarray) -> SplitScene:
    """The frame's scenes from the shared static scene and the (already posed) vehicle mesh;
    the vehicle scene's acceleration structure is built here."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(vehicles[0], np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(vehicles[1], np.uint32)))
    _commit(scene)
    count = len(static_reflectivity)
    owners = np.concatenate([np.full(count, -1, np.int64), np.asarray(vehicle_of_triangle, np.int64)])
    reflectivity = np.concatenate([static_reflectivity, vehicles[2]]).astype(np.float32)
    return SplitScene(static_scene, scene, np.asarray(vehicle_of_triangle, np.int64), count, reflectivity, owners)


def _commit(scene: o3d.t.geometry.RaycastingScene) -> None:
    """Build a scene's acceleration structure now (Open3D builds it on the first cast)."""
    scene.cast_rays(o3d.core.Tensor(np.zeros((1, 6), np.float32)), nthreads=1)


def is_level(world_from_lidar: np.ndarray, ground: Ground) -> bool:
    """Whether the LiDAR stands upright over flat ground (the case `cast_level_scan` serves)."""
    rotation = world_from_lidar[:3, :3]
    return abs(rotation[2, 0]) < 1e-9 and abs(rotation[2, 1]) < 1e-9 and max(ground.amplitudes_m) == 0.0


def obstacle_depth(footprints_in_lidar: np.ndarray, bottoms_m: np.ndarray, tops_m: np.ndarray, *,
                   tan_elevations: np.ndarray, steps: int, range_m: float) -> np.ndarray:
    """(C, steps) float32 smallest horizontal distance (less the margin) at which a ray of channel
    c and azimuth step a may meet one of the obstacles; inf where none can.

    `footprints_in_lidar` (M, 4, 2) LiDAR-frame xy corners; `bottoms_m` / `tops_m` (M,) the
    obstacles' lowest and highest z relative to the sensor. A level ray rises `tan(elevation)`
    per horizontal metre, so over the footprint (between its nearest and farthest horizontal
    distance) it can only meet the obstacle when its height there spans the obstacle's.
    """
    channels = len(tan_elevations)
    depth = np.full((channels, steps), np.inf, np.float32)
    if len(footprints_in_lidar) == 0:
        return depth
    corners = footprints_in_lidar
    nearest = _footprint_distance(corners)
    near = np.flatnonzero(nearest < range_m + DEPTH_MARGIN_M)
    if len(near) == 0:
        return depth
    corners = corners[near]
    near_m = np.maximum(nearest[near] - DEPTH_MARGIN_M, 1e-3)
    far_m = np.linalg.norm(corners, axis=2).max(1) + DEPTH_MARGIN_M
    top = tops_m[near] + HEIGHT_MARGIN_M
    bottom = bottoms_m[near] - HEIGHT_MARGIN_M
    highest = np.maximum(top / near_m, top / far_m)  # the ray passes over when its tangent is larger
    lowest = np.minimum(bottom / near_m, bottom / far_m)  # and under when smaller
    descending = -np.asarray(tan_elevations, np.float64)  # ascending order for searchsorted
    first = np.searchsorted(descending, -highest, side="left")
    last = np.searchsorted(descending, -lowest, side="right")
    angles = np.arctan2(corners[:, :, 1], corners[:, :, 0])
    reference = angles[:, :1]
    relative = (angles - reference + np.pi) % (2 * np.pi) - np.pi
    lo_bins = np.floor((reference[:, 0] + relative.min(1)) * steps / (2 * np.pi)).astype(np.int64) - AZIMUTH_MARGIN_BINS
    hi_bins = np.ceil((reference[:, 0] + relative.max(1)) * steps / (2 * np.pi)).astype(np.int64) + AZIMUTH_MARGIN_BINS
    wide = ((relative.max(1) - relative.min(1)) > np.pi * 0.9) | (hi_bins - lo_bins >= steps)
    for d, c0, c1, a, b, full in zip(near_m.astype(np.float32), first, last, lo_bins, hi_bins, wide):
        if c0 >= c1:
            continue
        rows = depth[c0:c1]
        if full:
            np.minimum(rows, d, out=rows)
            continue
        a %= steps
        b %= steps
        if a <= b:
            np.minimum(rows[:, a:b + 1], d, out=rows[:, a:b + 1])
        else:
            np.minimum(rows[:, a:], d, out=rows[:, a:])
            np.minimum(rows[:, :b + 1], d, out=rows[:, :b + 1])
    return depth


@dataclass
class LevelPlan:
    """What a level LiDAR over flat ground casts, and the answer without casting.

    All (R,) in ray order: `t_hit` float32 distance to the ground or a tall building (inf for no
    return within range); `triangle` int32 the static triangle of that answer; `vehicle_rays` /
    `static_rays` bool, the rays to cast against the vehicle / static scene;
    `static_depth` float32 the nearest horizontal distance a static object may stand at;
    `building_depth` (S,) float32 per azimuth step, that of the tall buildings (inf for none),
    so that nothing of the static scene stands nearer than the smaller of the two;
    `vehicle_depth` float32 the same for the other vehicles.
    """

    t_hit: np.ndarray
    triangle: np.ndarray
    vehicle_rays: np.ndarray
    static_rays: np.ndarray
    static_depth: np.ndarray
    building_depth: np.ndarray
    vehicle_depth: np.ndarray


def plan_level(origin: np.ndarray, yaw: float, pattern: RayPattern, obstacles: Obstacles, *, own_vehicle_id: int,
               ground: Ground, own_rays: np.ndarray | None, range_m: float) -> LevelPlan:
    """The `LevelPlan` of a LiDAR at `origin` (world) turned by `yaw` about the vertical."""
    steps, channels = pattern.azimuth_steps, len(pattern.cos_elevations)
    z0 = float(origin[2])
    c, s = np.cos(yaw), np.sin(yaw)
    to_lidar = np.array([[c, -s], [s, c]])  # xy_lidar = xy_world_rel @ to_lidar
    static = obstacles.owners < 0
    vehicle = ~static & (obstacles.owners != own_vehicle_id)
    distance = which = tall = None
    if obstacles.building_rows is not None and len(obstacles.building_rows):
        dz = pattern.sin_elevations.astype(np.float64)
        tall = obstacles.building_highs[:, 2] > z0 + range_m * max(float(np.max(dz)), 0.0) + 0.5
        static[obstacles.building_rows[tall]] = False  # solved exactly below
        distance, which = building_distance(origin, yaw, pattern.azimuths, obstacles.building_lows[tall],
                                            obstacles.building_highs[tall], range_m=range_m)

    def depth_of(rows):
        corners = (obstacles.footprints[rows] - origin[:2]) @ to_lidar
        return obstacle_depth(corners, obstacles.bottoms[rows] - z0, obstacles.tops[rows] - z0,
                              tan_elevations=pattern.tan_elevations, steps=steps, range_m=range_m)

    vehicle_depth, static_depth = depth_of(vehicle), depth_of(static)
    dz, cos_el = pattern.sin_elevations.astype(np.float64), pattern.cos_elevations.astype(np.float64)
    height = z0 - float(ground.height(origin[None, :2])[0])
    with np.errstate(divide="ignore"):
        t_ground = np.where(dz < 0, height / -dz, np.inf)
    reach = (np.minimum(t_ground, range_m) * cos_el).astype(np.float32)  # horizontal, before the ground or the range
    ground_t = np.where(t_ground <= range_m, t_ground, np.inf).astype(np.float32)
    shape = (channels, steps)
    if distance is None:
        building_depth = np.full(steps, np.inf, np.float32)
        first_surface = np.broadcast_to(reach[:, None], shape)
        t_hit = np.broadcast_to(ground_t[:, None], shape).copy()
        triangle = np.zeros(shape, np.int32)
        band = None
    else:
        distance32 = distance.astype(np.float32)
        margin = np.float32(BUILDING_MARGIN_M)
        building_depth = distance32 - margin
        first_surface = np.minimum(reach[:, None], distance32[None, :])
        on_building = distance32[None, :] < (reach - margin)[:, None]
        # neither surely the building nor surely the ground (within the margin): the cast tells
        band = (reach + margin)[:, None] >= distance32[None, :]
        band &= ~on_building
        t_building = distance32[None, :] * (np.float32(1.0) / pattern.cos_elevations)[:, None]
        t_hit = np.where(on_building, t_building, ground_t[:, None])
        triangles = obstacles.building_triangles[tall][np.maximum(which, 0)].astype(np.int32)
        triangle = np.where(on_building, triangles[None, :], np.int32(0))
    vehicle_rays = vehicle_depth < first_surface
    static_rays = static_depth < first_surface
    if band is not None:
        static_rays |= band
    vehicle_rays = vehicle_rays.reshape(-1)
    if own_rays is not None:
        vehicle_rays |= own_rays
    return LevelPlan(t_hit.reshape(-1), triangle.reshape(-1), vehicle_rays, static_rays.reshape(-1),
                     static_depth.reshape(-1), building_depth, vehicle_depth.reshape(-1))


def _level_rays(pattern: RayPattern, rows: np.ndarray, rotation: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """(N, 6) float32 world rays of the pattern's rays `rows` for a level LiDAR (a turn about z)."""
    rays = np.empty((len(rows), 6), np.float32)
    rays[:, :3] = origin
    columns = pattern.direction_columns
    x, y = np.take(columns[0], rows), np.take(columns[1], rows)
    c, s = np.float32(rotation[0, 0]), np.float32(rotation[1, 0])
    scratch = np.empty(len(rows), np.float32)
    np.multiply(x, c, out=rays[:, 3])
    rays[:, 3] -= np.multiply(y, s, out=scratch)
    np.multiply(x, s, out=rays[:, 4])
    rays[:, 4] += np.multiply(y, c, out=scratch)
    rays[:, 5] = np.take(columns[2], rows)
    return rays


def _cast(scene: o3d.t.geometry.RaycastingScene, pattern: RayPattern, rows: np.ndarray, rotation: np.ndarray,
          origin: np.ndarray, *, range_m: float, nthreads: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cast the rays `rows` of a level LiDAR; the rows that hit within range, their distances and primitives."""
    rays = _level_rays(pattern, rows, rotation, origin)
    result = scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=nthreads)  # shares the array
    t = result["t_hit"].numpy()
    hit = np.flatnonzero(t <= range_m)
    return rows[hit], t[hit], result["primitive_ids"].numpy()[hit].astype(np.intp)


def cast_level_scan(
    split: SplitScene,
    *,
    world_from_lidar: np.ndarray,
    pattern: RayPattern,
    config: LidarConfig,
    own_vehicle_id: int,
    rng: np.random.Generator,
    ground: Ground,
    obstacles: Obstacles,
    own_rays: np.ndarray | None = None,
    own_hits: OwnHits | None = None,
    nthreads: int = 1,
) -> Scan:
    """`cast_scan` for a level LiDAR over flat ground (see `is_level`): the rays that may meet a
    vehicle are cast against the vehicle scene, then those that may meet a static object before
    any vehicle hit against the static scene; the nearest of the casts and the exact ground and
    building answer wins, and a ray whose nearest surface is the own body returns nothing.

    The own body's hits come from `own_hits` when given (the rays through the own box that miss
    the body are then like any other), else the rays `own_rays` are cast.
    """
    rotation = world_from_lidar[:3, :3]
    origin = world_from_lidar[:3, 3]
    yaw = float(np.arctan2(rotation[1, 0], rotation[0, 0]))
    plan = plan_level(origin, yaw, pattern, obstacles, own_vehicle_id=own_vehicle_id, ground=ground,
                      own_rays=None if own_hits is not None else own_rays, range_m=config.range_m)
    t_hit, triangle, static_rays = plan.t_hit, plan.triangle, plan.static_rays
    steps = pattern.azimuth_steps
    cos_el = pattern.cos_elevations
    if own_hits is not None:  # cast an own-body ray only where another vehicle may stand nearer
        own_rows, own_t = own_hits.rows, own_hits.t_m
        own_reach = own_t * np.take(cos_el, own_rows // steps)
        plan.vehicle_rays[own_rows] &= np.take(plan.vehicle_depth, own_rows) < own_reach
    vehicle_rows = np.flatnonzero(plan.vehicle_rays)
    rows, t, primitive = _cast(split.vehicles, pattern, vehicle_rows, rotation, origin, range_m=config.range_m,
                               nthreads=nthreads)
    # nothing of the static scene stands nearer than the plan says: rays that hit a vehicle before that skip it
    static_near = np.minimum(np.take(plan.static_depth, rows), np.take(plan.building_depth, rows % steps))
    static_rays[rows[t * np.take(cos_el, rows // steps) < static_near]] = False
    nearer = t < np.take(t_hit, rows)
    rows, primitive = rows[nearer], primitive[nearer]
    t_hit[rows] = t[nearer]
    triangle[rows] = primitive + np.int32(split.num_static_triangles)
    mine = rows[np.take(split.vehicle_of_triangle, primitive) == own_vehicle_id]
    if own_hits is not None:
        static_near = np.minimum(np.take(plan.static_depth, own_rows), np.take(plan.building_depth, own_rows % steps))
        static_rays[own_rows[own_reach < static_near]] = False
        body_first = own_t < np.take(t_hit, own_rows)
        own_rows, own_t = own_rows[body_first], own_t[body_first]
        t_hit[own_rows] = own_t
    static_rows = np.flatnonzero(static_rays)
    rows_s, t_s, primitive_s = _cast(split.static.scene, pattern, static_rows, rotation, origin,
                                     range_m=config.range_m, nthreads=nthreads)
    nearer = t_s < np.take(t_hit, rows_s)
    rows_s = rows_s[nearer]
    t_hit[rows_s] = t_s[nearer]
    triangle[rows_s] = primitive_s[nearer] + np.int32(split.static.first_triangle)
    if len(mine):  # a sensor masks returns from its own body, unless something nearer stood in the way
        mine = mine[np.take(split.owner_of_triangle, np.take(triangle, mine)) == own_vehicle_id]
        t_hit[mine] = np.inf
    if own_hits is not None:
        t_hit[own_rows[np.take(t_hit, own_rows) == own_t]] = np.inf
    return _returns(split, pattern.directions, t_hit, triangle, config=config, rng=rng,
                    rays_cast=len(vehicle_rows) + len(static_rows), direction_columns=pattern.direction_columns)
