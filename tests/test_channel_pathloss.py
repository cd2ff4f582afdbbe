"""TR 38.901 UMi street canyon path loss, LOS probability and LOS state."""

import math

import numpy as np
import pytest

from adamap.channel import pathloss
from adamap.channel.link import LinkState, link_budget, link_budgets, new_link_state, step_latents
from adamap.config import ChannelConfig

FC = 3.5e9
DISTANCES = np.array([20.0, 50.0, 100.0, 200.0])


def test_breakpoint_distance_at_3_5_ghz():
    assert pathloss.breakpoint_distance_m(carrier_hz=FC, bs_height_m=10.0, ue_height_m=1.5) == pytest.approx(210.1, abs=0.1)


def test_los_path_loss_matches_reference_values():
    reference = np.array([71.4, 79.1, 85.3, 91.6])
    np.testing.assert_allclose(pathloss.los_path_loss_db(DISTANCES, carrier_hz=FC), reference, atol=0.1)


def test_nlos_path_loss_matches_reference_values():
    reference = np.array([81.2, 94.2, 104.6, 115.2])
    np.testing.assert_allclose(pathloss.nlos_path_loss_db(DISTANCES, carrier_hz=FC), reference, atol=0.1)


def test_los_beyond_breakpoint_uses_the_40_log_branch_and_is_continuous():
    d_bp = pathloss.breakpoint_distance_m(carrier_hz=FC, bs_height_m=10.0, ue_height_m=1.5)
    below, above = pathloss.los_path_loss_db(np.array([d_bp - 1e-6, d_bp + 1e-6]), carrier_hz=FC)
    assert above == pytest.approx(below, abs=0.05)
    slope = np.diff(pathloss.los_path_loss_db(np.array([400.0, 4000.0]), carrier_hz=FC))[0]
    assert slope == pytest.approx(40.0, abs=0.2)


def test_nlos_is_never_below_los():
    d = np.linspace(10.0, 3000.0, 500)
    assert np.all(pathloss.nlos_path_loss_db(d, carrier_hz=FC) >= pathloss.los_path_loss_db(d, carrier_hz=FC))


def test_los_probability_formula():
    assert pathloss.los_probability(np.array([5.0, 18.0]))  == pytest.approx([1.0, 1.0])
    d = 100.0
    assert pathloss.los_probability(d) == pytest.approx(18 / d + np.exp(-d / 36) * (1 - 18 / d))


@pytest.mark.parametrize("distance_m", [30.0, 60.0, 150.0])
def test_los_share_of_ues_matches_probability(distance_m):
    config = ChannelConfig()
    rng = np.random.default_rng(1)
    n = 3000
    angles = rng.uniform(0, 2 * np.pi, n)
    los = [
        link_budget(new_link_state(position_m=distance_m * np.array([np.cos(a), np.sin(a)]), num_bs=1, rng=rng), config=config).los
        for a in angles
    ]
    p = float(pathloss.los_probability(distance_m))
    assert np.mean(los) == pytest.approx(p, abs=4 * np.sqrt(p * (1 - p) / n))


def test_los_state_is_spatially_consistent():
    """Walking 1 m steps at 60 m (P(LOS) 0.38), the state keeps runs of many metres and its share.

    Independent draws at each step would change state on 2 p (1 - p) = 47 % of the steps; the
    latent with 50 m correlation changes on about 6 % (an exponentially correlated latent
    crosses its threshold in short bursts). Ten walkers from their own points of the circle."""
    config = ChannelConfig()
    rng = np.random.default_rng(2)
    walkers, steps = 10, 2000
    phase = rng.uniform(0, 2 * np.pi, walkers)
    latents = rng.standard_normal((walkers, 3, 1))
    states = []
    for step in range(steps):
        angle = phase + step / 60.0
        position = 60.0 * np.stack([np.cos(angle), np.sin(angle)], axis=1)
        moved = np.full(walkers, 0.0 if step == 0 else 2 * 60.0 * np.sin(0.5 / 60.0))
        latents = step_latents(latents, moved_m=moved, normals=rng.standard_normal((walkers, 3, 1)), config=config)
        states.append(link_budgets(position, latents, config=config).los)
    states = np.stack(states, axis=1)
    changes = np.count_nonzero(np.diff(states, axis=1))
    assert changes < 0.1 * walkers * steps
    assert np.mean(states) == pytest.approx(float(pathloss.los_probability(60.0)), abs=0.1)


def test_link_budgets_serve_the_strongest_base_station_with_the_formulas():
    config = ChannelConfig(bs_positions=((0.0, 0.0), (250.0, 0.0), (0.0, 250.0)))
    rng = np.random.default_rng(9)
    positions = rng.uniform(-100.0, 350.0, (400, 2))
    latents = rng.standard_normal((400, 3, 3))
    budgets = link_budgets(positions, latents, config=config)
    kwargs = dict(carrier_hz=config.carrier_hz, bs_height_m=config.bs_height_m, ue_height_m=config.ue_height_m)
    for i in range(0, 400, 7):
        rx = []
        for b, bs in enumerate(config.bs_positions):
            d = float(np.hypot(*(positions[i] - bs)))
            los = 0.5 * (1 + math.erf(latents[i, 0, b] / math.sqrt(2))) < float(pathloss.los_probability(d))
            sigma_z = pathloss.SIGMA_SF_LOS_DB * latents[i, 1, b] if los else pathloss.SIGMA_SF_NLOS_DB * latents[i, 2, b]
            rx.append((config.ue_power_dbm + config.bs_gain_dbi - float(pathloss.path_loss_db(d, los, **kwargs)) - sigma_z, los, d))
        best = int(np.argmax([r[0] for r in rx]))
        assert budgets.cell_id[i] == best and budgets.los[i] == rx[best][1]
        assert budgets.rx_power_dbm[i] == pytest.approx(rx[best][0], abs=1e-9)
        assert budgets.distance_m[i] == pytest.approx(rx[best][2], abs=1e-9)
    one = link_budget(LinkState(tuple(positions[5]), latents[5]), config=config)
    assert (one.cell_id, one.los, one.rx_power_dbm) == (budgets.cell_id[5], budgets.los[5], budgets.rx_power_dbm[5])
