"""The VAE with early-exit tunnels: shapes, chaining, freezing, batched runtime, weights files."""

import json

import numpy as np
import pytest
import torch

from adamap.representation.model import ModelShape, TunnelVAE, grow_decoder, grows_decoder, set_stage
from adamap.representation.runtime import POINT_BUCKET, Representation, load_model, native_bfloat16, resolve_dtype, row_bucket, save_weights
from adamap.representation.train import TrainSettings, step_loss
from adamap.config import RepresentationConfig
from adamap.representation.codec import encode_latent
from adamap.representation.frames import resample, to_box_frame
from adamap.shapes import ShapeEncoder, ShapeRequest

TINY = ModelShape(num_points=64, conv=(8, 16), decoder=(32,))


def test_full_size_tunnels_have_the_papers_latent_sizes():
    model = TunnelVAE()
    assert model.shape.latent_dims == (256, 128, 64, 32, 16)
    clouds = torch.rand(3, 1024, 3)
    model.eval()
    for rf, dim in zip((4, 8, 16, 32, 64), (256, 128, 64, 32, 16)):
        mu, logvar = model.encode(clouds, rf=rf)
        assert mu.shape == logvar.shape == (3, dim)
        assert model.decode(mu, rf=rf).shape == (3, 1024, 3)
    assert [t.mean.out_features for t in model.tails] == [256, 128, 64, 32, 16]
    assert [h[-1].out_features for h in model.heads] == [256, 256, 128, 64, 32]


def test_rf8_chains_tail256_then_tail128_and_head128_then_head256():
    torch.manual_seed(0)
    model = TunnelVAE(TINY).eval()
    clouds = torch.rand(2, 64, 3)
    features = model.encoder(clouds)
    mu0, _ = model.tails[0](features)
    mu1, _ = model.tails[1](mu0)
    assert torch.allclose(model.encode(clouds, rf=8)[0], mu1)
    expected = model.decoder(model.heads[0](model.heads[1](mu1)))
    assert torch.allclose(model.decode(mu1, rf=8), expected)


def test_tunnel_hidden_layers_are_at_least_the_set_width():
    model = TunnelVAE(ModelShape(num_points=64, conv=(8, 16), decoder=(32,), tunnel_hidden=24))
    assert [t.hidden[0].out_features for t in model.tails] == [24, 24, 24, 24, 24]
    assert [h[0].out_features for h in model.heads] == [24, 24, 24, 24, 24]
    narrow = TunnelVAE(ModelShape(num_points=64, conv=(8, 16), decoder=(32,), tunnel_hidden=0))
    assert [t.hidden[0].out_features for t in narrow.tails] == [16, 16, 8, 4, 2]
    assert [h[0].out_features for h in narrow.heads] == [16, 16, 8, 4, 2]


def test_decoder_points_stay_within_the_bounded_box():
    model = TunnelVAE(TINY).eval()
    with torch.no_grad():
        points = model.decode(torch.randn(5, 16) * 100, rf=4)
    assert points.shape == (5, 64, 3)
    assert 0 < points.abs().max() <= TINY.bound
    linear = TunnelVAE(ModelShape(num_points=64, conv=(8, 16), decoder=(32,), bound=0.0)).eval()
    with torch.no_grad():
        assert linear.decode(torch.randn(5, 16) * 100, rf=4).abs().max() > TINY.bound


@pytest.mark.parametrize("decoder", [(48,), (32, 40), (40, 48, 36)])
def test_a_grown_decoder_computes_what_it_grew_from_and_its_new_units_train(decoder):
    torch.manual_seed(0)
    small = TunnelVAE(TINY).eval()
    grown = grow_decoder(small, ModelShape(num_points=64, conv=(8, 16), decoder=decoder)).eval()
    assert grown.shape.decoder == decoder
    assert [m.out_features for m in grown.decoder.layers if isinstance(m, torch.nn.Linear)][:-1] == list(decoder)
    clouds = torch.rand(4, 64, 3) * 2 - 1
    for rf in TINY.rfs:
        torch.testing.assert_close(grown(clouds, rf=rf, sample=False)[0], small(clouds, rf=rf, sample=False)[0])
    grown(clouds, rf=4, sample=False)[0].sum().backward()
    *hidden, output = [m for m in grown.decoder.layers if isinstance(m, torch.nn.Linear)]
    assert torch.equal(output.weight[:, 32:], torch.zeros_like(output.weight[:, 32:]))
    assert output.weight.grad[:, 32:].abs().sum() > 0  # the new units' weights, zero at first, move
    assert hidden[-1].weight[32:].abs().sum(dim=1).min() > 0  # and the new units see the layer before


