"""Uncertainty-aware trajectory prediction (Huang et al., ICRA 2019): data-independent parts.

The only package of the testbed that imports torch (for the mixture head).
"""

from testbed.predict.arbiter import (
    UNCERTAIN_THRESHOLD_M,
    ArbiterChoice,
    choose_experts,
    combine_trajectories,
    error_curves,
)
from testbed.predict.basis import PolynomialBasis
from testbed.predict.mixture import (
    STD_CEIL,
    STD_FLOOR,
    GmmLossWeights,
    component_std,
    gmm,
    gmm_loss,
    gmm_nll,
    mixture_moments,
    positive_weights,
    std_penalty,
    weight_sparsity_penalty,
    weight_sum_penalty,
)
from testbed.predict.odometry import OdometryExpert, ctrv_headings, ctrv_positions

__all__ = [
    "STD_CEIL",
    "STD_FLOOR",
    "UNCERTAIN_THRESHOLD_M",
    "ArbiterChoice",
    "GmmLossWeights",
    "OdometryExpert",
    "PolynomialBasis",
    "choose_experts",
    "combine_trajectories",
    "component_std",
    "ctrv_headings",
    "ctrv_positions",
    "error_curves",
    "gmm",
    "gmm_loss",
    "gmm_nll",
    "mixture_moments",
    "positive_weights",
    "std_penalty",
    "weight_sparsity_penalty",
    "weight_sum_penalty",
]
