"""Shadow fading (Gudmundson) and fast fading (Rician/Rayleigh with Jakes correlation)."""

import numpy as np
import pytest

from adamap.channel import fading, pathloss
from adamap.channel.link import link_budget, link_budgets, moved_state, new_link_state, step_latents
from adamap.config import ChannelConfig


def _walks(config, *, radius_m, steps, walkers, rng):
    """Shadowing (dB) and NLOS latents, shape (walkers, steps), of UEs walking a circle in ~1 m steps.

    Each walker starts from its stationary state at its own point of the circle; `step_latents`
    and `link_budgets` move them all at once (what the channel model does for a frame's UEs).
    """
    phase = rng.uniform(0, 2 * np.pi, walkers)

    def position(step):
        angle = phase + step / radius_m
        return radius_m * np.stack([np.cos(angle), np.sin(angle)], axis=1)

    latents, previous = rng.standard_normal((walkers, 3, 1)), position(0)
    sf, nlos_z = [], []
    for step in range(1, steps + 1):
        current = position(step)
        moved = np.hypot(*(current - previous).T)
        latents = step_latents(latents, moved_m=moved, normals=rng.standard_normal((walkers, 3, 1)), config=config)
        sf.append(link_budgets(current, latents, config=config).shadowing_db)
        nlos_z.append(latents[:, 2, 0])
        previous = current
    return np.stack(sf, axis=1), np.stack(nlos_z, axis=1)


def _decorrelation_m(x, step_m):
    """Lag (m) where the autocorrelation (pooled over the rows of x) first falls below 1/e, interpolated."""
    x = x - x.mean()
    lags = np.arange(0, 60)
    steps = x.shape[1]
    corr = np.array([np.sum(x[:, : steps - k] * x[:, k:]) / np.sum(x[:, : steps - k] ** 2) for k in lags])
    k = int(np.argmax(corr < np.exp(-1)))
    frac = (corr[k - 1] - np.exp(-1)) / (corr[k - 1] - corr[k])
    return (k - 1 + frac) * step_m


def test_los_shadowing_std_and_decorrelation_over_long_walks():
    config = ChannelConfig()
    radius = 15.0  # always LOS: P(LOS) = 1 under 18 m
    sf, _ = _walks(config, radius_m=radius, steps=3000, walkers=12, rng=np.random.default_rng(3))
    step_m = 2 * radius * np.sin(0.5 / radius)
    assert sf.std() == pytest.approx(pathloss.SIGMA_SF_LOS_DB, rel=0.1)
    assert _decorrelation_m(sf, step_m) == pytest.approx(config.sf_corr_los_m, rel=0.1)


def test_nlos_shadowing_process_decorrelates_at_13_m():
    config = ChannelConfig()
    _, z = _walks(config, radius_m=15.0, steps=3000, walkers=12, rng=np.random.default_rng(4))
    step_m = 2 * 15.0 * np.sin(0.5 / 15.0)
    assert (pathloss.SIGMA_SF_NLOS_DB * z).std() == pytest.approx(pathloss.SIGMA_SF_NLOS_DB, rel=0.1)
    assert _decorrelation_m(z, step_m) == pytest.approx(config.sf_corr_nlos_m, rel=0.1)


def test_one_ue_state_functions_equal_the_batch_ones():
    config = ChannelConfig(bs_positions=((0.0, 0.0), (200.0, 0.0)))
    state = new_link_state(position_m=(30.0, 40.0), num_bs=2, rng=np.random.default_rng(8))
    moved = moved_state(state, position_m=(33.0, 44.0), config=config, rng=np.random.default_rng(9))
    normals = np.random.default_rng(9).standard_normal((1, 3, 2))
    np.testing.assert_array_equal(moved.latents, step_latents(state.latents[None], moved_m=np.array([5.0]), normals=normals, config=config)[0])
    batch = link_budgets(np.array([[33.0, 44.0]]), moved.latents[None], config=config)
    one = link_budget(moved, config=config)
    assert (one.cell_id, one.los, one.shadowing_db) == (batch.cell_id[0], batch.los[0], batch.shadowing_db[0])


def test_fast_fading_has_unit_mean_and_jakes_correlation():
    rng = np.random.default_rng(5)
    f_d = fading.doppler_hz(speed_mps=10.0, carrier_hz=3.5e9)
    dt = 0.5e-3
    rho = float(fading.jakes_rho(doppler_hz=f_d, dt_s=dt))
    h = fading.ar1_path(0j, rho_first=0.0, rho=rho, count=200000, rng=rng)
    assert np.mean(np.abs(h) ** 2) == pytest.approx(1.0, rel=0.03)
    lag1 = np.real(np.vdot(h[:-1], h[1:])) / np.vdot(h, h).real
    assert lag1 == pytest.approx(rho, abs=0.01)
    k = 10 ** 0.9
    assert np.mean(fading.rician_gain(h, k_linear=k)) == pytest.approx(1.0, rel=0.03)


def test_rician_fades_less_than_rayleigh():
    rng = np.random.default_rng(6)
    h = fading.complex_normal(rng, 100000)
    rayleigh = 10 * np.log10(fading.rician_gain(h, k_linear=0.0))
    rician = 10 * np.log10(fading.rician_gain(h, k_linear=10 ** 0.9))
    assert np.percentile(rician, 1) > np.percentile(rayleigh, 1) + 10
    quantiles = fading.gain_quantiles_db(0.0)
    assert np.mean(10 ** (quantiles / 10)) == pytest.approx(1.0, rel=0.05)
    assert np.mean(10 ** (fading.gain_quantiles_db(10 ** 0.9) / 10)) == pytest.approx(1.0, rel=0.02)


def test_the_closed_form_fading_path_equals_the_filter():
    for rho in (0.999, 0.9, 0.6):
        count = 3 * fading.CLOSED_FORM_MAX_SLOTS + 5  # several blocks: the carry from block to block counts too
        short = fading.ar1_path(0.3 - 0.2j, rho_first=0.5, rho=rho, count=count, rng=np.random.default_rng(7))
        w = fading.complex_normal(np.random.default_rng(7), count)
        h = [0.5 * (0.3 - 0.2j) + np.sqrt(1 - 0.25) * w[0]]
        for x in w[1:]:
            h.append(rho * h[-1] + np.sqrt(1 - rho**2) * x)
        np.testing.assert_allclose(short, h, rtol=1e-12, atol=1e-12)
