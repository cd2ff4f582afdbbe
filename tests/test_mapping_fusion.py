"""Multi-view fusion: two partial views cover more of the surface than either."""

import numpy as np

from adamap.config import MappingConfig
from adamap.mapping import GlobalMap, Observation
from adamap.representation.losses import cd_l1 as chamfer_l1
from adamap.mapping.fusion import ShapeGrids
from adamap.mapping.synthetic import box_surface_cloud, descriptor_at, frame_stamp_ns


def all_faces(rng, points=6000):
    cloud = rng.uniform(-1, 1, (points, 3))
    axis = rng.integers(0, 3, points)
    cloud[np.arange(points), axis] = rng.choice([-1.0, 1.0], points)
    return cloud


def coverage(cloud, surface, tol=0.15):
    """Share of the true surface points with a fused point within `tol` (box units)."""
    from scipy.spatial import cKDTree

    return float(np.mean(cKDTree(cloud).query(surface)[0] <= tol))


def test_two_partial_views_cover_more_than_either():
    rng = np.random.default_rng(0)
    front_left = box_surface_cloud(rng, viewpoint_box=np.array([5.0, 5.0, 3.0]))
    back_right = box_surface_cloud(rng, viewpoint_box=np.array([-5.0, -5.0, 3.0]))
    surface = all_faces(rng)
    config = MappingConfig(fuse_points_per_view=1024)
    covered = {}
    for name, views in {"a": [front_left], "b": [back_right], "both": [front_left, back_right]}.items():
        gmap = GlobalMap(config)
        observations = [Observation(v, descriptor_at(0.0, 0.0), cloud, np.zeros(3)) for v, cloud in enumerate(views)]
        gmap.ingest(frame=0, stamp_ns=frame_stamp_ns(0), observations=observations)
        cloud = gmap.fused_cloud(0)
        covered[name] = coverage(cloud, surface)
        assert np.abs(cloud).max() <= 1.1
    assert covered["both"] > max(covered["a"], covered["b"]) + 0.2
    assert covered["both"] > 0.6


def test_views_over_frames_accumulate_and_respect_the_budget():
    rng = np.random.default_rng(1)
    config = MappingConfig(fused_points=500, fuse_points_per_view=256)
    gmap = GlobalMap(config)
    qualities = []
    for frame in range(6):
        viewpoint = np.array([np.cos(frame), np.sin(frame), 0.5]) * 5
        observation = Observation(1, descriptor_at(0.0, 0.0, stamp_ns=frame_stamp_ns(frame)),
                                  box_surface_cloud(rng, viewpoint_box=viewpoint), np.zeros(3))
        gmap.ingest(frame=frame, stamp_ns=frame_stamp_ns(frame), observations=[observation])
        qualities.append(gmap.map_objects(full_shapes=True)[0].shape_quality)
    assert qualities == sorted(qualities) and qualities[-1] == 500
    assert len(gmap.fused_cloud(0)) == 500


def test_fused_cloud_is_the_mean_of_each_cell():
    grids = ShapeGrids(grid=4, budget_points=100, capacity=2)
    slot = grids.allocate()
    points = np.array([[0.1, 0.1, 0.1], [0.3, 0.3, 0.3], [-0.9, -0.9, -0.9]], np.float32)
    grids.add(np.array([slot]), [points], points_per_view=10)
    cloud = grids.cloud(slot)
    assert grids.quality(slot) == 2
    np.testing.assert_allclose(sorted(cloud.tolist()), [[-0.9] * 3, [0.2] * 3], atol=1e-6)
    assert chamfer_l1(cloud, cloud) == 0.0


def test_the_view_budget_is_per_frame_across_micro_batches():
    rng = np.random.default_rng(2)
    config = MappingConfig(fuse_views_per_object=2)
    gmap = GlobalMap(config)
    fused = []
    for batch in range(3):  # three micro-batches of one frame, two views each, then the next frame
        observations = [Observation(10 * batch + v, descriptor_at(0.0, 0.0), box_surface_cloud(rng, viewpoint_box=np.array([5.0, v, 3.0])),
                                    np.zeros(3)) for v in range(2)]
        fused.append(gmap.ingest(frame=0, stamp_ns=frame_stamp_ns(0), observations=observations).clouds_fused)
    observations = [Observation(v, descriptor_at(0.0, 0.0, stamp_ns=frame_stamp_ns(1)), box_surface_cloud(rng, viewpoint_box=np.array([5.0, v, 3.0])),
                                np.zeros(3)) for v in range(2)]
    fused.append(gmap.ingest(frame=1, stamp_ns=frame_stamp_ns(1), observations=observations).clouds_fused)
    assert fused == [2, 0, 0, 2]



def test_prefault_keeps_the_slots_in_use_and_leaves_the_free_ones_empty():
    """`prefault` (the edge's warm-up writes the free slots once, so that the first frame does not
    page-fault them in) changes no slot in use, and a slot allocated after it starts empty."""
    grids = ShapeGrids(grid=20, budget_points=2048, capacity=4)
    used = grids.allocate()
    cloud = np.random.default_rng(0).uniform(-1, 1, (500, 3)).astype(np.float32)
    grids.add(np.array([used]), [cloud], points_per_view=500)
    before = grids.cloud(used)
    grids.prefault()
    np.testing.assert_array_equal(grids.cloud(used), before)
    fresh = [grids.allocate() for _ in range(5)]  # (the fifth grows the pool)
    assert all(grids.occupied(slot) == 0 and not grids.sums[:, slot].any() for slot in fresh)
