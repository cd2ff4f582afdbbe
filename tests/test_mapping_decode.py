"""The edge decodes only the views it fuses, and only the points it fuses, batched per RF."""

import numpy as np
import pytest
import torch

from adamap.config import MappingConfig
from adamap.mapping.fusion import choose_views
from adamap.mapping.global_map import GlobalMap
from adamap.mapping.synthetic import box_surface_cloud, descriptor_at, frame_stamp_ns, observation_at
from adamap.representation.codec import encode_latent
from adamap.representation.model import ModelShape, TunnelVAE
from adamap.representation.runtime import Representation
from adamap.shapes import ShapeDecoder


@pytest.fixture(scope="module")
def representation():
    torch.manual_seed(0)
    return Representation(TunnelVAE(ModelShape(conv=(16, 32), decoder=(64,))).eval())


def descriptors_with_latents(representation, rfs, precisions):
    rng = np.random.default_rng(0)
    clouds = np.stack([box_surface_cloud(rng, viewpoint_box=None) for _ in rfs])
    latents = representation.encode(clouds, list(rfs))
    out = []
    for i, (mu, rf, precision) in enumerate(zip(latents, rfs, precisions)):
        d = descriptor_at(float(i), 0.0, track_id=i)
        d.rf, d.shape_codec, d.shape = rf, f"vae-{precision}", encode_latent(mu, precision=precision)
        out.append(d)
    return out


def test_strided_decode_equals_the_rows_of_the_full_decode(representation):
    rfs, precisions = (4, 64, 16, 4, 32, 8), ("float16", "int8", "float16", "int8", "float16", "float16")
    descriptors = descriptors_with_latents(representation, rfs, precisions)
    decoder = ShapeDecoder(representation)
    full = decoder.decode(descriptors)
    for offset in (0, 5, 17):
        part = decoder.decode(descriptors, points=64, offset=offset)
        for whole, some in zip(full, part):
            assert whole.shape == (1024, 3) and some.shape == (64, 3)
            np.testing.assert_allclose(some, whole[offset % 16 :: 16], rtol=1e-4, atol=1e-5)


def test_a_bad_latent_is_refused_alone(representation):
    descriptors = descriptors_with_latents(representation, (16, 16), ("float16", "float16"))
    descriptors[0].shape = descriptors[0].shape[:-2]
    refused = []
    clouds = ShapeDecoder(representation, refuse=lambda key, reason: refused.append(reason)).decode(descriptors)
    assert clouds[0] is None and clouds[1].shape == (1024, 3) and len(refused) == 1


def test_views_per_object_are_capped_lowest_rf_first():
    rows = np.array([0, 0, 0, 0, 1, 1, 2])
    rf = np.array([64, 4, 16, 4, 8, 8, 32])
    chosen = choose_views(rows, rf, np.arange(7), frame=3, per_object=2)
    assert np.bincount(rows[chosen]).tolist() == [2, 2, 1]
    assert set(chosen[rows[chosen] == 0]) == {1, 3}


def test_map_decodes_only_the_views_it_fuses():
    config = MappingConfig(fuse_views_per_object=2)
    gmap = GlobalMap(config)
    rng = np.random.default_rng(2)
    observations = [observation_at(v, 0.0, 0.0) for v in range(5)] + [observation_at(9, 30.0, 0.0)]
    asked = []

    def decode_shapes(indices, points_per_view, offset):
        asked.extend(indices.tolist())
        return [box_surface_cloud(rng, viewpoint_box=None, points=points_per_view) for _ in indices]

    stats = gmap.ingest(frame=0, stamp_ns=frame_stamp_ns(0), observations=observations, decode_shapes=decode_shapes)
    assert len(asked) == 3 and 5 in asked and stats.clouds_fused == 3
    assert len(gmap) == 2 and all(gmap.grids.quality(int(slot)) > 0 for slot in gmap.table.slot)
    assert stats.decode_ms >= 0 and stats.match_ms > 0