def test_only_a_wider_or_deeper_decoder_grows():
    assert grows_decoder(TINY, ModelShape(num_points=64, conv=(8, 16), decoder=(32, 32)))
    for other in (ModelShape(num_points=64, conv=(8, 16), decoder=(24,)),  # narrower
                  ModelShape(num_points=64, conv=(8, 16), decoder=(48, 16)),  # an added layer narrower than the last
                  ModelShape(num_points=64, conv=(8, 24), decoder=(48,)),  # another encoder
                  ModelShape(num_points=64, conv=(8, 16), decoder=(48,), tunnel_hidden=8)):
        assert not grows_decoder(TINY, other)
        with pytest.raises(ValueError, match="does not grow"):
            grow_decoder(TunnelVAE(TINY), other)
    assert not grows_decoder(ModelShape(num_points=64, conv=(8, 16), decoder=()), TINY)


def test_weights_written_before_the_bound_load_with_a_linear_output(tmp_path):
    path = _without_shape_field(save_weights(TunnelVAE(TINY), tmp_path / "vae.npz"), "bound")
    assert load_model(path).shape.bound == 0.0


def test_weights_written_before_the_tunnel_width_load_with_the_narrow_tunnels(tmp_path):
    narrow = ModelShape(num_points=64, conv=(8, 16), decoder=(32,), tunnel_hidden=0)
    path = _without_shape_field(save_weights(TunnelVAE(narrow), tmp_path / "vae.npz"), "tunnel_hidden")
    assert load_model(path).shape.tunnel_hidden == 0


def _without_shape_field(path, name: str):
    """The weights file `path` rewritten as a version without the shape field `name` wrote it."""
    with np.load(path) as data:
        arrays = dict(data)
    raw = json.loads(str(arrays["__shape__"]))
    del raw[name]
    arrays["__shape__"] = np.array(json.dumps(raw))
    np.savez(path, **arrays)
    return path


def test_unknown_rf_is_refused():
    with pytest.raises(ValueError):
        TunnelVAE(TINY).tunnel_of(12)


