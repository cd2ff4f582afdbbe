"""The channel benchmark: model cost per message, per-UE rates and message delays in a town.

UEs are spread uniformly over a square town centred on (0, 0) and drive straight at 10 m/s,
bouncing off the town's edges. Every UE sends `messages` messages of each size, `spacing_s`
apart (long enough that a message rarely queues behind the previous one); each size runs on a
fresh model with the same seed. Per-UE rates are `link_estimate` at the UEs' starting positions
after they are attached (so they include shadowing and the LOS state). Rates and delays come as
distributions (mean, std, min, p10, p50, p90, p99, max), the delays over every UE's messages.

The cost per message is measured the way the emulator routes: each step's messages of all UEs
in one `deliver_batch` (one frame), the batch's time shared among its messages; beside it, the
cost of `deliver` called once per message, on the first size's first steps.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from adamap.channel.model import ChannelModel, Message
from adamap.config import ChannelConfig

SIZES_BYTES = (1000, 10000, 50000)


def town_walk(*, ues: int, town_size_m: float, speed_mps: float, times_s: np.ndarray, seed: int) -> np.ndarray:
    """Positions (len(times_s), ues, 2) of UEs driving straight and bouncing off the town edges."""
    rng = np.random.default_rng([seed, 77])
    half = town_size_m / 2
    start = rng.uniform(-half, half, (ues, 2))
    heading = rng.uniform(0, 2 * np.pi, ues)
    velocity = speed_mps * np.stack([np.cos(heading), np.sin(heading)], axis=1)
    raw = start[None] + times_s[:, None, None] * velocity[None] + half
    folded = np.mod(raw, 2 * town_size_m)
    return np.where(folded > town_size_m, 2 * town_size_m - folded, folded) - half


def _percentiles(values, qs) -> dict[str, float]:
    values = np.asarray(values, dtype=float)
    return {f"p{q}": float(np.percentile(values, q)) if values.size else float("nan") for q in qs}


def _distribution(values) -> dict[str, float]:
    """Mean, standard deviation, min, p10, p50, p90, p99 and max of `values`."""
    values = np.asarray(values, dtype=float)
    if not values.size:
        return {key: float("nan") for key in ("mean", "std", "min", "p10", "p50", "p90", "p99", "max")}
    return {"mean": float(values.mean()), "std": float(values.std()), "min": float(values.min()),
            **_percentiles(values, (10, 50, 90, 99)), "max": float(values.max())}


def run_bench(config: ChannelConfig, *, ues: int = 150, messages: int = 10, town_size_m: float = 400.0,
              speed_mps: float = 10.0, spacing_s: float = 2.0, one_by_one_steps: int = 3) -> dict:
    """Measure the model; returns plain figures (rates in bit/s, delays in ms, cost in us)."""
    times = np.arange(messages) * spacing_s
    positions = town_walk(ues=ues, town_size_m=town_size_m, speed_mps=speed_mps, times_s=times, seed=config.seed)
    rates, batch_costs_ns, delays, lost, by_size = [], [], {}, {}, {}
    for size in SIZES_BYTES:
        model = _attached(config, positions[0], speed_mps)
        if size == SIZES_BYTES[0]:
            rates = [model.link_estimate(ue, positions[0, ue])[0] for ue in range(ues)]
        got, costs = [], []
        for step, now_s in enumerate(times):
            frame = [Message(ue_id=ue, size_bytes=size, position_m=tuple(positions[step, ue]), speed_mps=speed_mps) for ue in range(ues)]
            start = time.perf_counter_ns()
            got += model.deliver_batch(frame, float(now_s))
            costs.append((time.perf_counter_ns() - start) / ues)
        batch_costs_ns += costs
        by_size[f"{size // 1000}kB"] = float(np.mean(costs)) / 1e3
        delays[f"{size // 1000}kB"] = _distribution([d.delay_ms for d in got if not d.lost])
        lost[f"{size // 1000}kB"] = float(np.mean([d.lost for d in got]))
    single_ns = _one_by_one_costs_ns(config, positions[:one_by_one_steps], times[:one_by_one_steps], size_bytes=SIZES_BYTES[0],
                                     speed_mps=speed_mps)
    return {
        "bandwidth_hz": config.bandwidth_hz,
        "mode": config.mode,
        "ues": ues,
        "messages_per_ue_per_size": messages,
        "rate_bps": _distribution(rates),
        "delay_ms": delays,
        "lost_share": lost,
        "cost_us": {"mean": float(np.mean(batch_costs_ns)) / 1e3,
                    **{key: value / 1e3 for key, value in _percentiles(batch_costs_ns, (50, 99)).items()}},
        "cost_us_by_size": by_size,
        "cost_one_by_one_us": {"mean": float(np.mean(single_ns)) / 1e3,
                               **{key: value / 1e3 for key, value in _percentiles(single_ns, (50, 99)).items()}},
        "deliveries": len(batch_costs_ns) * ues,
    }


def _attached(config: ChannelConfig, positions_m: np.ndarray, speed_mps: float) -> ChannelModel:
    """A fresh model with the UEs attached at `positions_m` (ues, 2)."""
    model = ChannelModel(config)
    for ue in range(len(positions_m)):
        model.attach(ue_id=ue, position_m=positions_m[ue], speed_mps=speed_mps)
    return model


def _one_by_one_costs_ns(config: ChannelConfig, positions_m: np.ndarray, times_s: np.ndarray, *, size_bytes: int,
                         speed_mps: float) -> list[int]:
    """Nanoseconds of each `deliver` call, one message at a time, over `positions_m` (steps, ues, 2)."""
    model = _attached(config, positions_m[0], speed_mps)
    costs = []
    for step, now_s in enumerate(times_s):
        for ue in range(positions_m.shape[1]):
            start = time.perf_counter_ns()
            model.deliver(ue_id=ue, size_bytes=size_bytes, position_m=positions_m[step, ue], speed_mps=speed_mps, now_s=float(now_s))
            costs.append(time.perf_counter_ns() - start)
    return costs


def bench_config(config: ChannelConfig, *, bandwidth_hz: float | None) -> ChannelConfig:
    """`config`, with another bandwidth when one is given."""
    return config if bandwidth_hz is None else dataclasses.replace(config, bandwidth_hz=bandwidth_hz)
