"""Lean triangle meshes: vehicle bodies (a few hundred triangles each) and box-like scenery.

A mesh is `(vertices (V, 3) float64, triangles (T, 3) int64, reflectivity (T,) float32)`; vehicle
meshes live in the body frame (x forward, y left, z up, z = 0 on the ground, centred in x and y)
and stay inside the box [-L/2, L/2] x [-W/2, W/2] x [0, H].
"""

from __future__ import annotations

import numpy as np

from adamap.world.vehicles import VehicleSpec

Mesh = tuple[np.ndarray, np.ndarray, np.ndarray]

_BOX_TRIANGLES = np.array([
    [0, 2, 1], [0, 3, 2],  # bottom
    [4, 5, 6], [4, 6, 7],  # top
    [0, 1, 5], [0, 5, 4],
    [1, 2, 6], [1, 6, 5],
    [2, 3, 7], [2, 7, 6],
    [3, 0, 4], [3, 4, 7],
])

BODY, GLASS, TYRE = 0.7, 0.15, 0.08
"""Reflectivity of paint, windows and tyres (intensity scale 0..1)."""


def frustum(bottom: tuple, top: tuple, z0: float, z1: float, *, reflectivity: float) -> Mesh:
    """A six-faced solid: rectangle `bottom` (x0, x1, y0, y1) at z0 and rectangle `top` at z1."""
    def ring(rect, z):
        x0, x1, y0, y1 = rect
        return [[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]]

    vertices = np.array(ring(bottom, z0) + ring(top, z1), dtype=np.float64)
    return vertices, _BOX_TRIANGLES.copy(), np.full(12, reflectivity, np.float32)


def box(x0, x1, y0, y1, z0, z1, *, reflectivity: float) -> Mesh:
    """An axis-aligned box."""
    return frustum((x0, x1, y0, y1), (x0, x1, y0, y1), z0, z1, reflectivity=reflectivity)


def wheel(x: float, y: float, radius: float, width: float, *, segments: int = 8) -> Mesh:
    """A cylinder with its axis along y, standing on z = 0."""
    angles = np.arange(segments) * 2 * np.pi / segments
    ring = np.stack([x + radius * np.cos(angles), np.zeros(segments), radius + radius * np.sin(angles)], 1)
    left, right = ring.copy(), ring.copy()
    left[:, 1], right[:, 1] = y + width / 2, y - width / 2
    centres = np.array([[x, y + width / 2, radius], [x, y - width / 2, radius]])
    vertices = np.concatenate([left, right, centres])
    k = np.arange(segments)
    n = (k + 1) % segments
    sides = np.concatenate([np.stack([k, n, segments + n], 1), np.stack([k, segments + n, segments + k], 1)])
    caps = np.concatenate([
        np.stack([np.full(segments, 2 * segments), n, k], 1),
        np.stack([np.full(segments, 2 * segments + 1), segments + k, segments + n], 1),
    ])
    triangles = np.concatenate([sides, caps])
    return vertices, triangles, np.full(len(triangles), TYRE, np.float32)


def merge(meshes: list[Mesh]) -> Mesh:
    """One mesh from many."""
    vertices, triangles, reflect, base = [], [], [], 0
    for v, t, r in meshes:
        vertices.append(v)
        triangles.append(t + base)
        reflect.append(r)
        base += len(v)
    return np.concatenate(vertices), np.concatenate(triangles), np.concatenate(reflect)


def _wheels(spec: VehicleSpec) -> list[Mesh]:
    r, half_w = spec.wheel_radius_m, spec.width_m / 2
    width = 0.26 if spec.type_name in ("bus", "truck") else 0.22
    y = half_w - width / 2 - 0.02
    return [wheel(x, side * y, r, width) for x in (-spec.axle_m, spec.axle_m) for side in (1, -1)]


def _car(spec: VehicleSpec, *, belt: float, cabin_bottom: tuple, cabin_top: tuple, top_width: float) -> list[Mesh]:
    """Lower body with hood and boot, and a glass cabin on top."""
    L, W, H = spec.length_m, spec.width_m, spec.height_m
    clearance = 0.55 * spec.wheel_radius_m
    lower = box(-L / 2, L / 2, -W / 2 + 0.02, W / 2 - 0.02, clearance, belt * H, reflectivity=BODY)
    half_bottom, half_top = 0.47 * W, top_width * W / 2
    cabin = frustum(
        (cabin_bottom[0] * L, cabin_bottom[1] * L, -half_bottom, half_bottom),
        (cabin_top[0] * L, cabin_top[1] * L, -half_top, half_top),
        belt * H, H, reflectivity=GLASS,
    )
    return [lower, cabin]


def _pickup(spec: VehicleSpec) -> list[Mesh]:
    L, W, H = spec.length_m, spec.width_m, spec.height_m
    parts = _car(spec, belt=0.55, cabin_bottom=(-0.10, 0.22), cabin_top=(-0.08, 0.08), top_width=0.85)
    bed = box(-L / 2, -0.12 * L, -W / 2 + 0.02, W / 2 - 0.02, 0.55 * H, 0.55 * H + 0.3, reflectivity=BODY)
    return parts + [bed]


