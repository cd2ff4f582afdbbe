"""The town's LiDAR: hits inside their boxes, real occlusion, the paper's T_l2g, determinism."""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from adamap.config import LidarConfig, TownConfig
from adamap.geometry import invert, transform_points, world_from_lidar
from adamap.world.lidar import ray_pattern
from adamap.world.scenery import KINDS
from adamap.world.town import TownSource

SMALL_TOWN = dict(seed=2, size_m=240.0, num_vehicles=40, num_cavs=40, num_parked=6, num_frames=30)
SMALL_LIDAR = dict(channels=32, azimuth_steps=900, range_noise_m=0.02)


@pytest.fixture(scope="module")
def town():
    return TownSource(TownConfig(**SMALL_TOWN), LidarConfig(**SMALL_LIDAR))


@pytest.fixture(scope="module")
def sloped_town():
    return TownSource(TownConfig(**{**SMALL_TOWN, "slope_max": 0.05, "seed": 7}),
                      LidarConfig(**{**SMALL_LIDAR, "range_noise_m": 0.0}))


def _in_box_frame(points_in_world, truth, k):
    d = points_in_world - truth.centers[k]
    c, s = np.cos(truth.yaws[k]), np.sin(truth.yaws[k])
    return np.stack([d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c, d[:, 2]], axis=1)


def test_default_lidar_pattern():
    pattern = ray_pattern(LidarConfig())
    assert len(pattern.directions) == 64 * 3750 >= 230_000
    elevation = np.degrees(np.arcsin(pattern.directions[:, 2]))
    assert elevation.max() == pytest.approx(2.0, abs=1e-4)
    assert elevation.min() == pytest.approx(-24.8, abs=1e-4)
    assert np.allclose(np.linalg.norm(pattern.directions, axis=1), 1.0, atol=1e-6)


def test_every_box_hit_lies_inside_its_box(town):
    tolerance = 4 * town.lidar.range_noise_m + 1e-3
    checked = 0
    for vehicle_id in town.cav_ids[:6]:
        frame = town.frame(vehicle_id, 5)
        world = transform_points(frame.world_from_lidar, frame.points_in_lidar[:, :3])
        assert frame.points_in_lidar.dtype == np.float32 and frame.points_in_lidar.shape[1] == 4
        for k, other in enumerate(frame.truth.vehicle_ids):
            rows = frame.points_of(other)
            if len(rows) == 0:
                continue
            local = _in_box_frame(world[rows], frame.truth, k)
            excess = np.abs(local) - frame.truth.sizes[k] / 2
            assert excess.max() <= tolerance, f"CAV {vehicle_id}: hits of {other} outside its box by {excess.max():.3f} m"
            checked += 1
        assert vehicle_id not in set(frame.hit_vehicle.tolist()), "the CAV sees its own body"
    assert checked >= 10


def _blocked(origin, targets, lows, highs) -> np.ndarray:
    """(T,) True where the segment origin -> target passes through any of the boxes."""
    d = targets - origin
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lows[None] - origin) / d[:, None]
        t2 = (highs[None] - origin) / d[:, None]
    near = np.nanmax(np.minimum(t1, t2), axis=2)
    far = np.nanmin(np.maximum(t1, t2), axis=2)
    return ((far >= np.maximum(near, 0)) & (near <= 1)).any(axis=1)


def test_a_vehicle_hidden_behind_a_building_gets_no_hits(town):
    solid = np.isin(town.scenery.kinds, [KINDS.index("building"), KINDS.index("wall")])
    lows, highs = town.scenery.lows[solid], town.scenery.highs[solid]
    hidden = visible_near = visible_hit = 0
    for index in (0, 15):
        for vehicle_id in town.cav_ids[:12]:
            frame = town.frame(vehicle_id, index)
            origin = frame.world_from_lidar[:3, 3]
            truth = frame.truth
            for k, other in enumerate(truth.vehicle_ids):
                distance = np.linalg.norm(truth.centers[k, :2] - origin[:2])
                if other == vehicle_id or distance > town.lidar.range_m - 5:
                    continue
                grid = np.stack(np.meshgrid([-0.45, 0, 0.45], [-0.45, 0, 0.45], [-0.45, 0, 0.45], indexing="ij"), -1).reshape(-1, 3)
                c, s = np.cos(truth.yaws[k]), np.sin(truth.yaws[k])
                local = grid * truth.sizes[k]
                samples = truth.centers[k] + np.stack([local[:, 0] * c - local[:, 1] * s, local[:, 0] * s + local[:, 1] * c, local[:, 2]], 1)
                blocked = _blocked(origin, samples, lows, highs)
                hits = len(frame.points_of(other))
                if blocked.all():
                    hidden += 1
                    assert hits == 0, f"vehicle {other} is behind a building yet got {hits} points from CAV {vehicle_id}"
                elif not blocked.any() and distance < 20:
                    visible_near += 1
                    visible_hit += hits > 0
    assert hidden >= 3, "the test found too few hidden vehicles to mean anything"
    assert visible_near >= 5 and visible_hit / visible_near > 0.8


