"""AdaMap-Reuse: latents are skipped only for objects whose fused shape is good and fresh."""

import numpy as np

from adamap.config import MappingConfig
from adamap.mapping import GlobalMap, LocalMap, Observation, apply_reuse, reuse_mask, reuse_saving
from adamap.mapping.synthetic import box_surface_cloud, descriptor_at, frame_stamp_ns
from adamap.schema import MapUpdate

CONFIG = MappingConfig(reuse_min_points=300, reuse_max_age_s=0.5, fuse_points_per_view=512)


def local_map_with_shapes():
    """Object 0 at (0, 0) gets many views (good shape); object 1 at (30, 0) is box-only."""
    rng = np.random.default_rng(0)
    gmap = GlobalMap(CONFIG)
    for frame in range(3):
        stamp_ns = frame_stamp_ns(frame)
        observations = [
            Observation(v, descriptor_at(0.0, 0.0, stamp_ns=stamp_ns),
                        box_surface_cloud(rng, viewpoint_box=np.array([np.cos(v), np.sin(v), 0.5]) * 4), np.zeros(3))
            for v in range(4)
        ]
        observations.append(Observation(9, descriptor_at(30.0, 0.0, stamp_ns=stamp_ns, codec="none"), None, np.zeros(3)))
        gmap.ingest(frame=frame, stamp_ns=stamp_ns, observations=observations)
    local = LocalMap()
    local.apply(MapUpdate.decode(gmap.snapshot(2, frame_stamp_ns(2)).encode()))
    return local


def test_reuse_only_for_good_fresh_shapes():
    local = local_map_with_shapes()
    centers = np.array([[0.1, 0.0, 0.8], [30.0, 0.1, 0.8], [80.0, 0.0, 0.8]])
    now_ns = frame_stamp_ns(3)
    assert reuse_mask(local, centers, now_ns, CONFIG).tolist() == [True, False, False]
    assert local.object(0).shape_quality >= 300 and local.object(1).shape_quality is None
    stale_ns = frame_stamp_ns(2) + int(0.6e9)
    assert reuse_mask(local, centers, stale_ns, CONFIG).tolist() == [False, False, False]


def test_reused_descriptors_carry_no_latent_and_save_bytes():
    descriptors = [descriptor_at(float(i), 0.0) for i in range(4)]
    mask = np.array([True, False, True, False])
    reused = apply_reuse(descriptors, mask)
    assert [d.shape_codec for d in reused] == ["none", "vae-float16", "none", "vae-float16"]
    assert reused[0].shape == b"" and reused[0].rf == 0
    np.testing.assert_array_equal(reused[0].center_m, descriptors[0].center_m)
    saving = reuse_saving(descriptors, mask)
    assert saving["reused"] == 2 and saving["saved_bytes"] >= 2 * 32
    assert saving["bytes_with_reuse"] < saving["bytes_without_reuse"]


def test_a_small_shape_is_reused_unless_the_view_has_many_more_points():
    """Below `reuse_min_points`, the map's shape is reused for a view with fewer than
    `reuse_view_gain` times the raw points of the best view fused into it (`shape_view_points`)."""
    config = MappingConfig(reuse_min_points=100_000, reuse_max_age_s=0.5, fuse_points_per_view=512, reuse_view_gain=2.0)
    rng = np.random.default_rng(1)
    gmap = GlobalMap(config)
    for frame, points in enumerate((120, 300, 200)):
        stamp_ns = frame_stamp_ns(frame)
        gmap.ingest(frame=frame, stamp_ns=stamp_ns, observations=[
            Observation(1, descriptor_at(0.0, 0.0, stamp_ns=stamp_ns, num_points=points),
                        box_surface_cloud(rng, viewpoint_box=np.array([4.0, 0.0, 2.0])), np.zeros(3)),
            Observation(2, descriptor_at(30.0, 0.0, stamp_ns=stamp_ns, codec="none", num_points=900), None, np.zeros(3))])
    local = LocalMap()
    local.apply(MapUpdate.decode(gmap.snapshot(2, frame_stamp_ns(2)).encode()))
    assert local.object(0).shape_view_points == 300  # the best fused view, not the last one
    assert local.object(1).shape_view_points is None  # box-only views fuse nothing
    centers = np.array([[0.1, 0.0, 0.8], [0.1, 0.0, 0.8], [30.0, 0.0, 0.8]])
    now_ns = frame_stamp_ns(3)
    assert reuse_mask(local, centers, now_ns, config, num_points=np.array([599, 600, 10])).tolist() == [True, False, False]
    assert reuse_mask(local, centers, now_ns, config).tolist() == [False, False, False]  # without views: quality only


def test_the_best_view_travels_in_a_delta_when_it_grows():
    config = MappingConfig(fuse_points_per_view=512)
    rng = np.random.default_rng(2)
    gmap, mirror = GlobalMap(config), LocalMap()
    for frame, points in enumerate((150, 140, 400)):
        stamp_ns = frame_stamp_ns(frame)
        gmap.ingest(frame=frame, stamp_ns=stamp_ns, observations=[
            Observation(1, descriptor_at(0.0, 0.0, stamp_ns=stamp_ns, num_points=points),
                        box_surface_cloud(rng, viewpoint_box=np.array([4.0, 0.0, 2.0])), np.zeros(3))])
        update = gmap.snapshot(frame, stamp_ns) if frame == 0 else gmap.delta(frame, stamp_ns)
        mirror.apply(MapUpdate.decode(update.encode()))
        carried = {obj.object_id: obj.shape_view_points for obj in update.objects}
        assert carried.get(0) == {0: 150, 1: None, 2: 400}[frame]
        assert mirror.object(0).shape_view_points == max((150, 140, 400)[: frame + 1])