def _box_truck(spec: VehicleSpec) -> list[Mesh]:
    L, W, H = spec.length_m, spec.width_m, spec.height_m
    r = spec.wheel_radius_m
    cab_top = min(H, 2.6)
    chassis = box(-L / 2, L / 2, -W / 2 + 0.1, W / 2 - 0.1, 0.6 * r, 1.6 * r, reflectivity=BODY)
    cab = frustum((0.25 * L, L / 2, -W / 2, W / 2), (0.25 * L, 0.44 * L, -0.46 * W, 0.46 * W),
                  1.6 * r, cab_top, reflectivity=BODY)
    cargo = box(-L / 2, 0.23 * L, -W / 2, W / 2, 1.6 * r, H, reflectivity=BODY)
    return [chassis, cab, cargo]


def _bus(spec: VehicleSpec) -> list[Mesh]:
    L, W, H = spec.length_m, spec.width_m, spec.height_m
    lower = box(-L / 2, L / 2, -W / 2, W / 2, 0.3, 0.42 * H, reflectivity=BODY)
    windows = box(-L / 2 + 0.1, L / 2 - 0.05, -0.48 * W, 0.48 * W, 0.42 * H, 0.9 * H, reflectivity=GLASS)
    roof = frustum((-L / 2, L / 2, -W / 2, W / 2), (-L / 2 + 0.4, L / 2 - 0.4, -0.45 * W, 0.45 * W),
                   0.9 * H, H, reflectivity=BODY)
    return [lower, windows, roof]


def vehicle_mesh(spec: VehicleSpec) -> Mesh:
    """The body-frame mesh of `spec`: cabin, hood, wheels (about 150 triangles)."""
    name = spec.type_name
    if name == "sedan":
        parts = _car(spec, belt=0.6, cabin_bottom=(-0.32, 0.17), cabin_top=(-0.22, 0.04), top_width=0.8)
    elif name == "suv":
        parts = _car(spec, belt=0.56, cabin_bottom=(-0.47, 0.2), cabin_top=(-0.45, 0.06), top_width=0.85)
    elif name == "van":
        parts = _car(spec, belt=0.46, cabin_bottom=(-0.5, 0.3), cabin_top=(-0.5, 0.13), top_width=0.9)
    elif name == "truck":
        parts = _pickup(spec) if spec.length_m < 6.0 else _box_truck(spec)
    else:
        parts = _bus(spec)
    return merge(parts + _wheels(spec))


def diamond(center: np.ndarray, radius_xy: float, radius_z: float, *, reflectivity: float) -> Mesh:
    """An octahedron (a tree crown)."""
    cx, cy, cz = center
    vertices = np.array([
        [cx + radius_xy, cy, cz], [cx, cy + radius_xy, cz], [cx - radius_xy, cy, cz], [cx, cy - radius_xy, cz],
        [cx, cy, cz + radius_z], [cx, cy, cz - radius_z],
    ])
    triangles = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4], [1, 0, 5], [2, 1, 5], [3, 2, 5], [0, 3, 5]])
    return vertices, triangles, np.full(8, reflectivity, np.float32)


def visible_surface(mesh: Mesh, *, points: int, rng: np.random.Generator, directions: int = 32) -> np.ndarray:
    """(N <= points, 3) points of `mesh`'s outer surface, as a LiDAR around it could see them.

    Points are sampled on the triangles by area; a point is kept when a ray from it leaves the
    mesh unhit in at least one of `directions` directions of the upper hemisphere and the
    horizon (so faces inside the body, where its parts overlap, and the underside drop out).
    """
    import open3d as o3d

    vertices, triangles, _ = mesh
    corners = vertices[triangles]
    areas = np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1) / 2
    chosen = rng.choice(len(triangles), size=points, p=areas / areas.sum())
    u, v = rng.random(points), rng.random(points)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    c = corners[chosen]
    samples = c[:, 0] + u[:, None] * (c[:, 1] - c[:, 0]) + v[:, None] * (c[:, 2] - c[:, 0])
    golden = np.pi * (3 - np.sqrt(5))
    k = np.arange(directions)
    z = k / directions  # elevations from the horizon up, evenly spread on the hemisphere
    ring = np.sqrt(1 - z**2)
    rays_dir = np.stack([ring * np.cos(golden * k), ring * np.sin(golden * k), z], axis=1)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(vertices, np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(triangles, np.uint32)))
    origins = np.repeat(samples, directions, axis=0) + np.tile(rays_dir, (points, 1)) * 1e-3
    rays = np.concatenate([origins, np.tile(rays_dir, (points, 1))], axis=1).astype(np.float32)
    hit = np.isfinite(scene.cast_rays(o3d.core.Tensor(rays), nthreads=1)["t_hit"].numpy()).reshape(points, directions)
    return samples[~hit.all(axis=1)]
