"""TR 38.901 UMi street canyon path loss, LOS probability and LOS state."""

import numpy as np
import pytest

from adamap.channel import pathloss
from adamap.channel.link import link_budget, moved_state, new_link_state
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
    crosses its threshold in short bursts)."""
    config = ChannelConfig()
    rng = np.random.default_rng(2)
    state = new_link_state(position_m=(60.0, 0.0), num_bs=1, rng=rng)
    states = []
    for step in range(20000):
        angle = step / 60.0
        state = moved_state(state, position_m=(60 * np.cos(angle), 60 * np.sin(angle)), config=config, rng=rng)
        states.append(link_budget(state, config=config).los)
    changes = np.count_nonzero(np.diff(states))
    assert changes < 0.1 * 20000
    assert np.mean(states) == pytest.approx(float(pathloss.los_probability(60.0)), abs=0.1)


def test_the_per_message_path_loss_equals_the_array_formulas():
    umi = pathloss.umi_link(carrier_hz=FC, bs_height_m=10.0, ue_height_m=1.5)
    d = np.concatenate([[1.0, 10.0, 18.0, 209.9, 210.2], np.random.default_rng(9).uniform(1.0, 3000.0, 200)])
    for los in (True, False):
        expected = pathloss.path_loss_db(d, los, carrier_hz=FC, bs_height_m=10.0, ue_height_m=1.5)
        np.testing.assert_allclose([umi.path_loss_db(float(x), los) for x in d], expected, rtol=0, atol=1e-9)
    np.testing.assert_allclose([pathloss.los_probability_at(float(x)) for x in d], pathloss.los_probability(d), rtol=0, atol=1e-12)
