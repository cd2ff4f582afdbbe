"""The latent wire format: sizes, round trips, refusals."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from adamap.representation.codec import decode_latent, encode_latent, latent_size_bytes, quantize

RFS = (4, 8, 16, 32, 64)


def test_sizes():
    assert [latent_size_bytes(rf, "float16") for rf in RFS] == [512, 256, 128, 64, 32]
    assert [latent_size_bytes(rf, "int8") for rf in RFS] == [258, 130, 66, 34, 18]
    with pytest.raises(ValueError):
        latent_size_bytes(4, "float64")
    with pytest.raises(ValueError):
        latent_size_bytes(3)


@settings(max_examples=50, deadline=None)
@given(st.sampled_from(RFS), st.sampled_from(["float16", "int8"]), st.integers(0, 2**31), st.floats(1e-3, 100.0))
def test_round_trip(rf, precision, seed, spread):
    mu = np.random.default_rng(seed).normal(scale=spread, size=1024 // rf)
    data = encode_latent(mu, precision=precision)
    assert len(data) == latent_size_bytes(rf, precision)
    back = decode_latent(data, rf=rf, precision=precision)
    assert back.shape == mu.shape and back.dtype == np.float32
    if precision == "float16":
        np.testing.assert_allclose(back, mu, rtol=1e-3, atol=1e-7)
    else:
        peak = np.abs(mu).max()
        assert np.abs(back - mu).max() <= peak / 127 * 0.5 + peak * 2e-3


def test_zero_latent_in_int8():
    back = decode_latent(encode_latent(np.zeros(16), precision="int8"), rf=64, precision="int8")
    assert np.all(back == 0)


@pytest.mark.parametrize("precision", ["float16", "int8"])
def test_wrong_lengths_are_refused(precision):
    data = encode_latent(np.ones(32), precision=precision)
    with pytest.raises(ValueError):
        decode_latent(data, rf=64, precision=precision)
    with pytest.raises(ValueError):
        decode_latent(data[:-1], rf=32, precision=precision)
    with pytest.raises(ValueError):
        decode_latent(data + b"\0", rf=32, precision=precision)


def test_non_finite_values_are_refused():
    with pytest.raises(ValueError):
        encode_latent(np.array([1.0, np.nan]), precision="float16")
    with pytest.raises(ValueError):
        encode_latent(np.array([1.0, 1e6]), precision="float16")
    bad = np.full(16, np.inf, np.float16).tobytes()
    with pytest.raises(ValueError):
        decode_latent(bad, rf=64, precision="float16")
    with pytest.raises(ValueError):
        decode_latent(np.array([np.nan], np.float16).tobytes() + bytes(16), rf=64, precision="int8")


def test_quantize_is_a_wire_round_trip():
    mu = np.random.default_rng(0).normal(size=(3, 32))
    expected = np.stack([decode_latent(encode_latent(row, precision="int8"), rf=32, precision="int8") for row in mu])
    np.testing.assert_array_equal(quantize(mu, precision="int8"), expected)
