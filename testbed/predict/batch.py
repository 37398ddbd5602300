"""Typed input batch of the predictor and confidence networks, and input normalisation.

Units: coefficients in metres, steering wheel angle in radians, gas in [0, 1], yaw rate in
rad/s, speed in m/s. Images are uint8 in [0, 255] or float in [0, 1].
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

CAMERAS = ("front", "left", "right")


class PredictorInputs(NamedTuple):
    """One batch of network inputs.

    Attributes:
        past: [B, P] past-trajectory basis coefficients, P = (degree + 1) * 2, laid out as
            the row-major flattening of [degree + 1, 2] (x, y per basis function).
        can: [B, 2] steering wheel angle [rad], gas pedal position [0, 1].
        imu: [B, 2] yaw rate [rad/s], speed [m/s].
        images: [B, 3, C, H, W] front, left, right cameras; uint8 or float in [0, 1].
    """

    past: torch.Tensor
    can: torch.Tensor
    imu: torch.Tensor
    images: torch.Tensor


def check_inputs(inputs: PredictorInputs, past_dim: int) -> None:
    """Raises ValueError naming the first field whose shape is not as documented."""
    batch = inputs.past.shape[0]
    expected = {"past": (batch, past_dim), "can": (batch, 2), "imu": (batch, 2)}
    for name, shape in expected.items():
        got = tuple(getattr(inputs, name).shape)
        if got != shape:
            raise ValueError(f"PredictorInputs.{name}: expected shape {list(shape)}, got"
                             f" {list(got)}")
    img = inputs.images
    if img.ndim != 5 or img.shape[0] != batch or img.shape[1] != len(CAMERAS):
        raise ValueError(f"PredictorInputs.images: expected shape [{batch}, 3, C, H, W], got"
                         f" {list(img.shape)}")


class Normaliser(nn.Module):
    """Per-feature standardisation (x - mean) / std with statistics kept as buffers.

    Starts as the identity; `fit` sets the statistics from data. Buffers travel with
    state_dict, so a saved model normalises like the one that was trained.
    """

    mean: torch.Tensor
    std: torch.Tensor

    def __init__(self, features: int, min_std: float = 1e-6) -> None:
        super().__init__()
        if features < 1:
            raise ValueError(f"Normaliser.features must be >= 1, got {features}")
        if not min_std > 0.0:
            raise ValueError(f"Normaliser.min_std must be > 0, got {min_std}")
        self.min_std = min_std
        self.register_buffer("mean", torch.zeros(features))
        self.register_buffer("std", torch.ones(features))

    @torch.no_grad()
    def fit(self, data: torch.Tensor) -> Normaliser:
        """Sets mean and std from data [N, F]; returns self."""
        if data.ndim != 2 or data.shape[1] != self.mean.shape[0] or data.shape[0] < 1:
            raise ValueError(f"Normaliser.fit: expected shape [N, {self.mean.shape[0]}],"
                             f" got {list(data.shape)}")
        if not bool(torch.isfinite(data).all()):
            raise ValueError("Normaliser.fit: data must be finite")
        data = data.to(self.mean)
        self.mean.copy_(data.mean(dim=0))
        # A constant feature keeps std min_std, so it maps to 0 instead of inf.
        self.std.copy_(data.std(dim=0, unbiased=False).clamp_min(self.min_std))
        return self

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Standardised x [B, F]."""
        return (x - self.mean) / self.std
