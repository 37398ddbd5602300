"""Uncertainty-aware trajectory prediction (Huang et al., ICRA 2019): data-independent parts.

The only package of the testbed that imports torch (for the mixture head).
"""

from testbed.predict.arbiter import (
    UNCERTAIN_THRESHOLD_M,
    ArbiterChoice,
    choose_experts,
    choose_from_errors,
    combine_trajectories,
    error_curves,
)
from testbed.predict.basis import PolynomialBasis
from testbed.predict.batch import Normaliser, PredictorInputs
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
from testbed.predict.networks import (
    ALL_CHILDREN,
    BlockDropout,
    Child,
    ChildMLP,
    ConfidenceEstimator,
    ImageChild,
    NetworkConfig,
    VariationalPredictor,
    confidence_loss,
    error_polynomial,
    fit_error_polynomial,
)
from testbed.predict.odometry import OdometryExpert, ctrv_headings, ctrv_positions

__all__ = [
    "ALL_CHILDREN",
    "STD_CEIL",
    "STD_FLOOR",
    "UNCERTAIN_THRESHOLD_M",
    "ArbiterChoice",
    "BlockDropout",
    "Child",
    "ChildMLP",
    "ConfidenceEstimator",
    "GmmLossWeights",
    "ImageChild",
    "NetworkConfig",
    "Normaliser",
    "OdometryExpert",
    "PolynomialBasis",
    "PredictorInputs",
    "VariationalPredictor",
    "choose_experts",
    "choose_from_errors",
    "combine_trajectories",
    "component_std",
    "confidence_loss",
    "ctrv_headings",
    "ctrv_positions",
    "error_curves",
    "error_polynomial",
    "fit_error_polynomial",
    "gmm",
    "gmm_loss",
    "gmm_nll",
    "mixture_moments",
    "positive_weights",
    "std_penalty",
    "weight_sparsity_penalty",
    "weight_sum_penalty",
]
