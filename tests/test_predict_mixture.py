"""Known-answer and Monte-Carlo tests for the GMM head's distribution and regularisers."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from testbed.predict import mixture as mx


def _softplus(x: np.ndarray) -> np.ndarray:
    return np.log1p(np.exp(x))


def _numpy_nll(raw: np.ndarray, means: np.ndarray, log_std: np.ndarray,
               target: np.ndarray) -> np.ndarray:
    # The paper's LP_i(c) = 1/2 sum_d [-log(2 pi s^2) - (c - mu)^2 / s^2], NLL = -log sum w LP.
    w = _softplus(raw)
    w = w / w.sum(axis=-1, keepdims=True)  # [B, K]
    s = np.exp(log_std)
    lp = 0.5 * np.sum(-np.log(2 * np.pi * s**2) - (target[:, None, :] - means) ** 2 / s**2,
                      axis=-1)  # [B, K]
    a = np.log(w) + lp
    top = a.max(axis=-1, keepdims=True)
    return -(top[:, 0] + np.log(np.exp(a - top).sum(axis=-1)))


def _random_params(rng: np.random.Generator, b: int, k: int,
                   d: int) -> tuple[np.ndarray, ...]:
    return (rng.normal(size=(b, k)), rng.normal(scale=3.0, size=(b, k, d)),
            rng.normal(scale=0.5, size=(b, k, d)), rng.normal(scale=3.0, size=(b, d)))


@pytest.mark.parametrize("k", [1, 3])
def test_nll_matches_closed_form(k: int) -> None:
    params = _random_params(np.random.default_rng(k), b=8, k=k, d=6)
    expected = _numpy_nll(*params)
    got = mx.gmm_nll(*(torch.from_numpy(p) for p in params))
    assert got.shape == (8,)
    np.testing.assert_allclose(got.numpy(), expected, atol=1e-6, rtol=0)


def test_single_component_is_a_diagonal_gaussian() -> None:
    mu, sigma, c = np.array([[[1.0, -2.0]]]), np.array([[[0.5, 2.0]]]), np.array([[0.0, 1.0]])
    nll = mx.gmm_nll(torch.zeros(1, 1, dtype=torch.float64), torch.from_numpy(mu),
                     torch.from_numpy(np.log(sigma)), torch.from_numpy(c))
    z2 = ((c - mu[0]) / sigma[0]) ** 2
    by_hand = 0.5 * np.sum(z2 + np.log(2 * np.pi * sigma[0] ** 2))
    assert float(nll[0]) == pytest.approx(by_hand, abs=1e-12)


def test_sampling_matches_analytic_moments() -> None:
    torch.manual_seed(0)
    raw = torch.tensor([[0.3, -1.0, 1.5]], dtype=torch.float64)
    means = torch.tensor([[[0.0, 1.0], [4.0, -2.0], [-3.0, 0.5]]], dtype=torch.float64)
    log_std = torch.log(torch.tensor([[[0.5, 1.0], [1.5, 0.3], [0.8, 2.0]]],
                                     dtype=torch.float64))
    n = 200_000
    samples = mx.gmm(raw, means, log_std).sample((n,))[:, 0, :].numpy()  # [N, D]
    mean, cov = (m[0].numpy() for m in mx.mixture_moments(raw, means, log_std))
    # Standard error of the sample mean is sqrt(var / n); of a sample (co)variance entry
    # it is sqrt(Var[(x - mu)(y - mu)] / n), estimated from the samples themselves.
    dev = samples - mean
    se_mean = np.sqrt(np.diag(cov) / n)
    assert np.all(np.abs(samples.mean(axis=0) - mean) < 4 * se_mean)
    prods = dev[:, :, None] * dev[:, None, :]  # [N, D, D]
    se_cov = prods.std(axis=0) / math.sqrt(n)
    assert np.all(np.abs(prods.mean(axis=0) - cov) < 4 * se_cov)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_log_prob_finite_for_extreme_inputs(dtype: torch.dtype) -> None:
    raw = torch.tensor([[-200.0, 50.0, 0.0]], dtype=dtype)
    means = torch.tensor([[[1e6, -1e6], [0.0, 0.0], [-1e6, 3.0]]], dtype=dtype)
    log_std = torch.tensor([[[-50.0, 50.0], [-1e3, -1e3], [1e3, 0.0]]], dtype=dtype,
                           requires_grad=True)
    for target in ([[0.0, 0.0]], [[1e6, -1e6]], [[-3e5, 7e5]]):
        nll = mx.gmm_nll(raw, means, log_std, torch.tensor(target, dtype=dtype))
        assert torch.isfinite(nll).all()
        (grad,) = torch.autograd.grad(nll.sum(), log_std)
        assert torch.isfinite(grad).all()
    std = mx.component_std(log_std.detach())
    assert float(std.min()) == pytest.approx(mx.STD_FLOOR, rel=1e-5)
    assert float(std.max()) == pytest.approx(mx.STD_CEIL, rel=1e-5)


def test_weights_are_normalised_inside_the_mixture() -> None:
    raw = torch.tensor([[0.0, 2.0]], dtype=torch.float64)
    probs = mx.gmm(raw, torch.zeros(1, 2, 3, dtype=torch.float64),
                   torch.zeros(1, 2, 3, dtype=torch.float64)).mixture_distribution.probs
    w = _softplus(np.array([0.0, 2.0]))
    np.testing.assert_allclose(probs[0].numpy(), w / w.sum(), atol=1e-12)
    # Scaling the positive weights leaves the distribution alone but not the penalty.
    assert float(mx.weight_sum_penalty(raw)[0]) == pytest.approx((w.sum() - 1.0) ** 2)


def test_regularisers_known_answers() -> None:
    raw = torch.tensor([[0.0, 1.0, -1.0]], dtype=torch.float64)
    w = _softplus(np.array([0.0, 1.0, -1.0]))
    assert float(mx.weight_sum_penalty(raw)[0]) == pytest.approx((w.sum() - 1) ** 2)
    assert float(mx.weight_sparsity_penalty(raw)[0]) == pytest.approx(np.sqrt(w).sum())
    log_std = torch.log(torch.tensor([[[0.5, 2.0], [1.0, 1.0], [3.0, 0.1]]],
                                     dtype=torch.float64))
    expected = (0.5**2 + 1.0**2 + 0 + 0 + 2.0**2 + 0.9**2)
    assert float(mx.std_penalty(log_std, 1.0)[0]) == pytest.approx(expected)
    with pytest.raises(ValueError, match="desired_std"):
        mx.std_penalty(log_std, 0.0)


def test_sparsity_penalty_prefers_one_component_at_equal_total_weight() -> None:
    one_hot = torch.tensor([[30.0, -30.0, -30.0]])  # positive weights ~ [30, 0, 0]
    spread = torch.full((1, 3), float(np.log(np.expm1(10.0))))  # ~ [10, 10, 10]
    assert mx.weight_sparsity_penalty(one_hot) < mx.weight_sparsity_penalty(spread)


def test_combined_loss_and_gradients() -> None:
    params = [torch.from_numpy(p).requires_grad_(i < 3)
              for i, p in enumerate(_random_params(np.random.default_rng(5), 4, 3, 6))]
    cfg = mx.GmmLossWeights(weight_sum=1.0, weight_sparsity=0.1, std=0.2, desired_std_m=0.5)
    loss = mx.gmm_loss(*params, cfg)
    by_parts = (mx.gmm_nll(*params) + mx.weight_sum_penalty(params[0])
                + 0.1 * mx.weight_sparsity_penalty(params[0])
                + 0.2 * mx.std_penalty(params[2], 0.5))
    torch.testing.assert_close(loss, by_parts)
    loss.mean().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in params[:3])
    with pytest.raises(ValueError, match=r"GmmLossWeights\.std"):
        mx.GmmLossWeights(std=-1.0)


def test_shape_errors() -> None:
    with pytest.raises(ValueError, match="raw_weights"):
        mx.gmm(torch.zeros(2, 3), torch.zeros(2, 4, 5), torch.zeros(2, 4, 5))
    with pytest.raises(ValueError, match="log_std"):
        mx.gmm(torch.zeros(2, 3), torch.zeros(2, 3, 5), torch.zeros(2, 3, 4))
    with pytest.raises(ValueError, match="target"):
        mx.gmm_nll(torch.zeros(2, 3), torch.zeros(2, 3, 5), torch.zeros(2, 3, 5),
                   torch.zeros(2, 4))
