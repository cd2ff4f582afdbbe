"""AdaMap-Reuse: latents are skipped only for objects whose fused shape is good and fresh."""

import numpy as np

from adamap.config import MappingConfig
from adamap.mapping import GlobalMap, LocalMap, Observation, apply_reuse, reuse_mask, reuse_saving
from adamap.mapping.reuse import view_novelty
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


def test_view_novelty_is_the_share_of_a_view_away_from_the_shape():
    rng = np.random.default_rng(3)
    half = np.array([2.25, 0.9, 0.75])
    front = box_surface_cloud(rng, viewpoint_box=np.array([4.0, 0.0, 0.0])) * half
    again = box_surface_cloud(rng, viewpoint_box=np.array([4.0, 0.0, 0.0])) * half
    back = box_surface_cloud(rng, viewpoint_box=np.array([-4.0, 0.0, 0.0])) * half
    assert view_novelty(again, front, distance_m=0.5) == 0.0
    assert view_novelty(back, front, distance_m=0.5) == 1.0  # the far face is 4.5 m away
    both = np.concatenate([again, back])
    assert view_novelty(both, front, distance_m=0.5) == 0.5
    assert view_novelty(np.zeros((0, 3)), front, distance_m=0.5) == 0.0  # nothing seen adds nothing
    assert view_novelty(front, np.zeros((0, 3)), distance_m=0.5) == 1.0