def test_t_l2g_is_the_paper_matrix_at_the_sensor(sloped_town):
    poses = sloped_town.poses(3)
    vehicle_id = sloped_town.cav_ids[4]
    k = sloped_town.vehicle_ids.index(vehicle_id)
    spec = sloped_town.specs[k]
    frame = sloped_town.frame(vehicle_id, 3)
    up = poses.rotations[k, :, 2]
    origin = poses.bases[k] + up * (spec.height_m + sloped_town.lidar.mount_above_roof_m)
    expected = world_from_lidar(*origin, roll=poses.rolls[k], pitch=poses.pitches[k], yaw=poses.yaws[k])
    assert np.allclose(frame.world_from_lidar, expected)
    assert abs(poses.pitches[k]) + abs(poses.rolls[k]) > 1e-3, "the sloped town should tilt the sensor"
    assert np.allclose(invert(frame.world_from_lidar) @ frame.world_from_lidar, np.eye(4))


def test_t_l2g_maps_points_onto_the_world(sloped_town):
    """Ground points land on the (sloped) ground and a target's points on the target, in the world."""
    background = sloped_town.background()
    for vehicle_id in sloped_town.cav_ids[:4]:
        frame = sloped_town.frame(vehicle_id, 8)
        world = transform_points(frame.world_from_lidar, frame.points_in_lidar[:, :3])
        static = frame.hit_vehicle < 0
        gap = world[static, 2] - background.ground_height(world[static, :2])
        on_ground = np.abs(gap) < 0.1
        assert on_ground.mean() > 0.3
        assert np.median(np.abs(gap[on_ground])) < 0.03
        ids, counts = np.unique(frame.hit_vehicle[frame.hit_vehicle >= 0], return_counts=True)
        if len(ids) == 0:
            continue
        target = int(ids[np.argmax(counts)])
        k = frame.truth.index_of(target)
        local = _in_box_frame(world[frame.points_of(target)], frame.truth, k)
        assert (np.abs(local) <= frame.truth.sizes[k] / 2 + 0.15).all()


def test_fast_cast_equals_casting_every_ray(town):
    """The level LiDAR's two scenes (static once, vehicles per frame) and its obstacle map give
    the hits of every ray cast against one scene of everything. Tyres and body sides share a
    plane, so on the rare ray that meets both at once either may give the intensity."""
    for vehicle_id in town.cav_ids[:4]:
        fast = town.cast(vehicle_id, 10, rng=np.random.default_rng(1))
        town.fast_cast = False
        try:
            full = town.cast(vehicle_id, 10, rng=np.random.default_rng(1))
        finally:
            town.fast_cast = True
        assert fast.rays_cast < full.rays_cast == len(town.pattern.directions)
        assert np.array_equal(fast.ray_index, full.ray_index)
        assert np.array_equal(fast.hit_vehicle, full.hit_vehicle)
        assert np.allclose(fast.points_in_lidar[:, :3], full.points_in_lidar[:, :3], atol=2e-3)
        other = ~np.isclose(fast.points_in_lidar[:, 3], full.points_in_lidar[:, 3], atol=2e-3)
        assert other.sum() <= 1e-3 * len(other) and (fast.hit_vehicle[other] >= 0).all()


