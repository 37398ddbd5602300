"""Mixture-of-experts arbiter: per horizon, trust the expert with the lowest estimated error.

The confidence estimator gives, for each expert, the coefficients of a second-order
polynomial in the horizon t [s]: error(t) = c0 + c1 t + c2 t^2, an expected L2 error in
metres, clipped at 0 (an error cannot be negative). The arbiter picks the expert with the
lowest estimate at each horizon and flags the horizon as uncertain when even that estimate
is at or above a threshold (2.54 m in the paper).

A NaN estimate is treated as +inf: it is never chosen over a finite one. If every estimate
at a horizon is NaN, expert 0 is reported, its estimate is +inf and the horizon is
uncertain. Ties go to the lowest expert index (numpy's argmin), so results are
deterministic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

UNCERTAIN_THRESHOLD_M = 2.54  # the paper's "uncertain" error level at any horizon


@dataclass(frozen=True, slots=True)
class ArbiterChoice:
    """Per-horizon choice among experts.

    Attributes:
        expert_index: [..., H] index of the chosen expert.
        estimate_m: [..., H] chosen (lowest) estimated error in metres; +inf if all NaN.
        uncertain: [..., H] True where estimate_m >= the threshold.
    """

    expert_index: IntArray
    estimate_m: FloatArray
    uncertain: BoolArray

    def __post_init__(self) -> None:
        shape = self.expert_index.shape
        if self.estimate_m.shape != shape or self.uncertain.shape != shape:
            raise ValueError(f"ArbiterChoice fields must share a shape, got {shape}, "
                             f"{self.estimate_m.shape}, {self.uncertain.shape}")
        for arr in (self.expert_index, self.estimate_m, self.uncertain):
            arr.setflags(write=False)


def error_curves(coeffs: npt.ArrayLike, horizons_s: npt.ArrayLike) -> FloatArray:
    """Estimated errors of each expert at each horizon.

    Args:
        coeffs: [E, 3] or [B, E, 3] polynomial coefficients (c0, c1, c2) per expert.
        horizons_s: [H] horizons in seconds.

    Returns:
        [H, E] or [B, H, E] errors in metres, clipped at >= 0; NaN where a coefficient is NaN.
    """
    c = np.asarray(coeffs, dtype=np.float64)
    t = np.asarray(horizons_s, dtype=np.float64)
    if c.ndim not in (2, 3) or c.shape[-1] != 3:
        raise ValueError(f"coeffs: expected shape [E, 3] or [B, E, 3], got {c.shape}")
    if t.ndim != 1 or not np.all(np.isfinite(t)):
        raise ValueError(f"horizons_s: expected finite values of shape [H], got {t.shape}")
    powers = np.stack([np.ones_like(t), t, t**2], axis=-1)  # [H, 3]
    err = np.einsum("hp,...ep->...he", powers, c)  # [..., H, E]
    return np.maximum(err, 0.0)  # np.maximum keeps NaN


def choose_experts(coeffs: npt.ArrayLike, horizons_s: npt.ArrayLike,
                   threshold_m: float = UNCERTAIN_THRESHOLD_M) -> ArbiterChoice:
    """Best expert per horizon from the estimated error curves.

    Args:
        coeffs: [E, 3] or [B, E, 3] error-curve coefficients.
        horizons_s: [H] horizons in seconds.
        threshold_m: error at or above which a horizon is flagged uncertain.

    Returns:
        The choice, with fields shaped [H] or [B, H].
    """
    return choose_from_errors(error_curves(coeffs, horizons_s), threshold_m)


def choose_from_errors(errors: npt.ArrayLike, threshold_m: float = UNCERTAIN_THRESHOLD_M
                       ) -> ArbiterChoice:
    """Best expert per horizon from estimated errors [H, E] or [B, H, E] (as
    :func:`error_curves` gives them)."""
    if not threshold_m > 0.0:
        raise ValueError(f"threshold_m must be > 0, got {threshold_m}")
    err = np.asarray(errors, dtype=np.float64)
    nan = np.isnan(err)
    if nan.any():
        err = np.where(nan, np.inf, err)
    index = np.argmin(err, axis=-1).astype(np.int64, copy=False)  # ties: the lowest index
    best = err.min(axis=-1)  # the value at index, exactly
    return ArbiterChoice(expert_index=index, estimate_m=best, uncertain=best >= threshold_m)


def combine_trajectories(expert_xy: npt.ArrayLike, choice: ArbiterChoice) -> FloatArray:
    """Mixture-of-experts trajectory: at each horizon, the chosen expert's position.

    Args:
        expert_xy: [E, H, 2] or [B, E, H, 2] each expert's positions at the horizons.
        choice: from choose_experts with matching leading shape ([H] or [B, H]).

    Returns:
        [H, 2] or [B, H, 2] positions in metres.
    """
    xy = np.asarray(expert_xy, dtype=np.float64)
    idx = choice.expert_index  # [..., H]
    if xy.ndim != idx.ndim + 2 or xy.shape[-1] != 2 or xy.shape[-2] != idx.shape[-1] \
            or xy.shape[:-3] != idx.shape[:-1]:
        raise ValueError(f"expert_xy {xy.shape} does not match the choice's shape"
                         f" {idx.shape} (expected [..., E, H, 2])")
    if np.any(idx >= xy.shape[-3]):
        raise ValueError(f"choice names expert {int(idx.max())} but only"
                         f" {xy.shape[-3]} trajectories were given")
    gather = np.broadcast_to(idx[..., None, :, None], (*idx.shape[:-1], 1, idx.shape[-1], 2))
    return np.take_along_axis(xy, gather, axis=-3)[..., 0, :, :]
