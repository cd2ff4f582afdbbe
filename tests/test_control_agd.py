"""The RF optimiser (Algorithm 1), its models and the rate predictor."""

import numpy as np

from adamap.config import ControlConfig
from adamap.control import LatencyBudget, RatePredictor, RateSamples, compile_profile, latency_at_levels_ms, optimise_rf
from adamap.control.synthetic import synthetic_profile
from adamap.schema import VehicleState

PROFILE = synthetic_profile()
CONFIG = ControlConfig()
POINTS = np.exp(np.random.default_rng(3).uniform(np.log(30), np.log(3000), 20))


def _rates(rate_bps, *, spread=0.2, count=256, seed=0):
    rng = np.random.default_rng(seed)
    return RateSamples(wireless_bps=rate_bps * np.exp(spread * rng.standard_normal(count)), edge_slowdown=np.ones(count))


def _decide(rate_bps, *, seed=0, points=POINTS, budget=LatencyBudget(other_ms=15.0)):
    return optimise_rf(num_points=points, budget=budget, rates=_rates(rate_bps, seed=seed), profile=PROFILE, config=CONFIG, rng=np.random.default_rng(seed))


def test_the_ladder_orders_levels_by_bytes_and_drops_beaten_ones():
    model = compile_profile(PROFILE)
    assert np.all(np.diff(model.positions) > 0)
    assert np.all(np.diff(model.latent_bytes) < 0)
    assert np.all(np.diff(model.bin_mean_loss.mean(axis=1)) > 0)
    assert model.positions[0] == 2.0 and model.rfs[0] == 4 and model.precisions[0] == "float16"
    only_float = compile_profile(PROFILE, precisions=("float16",))
    assert only_float.rfs.tolist() == [4, 8, 16, 32, 64] and only_float.highest == 6.0


def test_a_level_must_buy_more_than_min_gain_of_loss_over_every_cheaper_one():
    full = compile_profile(PROFILE)
    means = full.loss.mean(axis=1)
    gains = means[1:] / means[:-1] - 1.0  # how much worse each next, cheaper level is
    threshold = float(np.median(gains))
    pruned = compile_profile(PROFILE, min_gain=threshold)
    assert 0 < len(pruned.rfs) < len(full.rfs)
    kept = [(rf, p) for rf, p in zip(pruned.rfs.tolist(), pruned.precisions)]
    kept_means = pruned.loss.mean(axis=1)
    for i in range(len(kept) - 1):  # every kept level is more than the threshold better than all cheaper kept ones
        assert np.all(kept_means[i + 1 :] > kept_means[i] * (1 + threshold))
    assert kept[-1] == (int(full.rfs[-1]), full.precisions[-1])  # the cheapest level always stays
    assert set(kept) <= set(zip(full.rfs.tolist(), full.precisions))


def test_the_fidelity_model_samples_from_the_point_count_bin():
    model = compile_profile(PROFILE)
    rng = np.random.default_rng(0)
    few, many = model.sample_objects(model.bins(np.array([40, 4000])), (500,), rng).T
    points = np.asarray(PROFILE.levels[0].num_points)
    assert np.median(points[few]) < 100 < 1000 < np.median(points[many])
    assert model.loss[0, few].mean() > model.loss[0, many].mean()


def test_the_constraint_is_met_when_feasible():
    for seed in range(3):
        decision = _decide(400e3, seed=seed)
        assert decision.feasible
        latency = latency_at_levels_ms(compile_profile(PROFILE), decision.levels, LatencyBudget(other_ms=15.0), _rates(400e3, seed=99))
        assert (latency <= CONFIG.latency_budget_ms).mean() >= 0.95
        assert decision.predicted_p >= CONFIG.percentile


def test_more_bandwidth_gives_smaller_rfs_and_better_fidelity():
    rates = [350e3, 700e3, 1.4e6, 5e6]
    decisions = [_decide(rate) for rate in rates]
    bytes_sent = [compile_profile(PROFILE).latent_bytes[d.levels].sum() for d in decisions]
    loss = [d.expected_loss.sum() for d in decisions]
    assert all(d.feasible for d in decisions)
    assert np.all(np.diff(bytes_sent) >= 0) and bytes_sent[-1] > bytes_sent[0]
    assert np.all(np.diff(loss) <= 1e-12) and loss[-1] < loss[0]
    assert (decisions[-1].rfs == 4).all()


def test_the_most_compressed_level_when_the_constraint_cannot_be_met():
    decision = _decide(30e3)
    assert not decision.feasible
    assert (decision.rfs == 64).all()
    assert np.all(np.diff(decision.lambda_trace) > 0)


def test_lambda_grows_while_the_constraint_is_violated():
    # start at the finest level on a channel that cannot carry it: the multiplier must rise
    decision = optimise_rf(
        num_points=POINTS,
        budget=LatencyBudget(other_ms=15.0),
        rates=_rates(500e3),
        profile=PROFILE,
        config=CONFIG,
        rng=np.random.default_rng(0),
        initial_log2_rf=np.full(len(POINTS), 2.0),
    )
    assert decision.lambda_trace[1] > decision.lambda_trace[0] > 0
    assert decision.log2_rf.mean() > 2.5
    assert decision.feasible


def test_warm_start_and_no_objects():
    first = _decide(500e3)
    again = optimise_rf(num_points=POINTS, budget=LatencyBudget(other_ms=15.0), rates=_rates(500e3), profile=PROFILE, config=CONFIG, rng=np.random.default_rng(1), initial_log2_rf=first.log2_rf, initial_lambda=first.final_lambda)
    assert again.feasible
    empty = _decide(500e3, points=np.zeros(0))
    assert len(empty.rfs) == 0 and empty.feasible


def test_the_rate_predictor_learns_the_level_and_the_spread():
    predictor = RatePredictor(CONFIG)
    rng = np.random.default_rng(0)
    for rate in 800e3 * np.exp(0.3 * rng.standard_normal(200)):
        predictor.observe_rate(rate)
    mean, std = predictor.log_rate()
    assert abs(np.exp(mean) / 800e3 - 1) < 0.35 and 0.1 < std < 0.6
    samples = predictor.sample(2000, rng)
    assert 600e3 < np.median(samples.wireless_bps) < 1.1e6
    assert predictor.quantile_bps(0.01) < np.exp(mean) < predictor.quantile_bps(0.99)


def test_the_rate_predictor_follows_link_estimates_and_vehicle_states():
    predictor = RatePredictor(CONFIG)
    predictor.observe_link(1e6)
    assert abs(np.exp(predictor.log_rate()[0]) - 1e6) < 1
    predictor.observe_state(VehicleState(vehicle_id=1, pose=np.zeros(6), frame=3, transmission_ms=40.0, edge_ms=2.0, size_bytes=2500, rate_bps=500e3), predicted_edge_ms=1.0)
    assert abs(np.exp(predictor.log_rate()[0]) - 500e3) < 1
    predictor.observe_link(250e3)
    assert abs(np.exp(predictor.log_rate()[0]) - 125e3) < 1
    assert np.median(predictor.sample(500, np.random.default_rng(0)).edge_slowdown) > 1.5