def test_level_plan_casts_every_ray_that_meets_an_object(town):
    """Every ray that meets a vehicle or a static object (not the ground) in the single scene of
    everything is cast by the level LiDAR's plan against the scene that holds that object, or
    (a tall building) solved by the plan; and the plan casts few of the rays."""
    from adamap.world.lidar import plan_level

    index = 7
    full_scene = town.scene(index)
    split = town.split_scene(index)
    owners = full_scene.owner_of_triangle
    for vehicle_id in town.cav_ids[:5]:
        transform = town.world_from_lidar(vehicle_id, index)
        rotation, origin = transform[:3, :3], transform[:3, 3]
        plan = plan_level(origin, float(np.arctan2(rotation[1, 0], rotation[0, 0])), town.pattern,
                          town.obstacles(index), own_vehicle_id=vehicle_id, ground=town.layout.ground,
                          own_rays=town.own_rays(vehicle_id), range_m=town.lidar.range_m)
        town.fast_cast = False
        try:
            full = town.cast(vehicle_id, index, rng=np.random.default_rng(0))
        finally:
            town.fast_cast = True
        rays = full.ray_index
        triangle, distance = _triangles_hit(full_scene, town, vehicle_id, index, rays)
        on_vehicle = owners[triangle] >= 0
        on_object = ~on_vehicle & (triangle >= split.static.first_triangle)
        assert on_vehicle.sum() > 100 and on_object.sum() > 100
        assert plan.vehicle_rays[rays[on_vehicle]].all()
        # an object's ray is cast, or meets a tall building the plan solved exactly
        solved = (plan.triangle[rays] >= split.static.first_triangle) & np.isclose(plan.t_hit[rays], distance, atol=1e-3)
        assert (plan.static_rays[rays] | solved)[on_object].all()
        assert (plan.static_rays[rays] & on_object).sum() > 100 and (solved & on_object).sum() > 100
        assert plan.vehicle_rays.sum() + plan.static_rays.sum() < len(plan.vehicle_rays) / 2


def test_own_body_hits_are_those_of_the_posed_scene(town):
    """The own body's hits, cast once per CAV in its body frame, are the rays that meet the own
    body in the scene of every frame, at the same distance."""
    hits = 0
    for index in (3, 20):
        full_scene = town.scene(index)
        for vehicle_id in town.cav_ids[:8]:
            own = town.own_hits(vehicle_id)
            rays = np.flatnonzero(town.own_rays(vehicle_id))
            triangle, distance = _triangles_hit(full_scene, town, vehicle_id, index, rays)
            found = np.isfinite(distance)
            on_body = np.zeros(len(rays), bool)
            on_body[found] = full_scene.owner_of_triangle[triangle[found]] == vehicle_id
            assert np.array_equal(own.rows, rays[on_body])
            assert np.allclose(own.t_m, distance[on_body], atol=1e-4)
            hits += len(own.rows)
    assert hits > 1000


def _triangles_hit(full_scene, town, vehicle_id, index, rays):
    """The triangle of the single scene that each of the pattern's `rays` hits first, and its distance."""
    import open3d as o3d

    from adamap.world.lidar import _world_rays

    transform = town.world_from_lidar(vehicle_id, index)
    world = _world_rays(town.pattern.directions[rays], transform[:3, :3], transform[:3, 3])
    result = full_scene.scene.cast_rays(o3d.core.Tensor(world), nthreads=1)
    primitive = result["primitive_ids"].numpy().astype(np.int64)
    on_vehicle = result["geometry_ids"].numpy() == full_scene.vehicle_geometry
    return primitive + on_vehicle * full_scene.num_static_triangles, result["t_hit"].numpy()


def test_fast_cast_on_sloped_ground_matches_the_ground_mesh(sloped_town):
    """On slopes the ground is solved on the smooth surface, the mesh is an 8 m grid of it: the
    same rays return, up to a few grazing ones at the edge of the range."""
    for vehicle_id in sloped_town.cav_ids[:3]:
        fast = sloped_town.cast(vehicle_id, 10, rng=np.random.default_rng(1))
        sloped_town.fast_cast = False
        try:
            full = sloped_town.cast(vehicle_id, 10, rng=np.random.default_rng(1))
        finally:
            sloped_town.fast_cast = True
        common, a, b = np.intersect1d(fast.ray_index, full.ray_index, return_indices=True)
        assert len(common) >= 0.999 * max(len(fast.ray_index), len(full.ray_index))
        assert np.array_equal(fast.hit_vehicle[a], full.hit_vehicle[b])
        gap = np.linalg.norm(fast.points_in_lidar[a, :3] - full.points_in_lidar[b, :3], axis=1)
        assert np.median(gap) < 5e-3 and np.percentile(gap, 99) < 0.03 and gap.max() < 0.1


def test_dropout_and_noise():
    config = TownConfig(**SMALL_TOWN)
    clean = TownSource(config, LidarConfig(channels=16, azimuth_steps=600))
    noisy = TownSource(config, LidarConfig(channels=16, azimuth_steps=600, dropout=0.25, range_noise_m=0.05))
    a, b = clean.frame(0, 2), noisy.frame(0, 2)
    assert 0.7 < len(b.points_in_lidar) / len(a.points_in_lidar) < 0.8
    assert np.array_equal(a.truth.centers, b.truth.centers)


