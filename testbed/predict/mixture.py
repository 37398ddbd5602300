"""Gaussian mixture over future-trajectory coefficients, its likelihood and regularisers.

The predictor head emits, per sample, K components over D coefficients (D = (degree + 1) * 2
for a 2-D trajectory basis):
    raw_weights [B, K]  unconstrained; positive weights w = softplus(raw) (never exactly 0)
    means       [B, K, D]
    log_std     [B, K, D]

Weight choice: the paper regularises L2 (sum_i w_i - 1) and the L0.5 "norm" of the weights,
which only makes sense for weights that are not already normalised (with a softmax the
first term is identically zero). So the head outputs positive, unnormalised weights
(softplus), the mixture normalises them internally (Categorical(probs=w) divides by the
sum), and both weight regularisers act on the positive weights before normalisation.

Standard deviations are exp(log_std) clamped to [STD_FLOOR, STD_CEIL] metres: the floor
keeps log_prob finite when the head drives a component onto a training target, the
ceiling keeps exp() from overflowing. Clamping stops the gradient outside the range.

The floor is 0.1 m, not a numerical epsilon: about 40 % of our samples are a car standing
still, whose future coefficients are exactly zero. With a floor of 1 mm each of those
samples could lower the NLL by up to D log(1000) ~ 69 nats just by shrinking its standard
deviations, and training spent itself on that instead of the means of the moving cases
(validation L2 at 3 s: 2.30 m with a 1 mm floor, 1.72 m with 5 cm, same budget, no
images). 0.1 m per coefficient is below anything the co-pilot needs to resolve.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import distributions as td
from torch.nn import functional

STD_FLOOR = 0.1  # m
STD_CEIL = 1e3  # m
_WEIGHT_FLOOR = 1e-12  # keeps sqrt differentiable and probs strictly positive


def positive_weights(raw_weights: torch.Tensor) -> torch.Tensor:
    """Positive, unnormalised mixture weights [B, K] from the head's raw outputs."""
    return functional.softplus(raw_weights) + _WEIGHT_FLOOR


def component_std(log_std: torch.Tensor) -> torch.Tensor:
    """Standard deviations exp(log_std) clamped to [STD_FLOOR, STD_CEIL]."""
    return torch.exp(log_std.clamp(math.log(STD_FLOOR), math.log(STD_CEIL)))


def _check(raw_weights: torch.Tensor, means: torch.Tensor, log_std: torch.Tensor) -> None:
    if raw_weights.ndim != 2 or means.ndim != 3 or means.shape[:2] != raw_weights.shape:
        raise ValueError(f"expected raw_weights [B, K] and means [B, K, D], got "
                         f"{tuple(raw_weights.shape)} and {tuple(means.shape)}")
    if log_std.shape != means.shape:
        raise ValueError(f"log_std {tuple(log_std.shape)} must match means"
                         f" {tuple(means.shape)}")


def gmm(raw_weights: torch.Tensor, means: torch.Tensor,
        log_std: torch.Tensor) -> td.MixtureSameFamily:
    """The head's output as a distribution over coefficient vectors.

    Args:
        raw_weights: [B, K] unconstrained weight outputs (see module docstring).
        means: [B, K, D] component means.
        log_std: [B, K, D] component log standard deviations (diagonal covariance).

    Returns:
        Batch of B mixtures with event shape [D].
    """
    _check(raw_weights, means, log_std)
    mix = td.Categorical(probs=positive_weights(raw_weights))  # normalises over K
    comp = td.Independent(td.Normal(means, component_std(log_std)), 1)  # event [D]
    return td.MixtureSameFamily(mix, comp)


def gmm_nll(raw_weights: torch.Tensor, means: torch.Tensor, log_std: torch.Tensor,
            target: torch.Tensor) -> torch.Tensor:
    """Negative log-likelihood [B] of target coefficients [B, D] under the mixture."""
    if target.shape != (means.shape[0], means.shape[2]):
        raise ValueError(f"target: expected shape [B, D] = "
                         f"[{means.shape[0]}, {means.shape[2]}], got {tuple(target.shape)}")
    return -gmm(raw_weights, means, log_std).log_prob(target)


def mixture_moments(raw_weights: torch.Tensor, means: torch.Tensor,
                    log_std: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Analytic mean [B, D] and full covariance [B, D, D] of the mixture."""
    _check(raw_weights, means, log_std)
    w = positive_weights(raw_weights)
    w = w / w.sum(dim=-1, keepdim=True)  # [B, K]
    mean = torch.einsum("bk,bkd->bd", w, means)  # [B, D]
    dev = means - mean[:, None, :]  # [B, K, D]
    var = component_std(log_std) ** 2  # [B, K, D]
    cov = torch.einsum("bk,bkd,bke->bde", w, dev, dev)  # between-component spread
    cov = cov + torch.diag_embed(torch.einsum("bk,bkd->bd", w, var))  # within-component
    return mean, cov


def weight_sum_penalty(raw_weights: torch.Tensor) -> torch.Tensor:
    """L2 penalty (sum_k w_k - 1)^2 [B] on the positive, unnormalised weights."""
    return (positive_weights(raw_weights).sum(dim=-1) - 1.0) ** 2


def weight_sparsity_penalty(raw_weights: torch.Tensor) -> torch.Tensor:
    """L0.5 "norm" sum_k sqrt(w_k) [B] of the positive weights: favours few components."""
    return positive_weights(raw_weights).sqrt().sum(dim=-1)


def std_penalty(log_std: torch.Tensor, desired_std: float) -> torch.Tensor:
    """L2 penalty sum_{k,d} (sigma_kd - desired)^2 [B] pulling the stds to a desired value."""
    if not desired_std > 0.0:
        raise ValueError(f"desired_std must be > 0, got {desired_std}")
    return ((component_std(log_std) - desired_std) ** 2).sum(dim=(-2, -1))


@dataclass(frozen=True, slots=True)
class GmmLossWeights:
    """Weights of the regularisers added to the NLL, and the desired std [m].

    Defaults are placeholders to be tuned on validation data; the paper gives no values.
    """

    weight_sum: float = 1.0
    weight_sparsity: float = 0.01
    std: float = 0.01
    desired_std_m: float = 1.0

    def __post_init__(self) -> None:
        for name in ("weight_sum", "weight_sparsity", "std"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"GmmLossWeights.{name} must be >= 0, got"
                                 f" {getattr(self, name)}")
        if not self.desired_std_m > 0.0:
            raise ValueError(f"GmmLossWeights.desired_std_m must be > 0, got"
                             f" {self.desired_std_m}")


def gmm_loss(raw_weights: torch.Tensor, means: torch.Tensor, log_std: torch.Tensor,
             target: torch.Tensor, weights: GmmLossWeights) -> torch.Tensor:
    """Per-sample training loss [B]: NLL plus the paper's three regularisers."""
    return (gmm_nll(raw_weights, means, log_std, target)
            + weights.weight_sum * weight_sum_penalty(raw_weights)
            + weights.weight_sparsity * weight_sparsity_penalty(raw_weights)
            + weights.std * std_penalty(log_std, weights.desired_std_m))
