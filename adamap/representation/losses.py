"""Reconstruction losses and metrics: Chamfer (CD-L1), EMD and F-score.

Conventions: CD-L1 = (mean over a of the distance to the nearest b + the same the
other way) / 2, distances not squared; EMD = mean matched distance of an exact one-to-one
assignment; F-score at tau from unsquared nearest-neighbour distances.
"""

from __future__ import annotations

from concurrent.futures import Executor

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree


def _nearest(a: torch.Tensor, b: torch.Tensor, *, search: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Indices (B, N) into b of each a's nearest point and (B, M) into a of each b's nearest."""
    with torch.no_grad():
        if search == "cdist":
            return torch.cdist(a, b).min(dim=2).indices, torch.cdist(b, a).min(dim=2).indices
        if search == "kdtree":
            a_np, b_np = a.detach().cpu().numpy(), b.detach().cpu().numpy()
            a_to_b = np.stack([cKDTree(b_np[i]).query(a_np[i])[1] for i in range(len(a_np))])
            b_to_a = np.stack([cKDTree(a_np[i]).query(b_np[i])[1] for i in range(len(a_np))])
            return torch.as_tensor(a_to_b, device=a.device), torch.as_tensor(b_to_a, device=a.device)
    raise ValueError(f"unknown nearest-neighbour search {search!r} (cdist or kdtree)")


def _gather(points: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    return torch.gather(points, 1, index.unsqueeze(-1).expand(-1, -1, points.shape[-1]))


def chamfer_l1(a: torch.Tensor, b: torch.Tensor, *, search: str = "cdist") -> torch.Tensor:
    """CD-L1 per cloud (B,) between a (B, N, 3) and b (B, M, 3), differentiable in both.

    The nearest neighbours are found without gradient, by `torch.cdist` (search="cdist") or a
    scipy KD-tree (search="kdtree", the same neighbours, about 4x faster here for 32 x 1024
    points); the distances to them are recomputed with gradient, which gives the Chamfer
    gradient without keeping the B x N x M distance matrix for the backward pass.
    """
    a_to_b, b_to_a = _nearest(a, b, search=search)
    forward = (a - _gather(b, a_to_b)).norm(dim=-1).mean(dim=1)
    backward = (b - _gather(a, b_to_a)).norm(dim=-1).mean(dim=1)
    return (forward + backward) / 2


def emd_train(a: torch.Tensor, b: torch.Tensor, *, points: int = 256, rng: np.random.Generator, pool: Executor | None = None) -> torch.Tensor:
    """EMD per cloud (B,) on a random `points`-point subsample of each, exact assignment.

    The assignment is solved by `linear_sum_assignment` on the subsample, one cloud after the
    other or, given a thread `pool`, side by side (scipy lets go of the GIL while it solves); the
    gradient flows through the matched pairs' distances.
    """
    batch, count_a, _ = a.shape
    take = min(points, count_a, b.shape[1])
    index_a = torch.as_tensor(np.stack([rng.choice(count_a, take, replace=False) for _ in range(batch)]), device=a.device)
    index_b = torch.as_tensor(np.stack([rng.choice(b.shape[1], take, replace=False) for _ in range(batch)]), device=a.device)
    sub_a, sub_b = _gather(a, index_a), _gather(b, index_b)
    with torch.no_grad():
        cost = torch.cdist(sub_a, sub_b).cpu().numpy()
    match = np.stack(list((pool.map if pool is not None else map)(_assignment, cost)))
    matched = _gather(sub_b, torch.as_tensor(match, device=a.device))
    return (sub_a - matched).norm(dim=-1).mean(dim=1)


def _assignment(cost: np.ndarray) -> np.ndarray:
    """The column matched to each row of a square cost matrix (exact, `linear_sum_assignment`)."""
    return linear_sum_assignment(cost)[1]


def emd_exact(a: np.ndarray, b: np.ndarray, *, points: int | None = None, rng: np.random.Generator | None = None) -> float:
    """Exact EMD (mean matched distance) between two clouds of equal size (N, 3).

    `points` given: the exact EMD of random `points`-point subsamples of each (seeded by `rng`).
    On all 1024 points of a poor reconstruction the assignment took 2 to 24 s per object here.
    """
    if len(a) != len(b):
        raise ValueError(f"EMD needs equal sizes, got {len(a)} and {len(b)}")
    if points is not None and points < len(a):
        rng = rng or np.random.default_rng(0)
        a = a[rng.choice(len(a), points, replace=False)]
        b = b[rng.choice(len(b), points, replace=False)]
    cost = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    rows, cols = linear_sum_assignment(cost)
    return float(cost[rows, cols].mean())


def nearest_distances(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unsquared distances (N,) from each a to its nearest b, and (M,) from each b to a."""
    return cKDTree(b).query(a)[0], cKDTree(a).query(b)[0]


def cd_l1(a: np.ndarray, b: np.ndarray) -> float:
    """CD-L1 in the clouds' units between a (N, 3) and b (M, 3)."""
    d_ab, d_ba = nearest_distances(a, b)
    return float((d_ab.mean() + d_ba.mean()) / 2)


def f_score(a: np.ndarray, b: np.ndarray, *, tau: float) -> float:
    """F-score at distance `tau` of reconstruction b against reference a."""
    d_ab, d_ba = nearest_distances(a, b)
    recall, precision = float((d_ab < tau).mean()), float((d_ba < tau).mean())
    return 0.0 if recall + precision == 0 else 2 * recall * precision / (recall + precision)


def kl_divergence(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL(q(z|x) || N(0, I)) per sample (B,), summed over the latent dimensions."""
    return -0.5 * (1 + logvar - mu.pow(2) - logvar.exp()).sum(dim=1)