def test_truth_and_interface(town):
    truth = town.truth(0)
    assert len(truth) == 46 and set(truth.type_codes.tolist()) <= set(range(5))
    assert truth.sizes[:, 0].std() > 0.1, "dimensions should vary per vehicle"
    frame = town.frame(town.cav_ids[0], 4)
    assert frame.stamp_ns == 400_000_000 and frame.frame == 4
    assert town.rate_hz == 10.0 and town.num_frames == 30
    with pytest.raises(KeyError):
        town.frame(45, 0)  # a parked vehicle is never a CAV
    with pytest.raises(IndexError):
        town.frame(0, 30)


def test_scenery_is_the_same_under_any_string_hash_seed():
    """Python salts string hashes per process: nothing of the town may depend on a set's order."""
    script = (
        "import hashlib\n"
        "from adamap.config import TownConfig\n"
        "from adamap.world.layout import build_layout\n"
        "from adamap.world.scenery import build_scenery\n"
        f"config = TownConfig(**{SMALL_TOWN!r})\n"
        "layout = build_layout(config)\n"
        "assert layout.parks, 'the town should have parks for this test to mean anything'\n"
        "boxes = build_scenery(layout, seed=config.seed)\n"
        "print(hashlib.sha256(boxes.lows.tobytes() + boxes.highs.tobytes() + boxes.kinds.tobytes()).hexdigest())\n"
    )
    root = Path(__file__).resolve().parents[1]
    digests = {
        subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True, cwd=root,
                       env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin", "PYTHONHASHSEED": seed}).stdout
        for seed in ("1", "2", "3", "4")
    }
    assert len(digests) == 1


def _digest(frame) -> str:
    h = hashlib.sha256()
    for array in (frame.points_in_lidar, frame.hit_vehicle, frame.world_from_lidar, frame.truth.centers,
                  frame.truth.yaws, frame.truth.velocities):
        h.update(np.ascontiguousarray(array).tobytes())
    return h.hexdigest()


def test_two_processes_produce_identical_frames(town):
    script = (
        "import hashlib, numpy as np\n"
        "from adamap.config import LidarConfig, TownConfig\n"
        "from adamap.world.town import TownSource\n"
        f"source = TownSource(TownConfig(**{SMALL_TOWN!r}), LidarConfig(**{SMALL_LIDAR!r}))\n"
        "for v, k in ((3, 12), (17, 29)):\n"
        "    f = source.frame(v, k)\n"
        "    h = hashlib.sha256()\n"
        "    for a in (f.points_in_lidar, f.hit_vehicle, f.world_from_lidar, f.truth.centers, f.truth.yaws, f.truth.velocities):\n"
        "        h.update(np.ascontiguousarray(a).tobytes())\n"
        "    print(h.hexdigest())\n"
    )
    root = Path(__file__).resolve().parents[1]
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True,
                            cwd=root, env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"})
    assert result.stdout.split() == [_digest(town.frame(3, 12)), _digest(town.frame(17, 29))]


def test_a_vehicles_true_surface_is_its_outside(town):
    """`surface_box_frame`: the outer surface in the box frame, where the LiDAR's hits of it lie."""
    from scipy.spatial import cKDTree

    from adamap.mapping.quality import box_to_world
    from adamap.world.meshes import box, merge, visible_surface

    body = merge([box(-2, 2, -1, 1, 0, 1, reflectivity=0.5), box(-1, 1, -0.8, 0.8, 0.9, 1.5, reflectivity=0.5)])
    outside = visible_surface(body, points=4000, rng=np.random.default_rng(0))
    assert 1500 < len(outside) < 4000
    assert not np.any(np.abs(outside[:, 2]) < 1e-6)  # no underside
    covered = (np.abs(outside[:, 0]) < 0.99) & (np.abs(outside[:, 1]) < 0.79) & (np.abs(outside[:, 2] - 1.0) < 1e-6)
    inside = (np.abs(outside[:, 0]) < 0.999) & (np.abs(outside[:, 1]) < 0.799) & (outside[:, 2] > 0.901) & (outside[:, 2] < 1.499)
    assert not covered.any() and not inside.any()  # the body's top under the cabin, the cabin's bottom
    checked = 0
    frame = town.frame(town.cav_ids[0], 5)
    world = transform_points(frame.world_from_lidar, frame.points_in_lidar[:, :3])
    for k, other in enumerate(frame.truth.vehicle_ids):
        rows = frame.points_of(other)
        if len(rows) < 50:
            continue
        unit = town.surface_box_frame(int(other))
        assert np.abs(unit).max() <= 1.0 + 1e-9 and len(unit) > 2000
        surface = box_to_world(unit, center_m=frame.truth.centers[k], yaw_rad=float(frame.truth.yaws[k]), size_m=frame.truth.sizes[k])
        assert cKDTree(surface).query(world[rows])[0].mean() < 0.1
        checked += 1
    assert checked >= 2