def _train_steps(model, tunnel, steps, rng):
    params = set_stage(model, tunnel)
    optimizer = torch.optim.Adam(params, lr=1e-2)
    for _ in range(steps):
        clouds = torch.rand(4, 64, 3) * 2 - 1
        half = torch.ones(4, 1, 3)
        loss = step_loss(model, clouds, half, rf=model.shape.rfs[tunnel], config=RepresentationConfig(), emd_points=16, rng=rng)["loss"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()


def test_training_a_later_tunnel_leaves_earlier_stages_and_batch_norm_unchanged():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    model = TunnelVAE(TINY)
    _train_steps(model, 0, 3, rng)
    before = {name: value.clone() for name, value in model.state_dict().items()}
    _train_steps(model, 1, 3, rng)
    after = model.state_dict()
    trained = {name for name in after if name.startswith(("tails.1.", "heads.1."))}
    assert trained
    for name in after:
        changed = not torch.equal(before[name], after[name])
        assert changed == (name in trained and not name.endswith("num_batches_tracked")), name
    assert not model.encoder.training
    assert all(not norm.training for norm in model.encoder.norms)


def test_stage_zero_trains_encoder_decoder_and_outermost_tunnel_only():
    model = TunnelVAE(TINY)
    params = {id(p) for p in set_stage(model, 0)}
    for name, parameter in model.named_parameters():
        expected = name.startswith(("encoder.", "decoder.", "tails.0.", "heads.0."))
        assert (id(parameter) in params) == expected == parameter.requires_grad, name


def test_batched_mixed_rf_encode_decode_equals_one_rf_at_a_time():
    torch.manual_seed(1)
    model = TunnelVAE(TINY)
    _train_steps(model, 0, 2, np.random.default_rng(0))
    rep = Representation(model)
    clouds = np.random.default_rng(0).uniform(-1, 1, (7, 64, 3)).astype(np.float32)
    rfs = [64, 4, 16, 4, 8, 32, 64]
    latents = rep.encode(clouds, rfs)
    assert [len(z) for z in latents] == [64 // rf for rf in rfs]
    recon = rep.decode(latents, rfs)
    assert recon.shape == (7, 64, 3)
    model.eval()
    with torch.no_grad():
        for i, rf in enumerate(rfs):
            mu, _ = model.encode(torch.from_numpy(clouds[i : i + 1]), rf=rf)
            np.testing.assert_allclose(latents[i], mu[0].numpy(), atol=1e-4)
            np.testing.assert_allclose(recon[i], model.decode(mu, rf=rf)[0].numpy(), atol=1e-4)


def _trained_model(seed: int) -> TunnelVAE:
    """A TINY model after two base-stage steps."""
    torch.manual_seed(seed)
    model = TunnelVAE(TINY)
    _train_steps(model, 0, 2, np.random.default_rng(0))
    return model


def _trained_runtime(seed: int) -> Representation:
    """A TINY model after two base-stage steps, as the runtime serves it."""
    return Representation(_trained_model(seed))


def test_bfloat16_decoding_stays_near_float32_and_strides_like_it():
    model = _trained_model(7)
    rep32, rep16 = Representation(model), Representation(model, decode_dtype="bfloat16")
    assert (rep32.decode_dtype, rep16.decode_dtype) == ("float32", "bfloat16")
    clouds = np.random.default_rng(8).uniform(-1, 1, (6, 64, 3)).astype(np.float32)
    rfs = [4, 64, 8, 16, 32, 4]
    latents = rep32.encode(clouds, rfs)
    np.testing.assert_array_equal(np.concatenate(rep16.encode(clouds, rfs)), np.concatenate(latents))  # encoding stays float32
    full32, full16 = rep32.decode(latents, rfs), rep16.decode(latents, rfs)
    assert full16.dtype == np.float32 and full16.shape == full32.shape == (6, 64, 3)
    error = np.abs(full16 - full32)
    assert 0 < error.max() < 0.05 and error.mean() < 0.01  # bfloat16 ran, with its 8-bit mantissa
    for rep, full, tolerance in ((rep32, full32, 1e-5), (rep16, full16, 1e-2)):
        for offset in (0, 3):
            rows = rep.strided_rows(16, offset)
            assert rows.tolist() == list(range(offset % 4, 64, 4))
            np.testing.assert_allclose(rep.decode_points(latents, rfs, points=16, offset=offset), full[:, rows], atol=tolerance)


def test_bfloat16_batches_are_padded_to_few_sizes_without_changing_a_row():
    sizes = [row_bucket(rows) for rows in range(1, 2049)]
    assert all(size >= rows and size % 32 == 0 for rows, size in enumerate(sizes, 1))
    assert all(size - rows < (32 if rows <= 512 else 128) for rows, size in enumerate(sizes, 1))
    assert len(set(sizes[:1024])) == 20
    model = _trained_model(9)
    rep = Representation(model, decode_dtype="bfloat16")
    rep.warm_up_decoding(rows=range(1, 65), points=(16,))
    clouds = np.random.default_rng(10).uniform(-1, 1, (40, 64, 3)).astype(np.float32)
    rfs = [4, 8, 16, 32, 64] * 8
    latents = rep.encode(clouds, rfs)
    alone = np.concatenate([rep.decode(latents[i : i + 1], rfs[i : i + 1]) for i in range(5)])
    np.testing.assert_allclose(rep.decode(latents, rfs)[:5], alone, atol=1e-6)  # one row or forty (padded to 32 and 64)


def test_bfloat16_encoding_stays_near_float32_and_pads_without_changing_a_latent():
    model = _trained_model(11)
    rep32, rep16 = Representation(model), Representation(model, encode_dtype="bfloat16")
    assert (rep16.encode_dtype, rep16.decode_dtype) == ("bfloat16", "float32")
    rep16.warm_up_encoding()
    rng = np.random.default_rng(12)
    objects = [rng.uniform(-1, 1, (count, 3)).astype(np.float32) for count in (64, 7, 30, 64, 1)]  # 166 points: padded to 512
    rfs = [4, 8, 16, 32, 64]
    assert sum(map(len, objects)) % POINT_BUCKET
    latents32, latents16 = rep32.encode_points(objects, rfs), rep16.encode_points(objects, rfs)
    for z32, z16 in zip(latents32, latents16):
        assert z16.dtype == np.float32 and z16.shape == z32.shape
        assert 0 < np.abs(z16 - z32).max() < 0.05 * (np.abs(z32).max() + 1e-3)  # bfloat16 ran, with its 8-bit mantissa
    alone = [rep16.encode_points(objects[i : i + 1], rfs[i : i + 1])[0] for i in range(len(objects))]
    for together, single in zip(latents16, alone):
        np.testing.assert_allclose(together, single, atol=1e-6)  # the zero points added pool into no cloud


def test_dtype_names():
    assert resolve_dtype("auto") == (torch.bfloat16 if native_bfloat16() else torch.float32)
    assert resolve_dtype("float32") == torch.float32 and resolve_dtype("bfloat16") == torch.bfloat16
    with pytest.raises(ValueError, match="auto, float32, bfloat16"):
        Representation(TunnelVAE(TINY), decode_dtype="float16")
    with pytest.raises(ValueError, match="auto, float32, bfloat16"):
        Representation(TunnelVAE(TINY), encode_dtype="int8")




def test_encoding_an_objects_own_points_gives_the_latent_of_its_resampled_cloud():
    rep = _trained_runtime(3)
    rng = np.random.default_rng(4)
    objects = [rng.uniform(-1, 1, (count, 3)).astype(np.float32) for count in (1, 5, 63, 64, 40, 2)]
    rfs = [4, 64, 8, 16, 32, 4]
    resampled = np.stack([resample(points, 64, rng=rng) for points in objects]).astype(np.float32)
    for own, full in zip(rep.encode_points(objects, rfs), rep.encode(resampled, rfs)):
        np.testing.assert_allclose(own, full, atol=1e-6)
    with pytest.raises(ValueError, match="1 to 64 points"):
        rep.encode_points([np.zeros((65, 3), np.float32)], [4])
    with pytest.raises(ValueError, match="1 to 64 points"):
        rep.encode_points([np.zeros((0, 3), np.float32)], [4])


def test_shape_encoder_sends_the_latent_of_the_resampled_cloud():
    rep = _trained_runtime(5)
    rng = np.random.default_rng(6)
    center, size, yaw = np.array([10.0, -4.0, 0.8]), np.array([4.5, 1.8, 1.5]), 0.6
    requests = [
        ShapeRequest(points_world=center + rng.uniform(-0.8, 0.8, (count, 3)), center_m=center, size_m=size, yaw_rad=yaw,
                     codec="vae-float16", rf=rf)
        for count, rf in ((20, 4), (64, 8), (300, 16))
    ]
    sent = ShapeEncoder(rep).encode(requests)
    for request, shape in zip(requests[:2], sent[:2]):
        box = to_box_frame(request.points_world, center=center, size=size, yaw=yaw)
        expected = rep.encode(resample(box, 64, rng=rng)[None].astype(np.float32), [request.rf])[0]
        np.testing.assert_array_equal(shape, encode_latent(expected, precision="float16"))
    assert len(sent[2]) == 2 * rep.latent_dim(16)  # 300 points: a random 64 of them, float16


def test_runtime_refuses_wrong_shapes():
    rep = Representation(TunnelVAE(TINY))
    with pytest.raises(ValueError):
        rep.encode(np.zeros((2, 63, 3), np.float32), [4, 4])
    with pytest.raises(ValueError):
        rep.encode(np.zeros((2, 64, 3), np.float32), [4])
    with pytest.raises(ValueError):
        rep.decode([np.zeros(5, np.float32)], [4])


def test_weights_round_trip_through_npz(tmp_path):
    torch.manual_seed(2)
    model = TunnelVAE(TINY)
    _train_steps(model, 0, 2, np.random.default_rng(0))
    path = save_weights(model, tmp_path / "vae.npz", dtype=np.float32)
    loaded = load_model(path)
    assert loaded.shape == TINY
    model.eval()
    clouds = torch.rand(2, 64, 3)
    with torch.no_grad():
        assert torch.allclose(loaded.decode(loaded.encode(clouds, rf=16)[0], rf=16), model.decode(model.encode(clouds, rf=16)[0], rf=16), atol=1e-5)
