"""Prediction of a CAV's wireless rate R_w and of the edge's capacity R_e, with uncertainty.

With every map update a CAV learns what happened to its own last report (`VehicleState`): the
measured `rate_bps` (bytes over transmission time, so access and HARQ delays are inside it) and
the edge's compute `edge_ms`. The predictor keeps an exponentially weighted mean and variance of
log rate, and of the log edge slowdown (measured edge time over what the profile predicts for
that report). A link estimate from the channel model (e.g. the SINR-derived rate), when given,
seeds the prediction before the first measurement and afterwards shifts it by the change of the
link estimate. `sample` draws log-normal samples from which Prob(L <= H) is estimated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from adamap.config import ControlConfig


@dataclass
class RateSamples:
    """Draws of the channel and edge state for the latency model.

    wireless_bps (S,): the CAV's uplink rate R_w; edge_slowdown (S,): multiplies the profiled
    decode time (1 = the profile's own machine, i.e. 1 / relative R_e).
    """

    wireless_bps: np.ndarray
    edge_slowdown: np.ndarray


class _LogEwma:
    """EWMA of a log quantity with its variance (West's incremental form)."""

    def __init__(self, *, mean: float, std: float, weight: float):
        self.mean, self.var, self.weight, self.count = mean, std * std, weight, 0

    def observe(self, log_value: float) -> None:
        if self.count == 0:
            self.mean, self.count = log_value, 1
            return
        delta = log_value - self.mean
        self.mean += self.weight * delta
        self.var = (1.0 - self.weight) * (self.var + self.weight * delta * delta)
        self.count += 1


class RatePredictor:
    """Predicted R_w (bits/s) and edge slowdown of one CAV, learned from its observations."""

    def __init__(self, config: ControlConfig | None = None):
        config = config or ControlConfig()
        self._min_std = config.rate_min_log_std
        self._rate = _LogEwma(mean=math.log(config.rate_prior_bps), std=config.rate_prior_log_std, weight=config.rate_ewma)
        self._edge = _LogEwma(mean=0.0, std=0.2, weight=config.rate_ewma)
        self._link_log: float | None = None

    @property
    def observations(self) -> int:
        """Rate measurements seen so far."""
        return self._rate.count

    def observe_rate(self, rate_bps: float) -> None:
        """A measured uplink rate (a report's size over its transmission time); 0 is ignored."""
        if rate_bps > 0 and math.isfinite(rate_bps):
            self._rate.observe(math.log(rate_bps))

    def observe_link(self, rate_bps: float) -> None:
        """A link estimate from the channel model; shifts the prediction by its change."""
        if not (rate_bps > 0 and math.isfinite(rate_bps)):
            return
        log_rate = math.log(rate_bps)
        if self._link_log is not None:
            self._rate.mean += log_rate - self._link_log
        elif self._rate.count == 0:
            self._rate.mean = log_rate
        self._link_log = log_rate

    def observe_edge(self, *, edge_ms: float, predicted_edge_ms: float) -> None:
        """The edge's measured compute for a report against what the profile predicted."""
        if edge_ms > 0 and predicted_edge_ms > 0:
            self._edge.observe(math.log(edge_ms / predicted_edge_ms))

    def observe_state(self, state, *, predicted_edge_ms: float | None = None) -> None:
        """Learn from a `VehicleState` (the CAV's own last report as the edge measured it)."""
        self.observe(
            rate_bps=state.rate_bps,
            size_bytes=state.size_bytes,
            transmission_ms=state.transmission_ms,
            edge_ms=state.edge_ms,
            predicted_edge_ms=predicted_edge_ms,
        )

    def observe(self, *, rate_bps: float, size_bytes: int = 0, transmission_ms: float = 0.0, edge_ms: float = 0.0, predicted_edge_ms: float | None = None) -> None:
        """Learn from the fields of a `VehicleState`, given one by one (rate 0: size over time)."""
        if rate_bps <= 0 and transmission_ms > 0 and size_bytes > 0:
            rate_bps = size_bytes * 8000.0 / transmission_ms
        self.observe_rate(rate_bps)
        if predicted_edge_ms is not None:
            self.observe_edge(edge_ms=edge_ms, predicted_edge_ms=predicted_edge_ms)

    def log_rate(self) -> tuple[float, float]:
        """Mean and standard deviation of the predicted log rate (natural log of bits/s)."""
        return self._rate.mean, max(math.sqrt(self._rate.var), self._min_std)

    def quantile_bps(self, q: float) -> float:
        """The q-quantile of the predicted rate."""
        from statistics import NormalDist

        mean, std = self.log_rate()
        return math.exp(mean + std * NormalDist().inv_cdf(q))

    def sample(self, count: int, rng: np.random.Generator) -> RateSamples:
        """`count` log-normal draws of (R_w, edge slowdown)."""
        mean, std = self.log_rate()
        normal = rng.standard_normal((2, count))
        edge_std = max(math.sqrt(self._edge.var), 0.05)
        return RateSamples(
            wireless_bps=np.exp(mean + std * normal[0]),
            edge_slowdown=np.exp(self._edge.mean + edge_std * normal[1]),
        )
