"""Approximated gradient descent (the paper's Algorithm 1): the RFs of one CAV's selected objects.

The RFs are relaxed to positions on the profile's ladder (effective log2 RF, 2..6 for float16;
see `profile_model`). With the Lagrangian

    G(x, lambda) = E[F] / F0 + lambda (Prob(L <= H) - p)

(F0: the expected total loss at the most compressed level, which makes lambda unit-free),
lambda starts at max(lambda_0, step (p - P_hat(x_0))) for the start point x_0, the outer loop is the dual sub-gradient step lambda <- max(0, lambda + step (p - P_hat)) and the
inner loop the primal ascent. Each inner step deviates the RFs by Gaussian noise N_o, samples
fidelity (from the held-out objects of each object's point-count bin) and latency (from the
predicted rate) under the deviated RFs, fits one local linear regression per object of its
fidelity and of its latency share against its deviation (L is a sum over objects, so per-object
regressions are the full regression's slopes), and steps along the regressed gradient.

The gradient of Prob(L <= H) is -rho(H) dL/dx, rho the density of the sampled L (Gaussian fit)
at H. Where the mean latency is above H the density is taken at its peak (the mean), so that a
far-off constraint still pulls. The samples are drawn once per decision
(sample average approximation): the objects' held-out stand-ins and the rate draws are common to
every step. When every object at the finest level already meets the constraint, that is the answer and
no step is taken. Finally the positions are rounded: objects are ordered by how close they are to the
next coarser rung, and the fewest of them are rounded up that make the sampled
Prob(L <= H) >= p; when no rounding does, every object gets the most compressed level.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from adamap.config import ControlConfig
from adamap.control.latency import LatencyBudget, latency_at_levels_ms, report_latency_ms
from adamap.control.profile_model import ProfileLike, ProfileModel, cached_profile_model
from adamap.control.rate import RatePredictor, RateSamples

_SQRT_2PI = math.sqrt(2.0 * math.pi)


@dataclass
class RfDecision:
    """The optimiser's answer for K objects.

    rfs (K,) int; precisions: K names; levels (K,) ladder rungs; log2_rf (K,) the continuous
    positions (a warm start for the next frame); lambda_trace (outer_steps + 1,) the multiplier
    after each dual step; predicted_p: sampled Prob(L <= H) of the discrete decision; feasible:
    whether it meets p; expected_loss (K,) the profile's mean loss at the chosen levels;
    iterations: primal gradient steps.
    """

    rfs: np.ndarray
    precisions: list[str]
    levels: np.ndarray
    log2_rf: np.ndarray
    lambda_trace: np.ndarray
    predicted_p: float
    feasible: bool
    expected_loss: np.ndarray
    iterations: int

    @property
    def final_lambda(self) -> float:
        """The multiplier at the end (a warm start for the next frame)."""
        return float(self.lambda_trace[-1])


@dataclass
class _Problem:
    """What stays fixed during one decision: model, samples, budget.

    costs (3, J): per-rung bytes (with the descriptor), encode ms (times the vehicle slowdown),
    decode ms; upper (J,): the next rung; loss_samples (J, S, K): the stand-ins' losses.
    """

    model: ProfileModel
    bins: np.ndarray
    loss_samples: np.ndarray
    costs: np.ndarray
    upper: np.ndarray
    rates: RateSamples
    perturb_ms_per_byte: np.ndarray
    perturb_edge: np.ndarray
    budget: LatencyBudget
    loss_scale: float
    limit_ms: float
    percentile: float


def optimise_rf(
    *,
    num_points: np.ndarray,
    budget: LatencyBudget,
    rates: RateSamples | RatePredictor,
    profile: ProfileLike | ProfileModel,
    config: ControlConfig,
    rng: np.random.Generator,
    initial_log2_rf: np.ndarray | None = None,
    initial_lambda: float = 0.0,
) -> RfDecision:
    """Algorithm 1 for objects with raw point counts `num_points` (K,)."""
    model = profile if isinstance(profile, ProfileModel) else cached_profile_model(
        profile, precisions=config.precisions, min_gain=config.level_min_gain)
    num_points = np.asarray(num_points, dtype=np.float64)
    if isinstance(rates, RatePredictor):
        rates = rates.sample(config.latency_samples, rng)
    problem = _prepare(model, num_points, budget, rates, config, rng)
    x = _start(model, len(num_points), config, initial_log2_rf)
    lam, step = max(0.0, float(initial_lambda)), 0
    finest = np.full(len(num_points), model.lowest)
    if len(num_points) and _probability(problem, finest) >= config.percentile:
        x = finest
    elif len(num_points):
        lam = max(lam, config.dual_step * (config.percentile - _probability(problem, x)))
    trace = [lam]
    if len(num_points) and x is not finest:
        for _ in range(config.outer_steps):
            for inner in range(config.inner_steps):
                x = _primal_step(problem, x, lam, config, rng, inner)
                step += 1
            achieved = _probability(problem, x)
            lam = max(0.0, lam + config.dual_step * (config.percentile - achieved))
            trace.append(lam)
    levels, predicted_p, feasible = _discretise(problem, x)
    return RfDecision(
        rfs=model.rfs[levels],
        precisions=[model.precisions[level] for level in levels],
        levels=levels,
        log2_rf=x,
        lambda_trace=np.array(trace),
        predicted_p=predicted_p,
        feasible=feasible,
        expected_loss=model.bin_mean_loss[levels, problem.bins],
        iterations=step,
    )


def _prepare(model, num_points, budget, rates, config, rng) -> _Problem:
    bins = model.bins(num_points)
    samples = min(config.samples, len(rates.wireless_bps))
    stand_ins = model.sample_objects(bins, (samples,), rng)
    loss_scale = float(model.bin_mean_loss[-1, bins].sum()) if len(bins) else 1.0
    costs = np.stack(
        [model.latent_bytes + budget.descriptor_bytes, model.encode_ms * budget.vehicle_slowdown, model.decode_ms]
    )
    return _Problem(
        model=model,
        bins=bins,
        loss_samples=model.loss[:, stand_ins],
        costs=costs,
        upper=np.minimum(np.arange(len(model.positions)) + 1, len(model.positions) - 1),
        rates=rates,
        perturb_ms_per_byte=(8000.0 / rates.wireless_bps[:samples])[:, None],
        perturb_edge=rates.edge_slowdown[:samples, None],
        budget=budget,
        loss_scale=max(loss_scale, 1e-12),
        limit_ms=config.latency_budget_ms,
        percentile=config.percentile,
    )


def _start(model: ProfileModel, count: int, config: ControlConfig, initial) -> np.ndarray:
    if initial is None or len(initial) != count:
        initial = np.full(count, config.initial_log2_rf)
    return np.clip(np.asarray(initial, dtype=np.float64), model.lowest, model.highest)


def _primal_step(problem: _Problem, x, lam, config, rng, inner) -> np.ndarray:
    """Deviate, sample, regress, and take one gradient step of G in x."""
    model = problem.model
    noise = config.perturbation * rng.standard_normal(problem.loss_samples.shape[1:])
    deviated = np.minimum(np.maximum(x + noise, model.lowest), model.highest)
    deviation = deviated - x
    j, w = model.bracket(deviated)
    upper = problem.upper[j]
    flat, stride = problem.loss_samples.reshape(-1), deviated.size
    cell = np.arange(stride).reshape(deviated.shape)
    low_loss = flat[j * stride + cell]
    loss = low_loss + w * (flat[upper * stride + cell] - low_loss)
    low_cost = problem.costs[:, j]
    size, encode, decode = low_cost + w * (problem.costs[:, upper] - low_cost)
    latency = encode + size * problem.perturb_ms_per_byte + decode * problem.perturb_edge
    fidelity_slope = _slopes(deviation, -loss)
    latency_slope = _slopes(deviation, latency)
    gradient = fidelity_slope / problem.loss_scale - lam * _density_at_limit(problem, x) * latency_slope
    scale = np.abs(gradient).max()
    if scale <= 0 or not np.isfinite(scale):
        return x
    step_size = config.step_size / math.sqrt(1.0 + inner)
    return np.minimum(np.maximum(x + step_size * gradient / scale, model.lowest), model.highest)


def _slopes(deviation: np.ndarray, values: np.ndarray) -> np.ndarray:
    """(K,) least-squares slope of each column of `values` (S, K) on its `deviation` column."""
    centred = deviation - deviation.mean(axis=0)
    spread = (centred * centred).sum(axis=0)
    slope = (centred * (values - values.mean(axis=0))).sum(axis=0)
    return np.divide(slope, spread, out=np.zeros_like(slope), where=spread > 0)


def _latency_samples(problem: _Problem, x: np.ndarray) -> np.ndarray:
    j, w = problem.model.bracket(x)
    low = problem.costs[:, j]
    size, encode, decode = (low + w * (problem.costs[:, problem.upper[j]] - low)).sum(axis=1)
    budget = problem.budget
    ms_per_byte = 8000.0 / problem.rates.wireless_bps
    return budget.other_ms + encode + (size + budget.header_bytes + budget.fixed_bytes) * ms_per_byte + decode * problem.rates.edge_slowdown


def _probability(problem: _Problem, x: np.ndarray) -> float:
    return float((_latency_samples(problem, x) <= problem.limit_ms).mean())


def _density_at_limit(problem: _Problem, x: np.ndarray) -> float:
    """Density at H of a Gaussian fit of the sampled L, taken at its peak on the violated side."""
    latency = _latency_samples(problem, x)
    std = max(float(latency.std()), 1e-3 * problem.limit_ms)
    z = (problem.limit_ms - float(latency.mean())) / std
    z = max(z, 0.0)
    return math.exp(-0.5 * z * z) / (_SQRT_2PI * std)


def _discretise(problem: _Problem, x: np.ndarray) -> tuple[np.ndarray, float, bool]:
    """Fewest round-ups (closest to the coarser rung first) that meet the sampled constraint."""
    model = problem.model
    top = len(model.positions) - 1
    if len(x) == 0:
        return np.zeros(0, dtype=np.int64), _probability_levels(problem, np.zeros(0, np.int64)), True
    j, w = model.bracket(x)
    down = np.where(w >= 1.0, np.minimum(j + 1, top), j)
    up = np.minimum(down + 1, top)
    order = np.argsort(-np.where(down == up, -1.0, w), kind="stable")
    totals = []
    budget = problem.budget
    for per_level in (model.latent_bytes + budget.descriptor_bytes, model.encode_ms, model.decode_ms):
        change = (per_level[up] - per_level[down])[order]
        totals.append(per_level[down].sum() + np.concatenate([[0.0], np.cumsum(change)]))
    latency = report_latency_ms(total_bytes=totals[0], encode_ms=totals[1], decode_ms=totals[2], budget=budget, rates=problem.rates)
    achieved = (latency <= problem.limit_ms).mean(axis=1)
    meets = np.flatnonzero(achieved >= problem.percentile)
    if len(meets) == 0:
        levels = np.full(len(x), top, dtype=np.int64)
        achieved_top = _probability_levels(problem, levels)
        return levels, achieved_top, achieved_top >= problem.percentile
    count = int(meets[0])
    levels = down.copy()
    levels[order[:count]] = up[order[:count]]
    return levels, float(achieved[count]), True


def _probability_levels(problem: _Problem, levels: np.ndarray) -> float:
    latency = latency_at_levels_ms(problem.model, levels, problem.budget, problem.rates)
    return float((latency <= problem.limit_ms).mean())
