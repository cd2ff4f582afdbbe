"""The weights shipped in adamap/representation/weights/ load and reconstruct held-out vehicles
as well as the metrics recorded beside them say."""

import json

import numpy as np
import pytest

from adamap.representation.bench import DEFAULT_HOLDOUT, holdout_clouds
from adamap.representation.codec import latent_size_bytes
from adamap.representation.dataset import load_objects
from adamap.representation.evaluate import evaluate
from adamap.representation.profile import load_profile
from adamap.representation.runtime import DEFAULT_WEIGHTS, WEIGHTS_DIR, Representation


@pytest.fixture(scope="module")
def rep():
    return Representation.load()


@pytest.fixture(scope="module")
def metrics():
    return json.loads((WEIGHTS_DIR / "metrics.json").read_text())


def test_shipped_weights_are_small_and_full_size(rep):
    assert DEFAULT_WEIGHTS.stat().st_size < 12 * 2**20  # float16: the (1024, 1024) base decoder is 8.9 MB of the 10.5
    assert rep.rfs == (4, 8, 16, 32, 64)
    assert [rep.latent_dim(rf) for rf in rep.rfs] == [256, 128, 64, 32, 16]


def test_shipped_weights_reconstruct_held_out_sample_within_recorded_cd(rep, metrics):
    sample = load_objects(DEFAULT_HOLDOUT)
    clouds = holdout_clouds(sample)
    measured = evaluate(rep, clouds, sample.sizes, precision="float16", with_emd=False)
    for rf, row in metrics["shipped_sample"].items():
        assert measured[rf]["objects"] == row["objects"] == len(sample)
        assert measured[rf]["cd_l1_m_mean"] <= row["cd_l1_m_mean"] * 1.01 + 1e-4, rf


@pytest.mark.parametrize("dtype", ["float32", "bfloat16"])
def test_shipped_weights_reconstruct_held_out_sample_on_the_rays_within_recorded_cd(dtype, metrics):
    """As the edge reconstructs them (`[representation] snap_to_rays`, encoding and decoding in
    float32 or bfloat16, `encode_dtype` and `decode_dtype`): closer than the decoder's own points.
    The recorded CDs are of float32; bfloat16's stay within the same margin."""
    from adamap.config import LidarConfig
    from adamap.representation.scan import snapper

    rep = Representation.load(encode_dtype=dtype, decode_dtype=dtype)
    sample = load_objects(DEFAULT_HOLDOUT)
    assert sample.lidar_from_box is not None, "the shipped sample keeps its scans' LiDAR poses"
    clouds = holdout_clouds(sample)
    measured = evaluate(rep, clouds, sample.sizes, precision="float16", with_emd=False, snap=snapper(sample.sizes, sample.lidar_from_box, LidarConfig()))
    for rf, row in metrics["shipped_sample_on_rays"].items():
        assert measured[rf]["objects"] == row["objects"] == len(sample)
        assert measured[rf]["cd_l1_m_mean"] <= row["cd_l1_m_mean"] * 1.01 + 1e-4, rf
        assert row["cd_l1_m_mean"] < metrics["shipped_sample"][rf]["cd_l1_m_mean"], rf


def test_held_out_sample_is_of_vehicles_never_trained_on(metrics):
    assert metrics["split"] == "held-out vehicles"
    config = json.loads((WEIGHTS_DIR / "train_config.json").read_text())
    assert config["settings"]["held_out"] > 0
    sample = set(load_objects(DEFAULT_HOLDOUT).vehicle_keys.tolist())
    assert sample <= set(config["dataset"]["held_out_vehicles"])
    assert not sample & set(config["dataset"]["training_vehicles"])


def test_shipped_profile_has_every_level(metrics):
    profile = load_profile()
    assert {(level.rf, level.precision) for level in profile.levels} == {(rf, p) for rf in (4, 8, 16, 32, 64) for p in ("float16", "int8")}
    for level in profile.levels:
        assert level.latent_bytes == latent_size_bytes(level.rf, level.precision)
        assert len(level.cd_m) == len(level.emd_m) == len(level.num_points) > 0
        assert np.all(level.num_points >= 30) and np.all(np.isfinite(level.loss))
    assert profile.level(64, "float16").latent_bytes == 32
