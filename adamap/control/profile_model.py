"""The offline profile dataset D compiled for the control plane: level ladder and fidelity model.

The representation module profiles every level (RF x precision) on held-out objects
(`adamap.representation.profile.Profile`). The control plane reads it through `ProfileLike`
so that it imports without the representation package.

Levels are put on one *ladder* ordered by latent bytes, most bytes first. A level's position is
its effective log2 RF, ``log2(2 * 1024 / latent_bytes)``: exactly log2 RF for float16 latents
(1024/RF values of 2 bytes), a little under log2 RF + 1 for int8 (1 byte a value plus a 4-byte
scale). Levels that another level beats on both bytes and mean loss are left off the ladder. The
optimiser's relaxed variable is a position on this ladder; between two rungs every profiled
quantity (loss, bytes, encode and decode time) is interpolated linearly.

The fidelity model f(r | s) bins the held-out objects by their raw point count s (equal-count
bins in log s) and samples an object of the bin: its loss at every level comes from the same
held-out object, so that samples at neighbouring RFs are coupled.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np

REFERENCE_LATENT_BYTES = 2 * 1024
"""Latent bytes at effective RF 1: 1024 float16 values."""


class LevelLike(Protocol):
    """One profiled level of D (`adamap.representation.profile.ProfileLevel`)."""

    rf: int
    precision: str
    latent_bytes: int
    num_points: np.ndarray
    loss: np.ndarray
    encode_ms: float
    decode_ms: float


class ProfileLike(Protocol):
    """The profile dataset D (`adamap.representation.profile.Profile`)."""

    levels: Sequence[LevelLike]


@dataclass
class ProfileModel:
    """D compiled for sampling: the ladder of levels (J rungs) and the binned losses (M objects).

    positions (J,) effective log2 RF, increasing; rfs (J,) int; precisions: J names;
    latent_bytes, encode_ms, decode_ms (J,); loss (J, M) per held-out object;
    bin_edges (B-1,) in log num_points; bin_members: object indices sorted by bin;
    bin_start, bin_count (B,); bin_mean_loss (J, B).
    """

    positions: np.ndarray
    rfs: np.ndarray
    precisions: list[str]
    latent_bytes: np.ndarray
    encode_ms: np.ndarray
    decode_ms: np.ndarray
    loss: np.ndarray
    bin_edges: np.ndarray
    bin_members: np.ndarray
    bin_start: np.ndarray
    bin_count: np.ndarray
    bin_mean_loss: np.ndarray

    def __post_init__(self):
        self.gaps = np.append(np.diff(self.positions), 1.0)
        """(J,) distance from each rung to the next (1 for the last)."""

    @property
    def lowest(self) -> float:
        """Position of the least compressed rung."""
        return float(self.positions[0])

    @property
    def highest(self) -> float:
        """Position of the most compressed rung."""
        return float(self.positions[-1])

    def bins(self, num_points: np.ndarray) -> np.ndarray:
        """(K,) bin index of each object's raw point count."""
        log_points = np.log(np.maximum(np.asarray(num_points, dtype=np.float64), 1.0))
        return np.searchsorted(self.bin_edges, log_points, side="right")

    def sample_objects(self, bins: np.ndarray, shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
        """Held-out object indices, shape `shape` + bins.shape, each drawn from its bin."""
        uniform = rng.random(shape + bins.shape)
        offset = np.minimum((uniform * self.bin_count[bins]).astype(np.int64), self.bin_count[bins] - 1)
        return self.bin_members[self.bin_start[bins] + offset]

    def bracket(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lower rung index j and weight w of the upper rung, for positions clipped to the ladder."""
        x = np.minimum(np.maximum(positions, self.positions[0]), self.positions[-1])
        if len(self.positions) == 1:
            return np.zeros(np.shape(x), dtype=np.int64), np.zeros(np.shape(x))
        j = np.minimum(np.searchsorted(self.positions, x, side="right") - 1, len(self.positions) - 2)
        w = (x - self.positions[j]) / self.gaps[j]
        return j, w

    def interpolate(self, values: np.ndarray, positions: np.ndarray) -> np.ndarray:
        """A per-rung quantity (J,) at continuous positions (any shape)."""
        j, w = self.bracket(positions)
        upper = np.minimum(j + 1, len(values) - 1)
        return (1.0 - w) * values[j] + w * values[upper]

def effective_log2_rf(latent_bytes: int) -> float:
    """Ladder position of a level with this many latent bytes."""
    return float(np.log2(REFERENCE_LATENT_BYTES / latent_bytes))


def compile_profile(profile: ProfileLike, *, precisions: Sequence[str] = ("float16", "int8"), num_bins: int = 8,
                    min_gain: float = 0.0) -> ProfileModel:
    """Build the ladder and the fidelity bins of D, keeping only levels of `precisions` (and of
    those, only levels whose mean loss is more than `min_gain`, relative, below every cheaper one's)."""
    levels = [level for level in profile.levels if level.precision in precisions]
    if not levels:
        raise ValueError(f"the profile has no level of precision {list(precisions)}")
    num_points = np.asarray(levels[0].num_points, dtype=np.float64)
    for level in levels:
        if len(level.loss) != len(num_points):
            raise ValueError("every profile level must hold the same held-out objects")
    ladder = _pareto_ladder(levels, min_gain=min_gain)
    loss = np.stack([np.asarray(level.loss, dtype=np.float64) for level in ladder])
    edges, members, start, count = _bins(num_points, num_bins)
    bin_of = np.searchsorted(edges, np.log(np.maximum(num_points, 1.0)), side="right")
    bin_mean = np.stack([np.bincount(bin_of, weights=row, minlength=len(count)) / count for row in loss])
    return ProfileModel(
        positions=np.array([effective_log2_rf(level.latent_bytes) for level in ladder]),
        rfs=np.array([level.rf for level in ladder], dtype=np.int64),
        precisions=[level.precision for level in ladder],
        latent_bytes=np.array([level.latent_bytes for level in ladder], dtype=np.float64),
        encode_ms=np.array([level.encode_ms for level in ladder], dtype=np.float64),
        decode_ms=np.array([level.decode_ms for level in ladder], dtype=np.float64),
        loss=loss,
        bin_edges=edges,
        bin_members=members,
        bin_start=start,
        bin_count=count,
        bin_mean_loss=bin_mean,
    )


def _pareto_ladder(levels: list, *, min_gain: float = 0.0) -> list:
    """Levels by latent bytes, most first, without those beaten on both bytes and mean loss: a
    level is beaten by a cheaper one whose mean loss is at most (1 + `min_gain`) times its own."""
    ordered = sorted(levels, key=lambda level: (-level.latent_bytes, float(np.mean(level.loss))))
    kept = []
    for index, level in enumerate(ordered):
        mean_loss = float(np.mean(level.loss))
        cheaper = ordered[index + 1 :]
        beaten = any(float(np.mean(other.loss)) <= mean_loss * (1.0 + min_gain) for other in cheaper)
        same_position = kept and kept[-1].latent_bytes == level.latent_bytes
        if not beaten and not same_position:
            kept.append(level)
    return kept


def _bins(num_points: np.ndarray, num_bins: int):
    """Equal-count bins of log point counts: inner edges, members by bin, start and count."""
    log_points = np.log(np.maximum(num_points, 1.0))
    bins = max(1, min(num_bins, len(log_points) // 4))
    edges = np.unique(np.quantile(log_points, np.linspace(0, 1, bins + 1)[1:-1]))
    bin_of = np.searchsorted(edges, log_points, side="right")
    count = np.bincount(bin_of, minlength=len(edges) + 1)
    while (count == 0).any():
        empty = int(np.flatnonzero(count == 0)[0])
        edges = np.delete(edges, min(empty, len(edges) - 1))
        bin_of = np.searchsorted(edges, log_points, side="right")
        count = np.bincount(bin_of, minlength=len(edges) + 1)
    members = np.argsort(bin_of, kind="stable")
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    return edges, members, start.astype(np.int64), count.astype(np.int64)


_CACHE: dict = {}


def cached_profile_model(profile: ProfileLike, *, precisions: Sequence[str], min_gain: float = 0.0) -> ProfileModel:
    """`compile_profile` once per profile object, precision set and `min_gain` (a profile is read-only)."""
    key = (id(profile), tuple(precisions), float(min_gain))
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is profile:
        return hit[1]
    if len(_CACHE) >= 8:
        _CACHE.clear()
    model = compile_profile(profile, precisions=precisions, min_gain=min_gain)
    _CACHE[key] = (profile, model)
    return model
