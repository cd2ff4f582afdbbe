"""Chamfer, EMD and F-score against brute-force references."""

import itertools

import numpy as np
import pytest
import torch
from scipy.optimize import linear_sum_assignment

from adamap.representation.losses import cd_l1, chamfer_l1, emd_exact, emd_train, f_score, kl_divergence


def _brute_cd(a, b):
    d = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1))
    return (d.min(1).mean() + d.min(0).mean()) / 2


@pytest.mark.parametrize("search", ["cdist", "kdtree"])
def test_chamfer_matches_brute_force(search):
    rng = np.random.default_rng(0)
    a = rng.normal(size=(3, 50, 3)).astype(np.float32)
    b = rng.normal(size=(3, 70, 3)).astype(np.float32)
    got = chamfer_l1(torch.from_numpy(a), torch.from_numpy(b), search=search).numpy()
    np.testing.assert_allclose(got, [_brute_cd(a[i], b[i]) for i in range(3)], rtol=1e-5)
    np.testing.assert_allclose([cd_l1(a[i], b[i]) for i in range(3)], got, rtol=1e-5)


def test_chamfer_gradient_matches_autograd_through_full_distance_matrix():
    torch.manual_seed(0)
    a = torch.randn(2, 40, 3, requires_grad=True)
    b = torch.randn(2, 30, 3)
    chamfer_l1(a, b).sum().backward()
    fast = a.grad.clone()
    a.grad = None
    d = torch.cdist(a, b)
    ((d.min(2).values.mean(1) + d.min(1).values.mean(1)) / 2).sum().backward()
    assert torch.allclose(fast, a.grad, atol=1e-5)


def test_chamfer_of_identical_clouds_is_zero():
    a = torch.randn(1, 20, 3)
    assert float(chamfer_l1(a, a.clone())) == pytest.approx(0.0, abs=1e-6)


def test_emd_exact_matches_all_permutations():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(6, 3)), rng.normal(size=(6, 3))
    best = min(np.linalg.norm(a - b[list(p)], axis=1).mean() for p in itertools.permutations(range(6)))
    assert emd_exact(a, b) == pytest.approx(best)


def test_training_emd_on_all_points_equals_the_exact_assignment_and_has_gradients():
    rng = np.random.default_rng(2)
    a = torch.from_numpy(rng.normal(size=(2, 64, 3)).astype(np.float32)).requires_grad_(True)
    b = torch.from_numpy(rng.normal(size=(2, 64, 3)).astype(np.float32))
    got = emd_train(a, b, points=64, rng=rng)
    expected = [emd_exact(a[i].detach().numpy().astype(np.float64), b[i].numpy().astype(np.float64)) for i in range(2)]
    np.testing.assert_allclose(got.detach().numpy(), expected, rtol=1e-5)
    got.sum().backward()
    assert a.grad is not None and torch.isfinite(a.grad).all() and a.grad.abs().sum() > 0


def test_training_emd_subsample_is_an_assignment_of_the_subsample():
    rng = np.random.default_rng(3)
    a = torch.from_numpy(rng.normal(size=(1, 200, 3)).astype(np.float32))
    b = a.clone()
    assert float(emd_train(a, b, points=200, rng=rng)) == pytest.approx(0.0, abs=1e-6)
    assert float(emd_train(a, b, points=32, rng=rng)) > 0


def test_emd_refuses_unequal_sizes():
    with pytest.raises(ValueError):
        emd_exact(np.zeros((3, 3)), np.zeros((4, 3)))


def test_f_score():
    a = np.array([[0.0, 0, 0], [1, 0, 0]])
    assert f_score(a, a + 0.01, tau=0.05) == pytest.approx(1.0)
    assert f_score(a, a + 1.0, tau=0.05) == 0.0
    b = np.array([[0.0, 0, 0], [5, 0, 0]])
    assert f_score(a, b, tau=0.05) == pytest.approx(0.5)


def test_kl_is_zero_for_the_prior_and_positive_otherwise():
    zeros = torch.zeros(2, 8)
    assert torch.allclose(kl_divergence(zeros, zeros), torch.zeros(2))
    assert (kl_divergence(torch.ones(2, 8), zeros) > 0).all()


def test_training_emd_solved_in_a_thread_pool_equals_one_by_one():
    from concurrent.futures import ThreadPoolExecutor

    a = torch.from_numpy(np.random.default_rng(4).normal(size=(6, 80, 3)).astype(np.float32))
    b = torch.from_numpy(np.random.default_rng(5).normal(size=(6, 80, 3)).astype(np.float32))
    alone = emd_train(a, b, points=48, rng=np.random.default_rng(6))
    with ThreadPoolExecutor(3) as pool:
        shared = emd_train(a, b, points=48, rng=np.random.default_rng(6), pool=pool)
    assert torch.equal(alone, shared) and float(alone.min()) > 0
