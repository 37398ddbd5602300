"""Torch modules of the variational predictor and the confidence estimator (paper Sec. III).

Both networks share one architecture: a child network per input (past dynamics, CAN, IMU,
cameras), block dropout at the concatenation of the child outputs, and a fully connected
trunk (100, 100, 100, 50). Only the head differs:
    VariationalPredictor  -> GMM over future coefficients (raw_weights, means, log_std)
    ConfidenceEstimator   -> per expert, coefficients (c0, c1, c2) of error(t) = c0 + c1 t + c2 t^2

An ablated child ("w/o X" in Table I) is not built; its slot in the concatenation is
filled with zeros, so every variant has the same trunk shape.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import torch
from torch import distributions as td
from torch import nn

from testbed.predict.batch import CAMERAS, Normaliser, PredictorInputs, check_inputs
from testbed.predict.mixture import gmm


class Child(StrEnum):
    """Input child networks, in concatenation order."""

    PAST = "past"
    CAN = "can"
    IMU = "imu"
    IMAGE = "image"


ALL_CHILDREN = (Child.PAST, Child.CAN, Child.IMU, Child.IMAGE)


@dataclass(frozen=True, slots=True)
class NetworkConfig:
    """Architecture shared by the predictor and the confidence estimator.

    Attributes:
        past_dim: P, number of past-trajectory coefficients ((degree + 1) * 2).
        child_width: width of both hidden layers of each fully connected child.
        child_dropout: dropout rate inside the fully connected children.
        image_channels: output channels of the image child's stride-2 conv layers.
        image_features: features per camera after pooling (3 cameras are concatenated).
        block_dropout: probability of dropping a whole child output in training.
        trunk_widths: hidden widths of the trunk.
        trunk_dropout: dropout rate after each trunk layer.
        children: enabled children (strings or Child); the others are ablated.
    """

    past_dim: int = 6
    child_width: int = 10
    child_dropout: float = 0.05
    image_channels: tuple[int, ...] = (16, 32, 32)
    image_features: int = 16
    block_dropout: float = 0.1
    trunk_widths: tuple[int, ...] = (100, 100, 100, 50)
    trunk_dropout: float = 0.05
    children: tuple[Child | str, ...] = ALL_CHILDREN

    def __post_init__(self) -> None:
        for name in ("past_dim", "child_width", "image_features"):
            if getattr(self, name) < 1:
                raise ValueError(f"NetworkConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("child_dropout", "block_dropout", "trunk_dropout"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"NetworkConfig.{name} must be in [0, 1], got"
                                 f" {getattr(self, name)}")
        if not self.image_channels or not self.trunk_widths \
                or min(self.image_channels + self.trunk_widths) < 1:
            raise ValueError("NetworkConfig.image_channels and trunk_widths must be non-empty"
                             " and positive")
        children = tuple(Child(c) for c in self.children)  # raises on an unknown name
        if not children or len(set(children)) != len(children):
            raise ValueError(f"NetworkConfig.children must be non-empty and unique, got"
                             f" {self.children}")
        object.__setattr__(self, "children", children)

    def width(self, child: Child) -> int:
        """Width of a child's output in the concatenation."""
        return self.image_features * len(CAMERAS) if child is Child.IMAGE else self.child_width


class ChildMLP(nn.Module):
    """Fully connected child: 2 hidden layers, each Linear -> BatchNorm -> ReLU -> Dropout."""

    def __init__(self, in_features: int, width: int = 10, dropout: float = 0.05) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        for fan_in in (in_features, width):
            layers += [nn.Linear(fan_in, width), nn.BatchNorm1d(width), nn.ReLU(),
                       nn.Dropout(dropout)]
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Features [B, width] of x [B, in_features]."""
        return self.net(x)


class ImageChild(nn.Module):
    """Small CNN from scratch, weights shared across cameras, per-camera outputs concatenated."""

    def __init__(self, channels: tuple[int, ...] = (16, 32, 32), features: int = 16,
                 in_channels: int = 3) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        for c_in, c_out in zip((in_channels, *channels[:-1]), channels, strict=True):
            layers += [nn.Conv2d(c_in, c_out, kernel_size=3, stride=2, padding=1),
                       nn.BatchNorm2d(c_out), nn.ReLU()]
        self.conv = nn.Sequential(*layers)
        self.proj = nn.Linear(channels[-1], features)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """Features [B, N * features] of images [B, N, C, H, W] (uint8 or float in [0, 1])."""
        if images.dtype == torch.uint8:
            images = images.float() / 255.0
        b, n = images.shape[0], images.shape[1]
        x = self.conv(images.flatten(0, 1))  # [B * N, C', H', W']
        x = self.proj(x.mean(dim=(-2, -1)))  # global average pool -> [B * N, F]
        return x.reshape(b, n * x.shape[-1])  # [B, N * F]


class BlockDropout(nn.Module):
    """Drops whole child outputs in training, never all of one sample's; identity in eval.

    Each child is kept with probability 1 - p; a sample that loses every child keeps one
    chosen uniformly. Kept outputs are scaled by n_children / n_kept (per sample), which,
    like dropout's 1 / (1 - p), keeps the concatenation's scale and stays finite at p = 1.
    """

    def __init__(self, p: float = 0.1) -> None:
        super().__init__()
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"BlockDropout.p must be in [0, 1], got {p}")
        self.p = p

    def forward(self, blocks: list[torch.Tensor]) -> list[torch.Tensor]:
        """Blocks [B, W_i] with the same shapes, some zeroed and the rest rescaled."""
        if not self.training or self.p == 0.0 or len(blocks) < 2:
            return blocks
        ref = blocks[0]
        n = len(blocks)
        keep = torch.rand(ref.shape[0], n, device=ref.device) >= self.p  # [B, N]
        rescue = nn.functional.one_hot(torch.randint(n, (ref.shape[0],), device=ref.device),
                                       n).bool()  # [B, N]
        keep = torch.where(keep.any(dim=1, keepdim=True), keep, rescue)
        scale = keep.to(ref.dtype) * (n / keep.sum(dim=1, keepdim=True).to(ref.dtype))
        return [blk * scale[:, i:i + 1] for i, blk in enumerate(blocks)]


def _trunk(in_features: int, widths: tuple[int, ...], dropout: float) -> nn.Sequential:
    layers: list[nn.Module] = []
    for fan_in, fan_out in zip((in_features, *widths[:-1]), widths, strict=True):
        layers += [nn.Linear(fan_in, fan_out), nn.ReLU(), nn.Dropout(dropout)]
    return nn.Sequential(*layers)


class Backbone(nn.Module):
    """Normalisers, children, block dropout and trunk: inputs to trunk features [B, 50]."""

    def __init__(self, config: NetworkConfig) -> None:
        super().__init__()
        self.config = config
        self.norm_past = Normaliser(config.past_dim)
        self.norm_can = Normaliser(2)
        self.norm_imu = Normaliser(2)
        in_dims = {Child.PAST: config.past_dim, Child.CAN: 2, Child.IMU: 2}
        self.children_nets = nn.ModuleDict()
        for child in config.children:
            assert isinstance(child, Child)  # normalised in NetworkConfig.__post_init__
            self.children_nets[child.value] = (
                ImageChild(config.image_channels, config.image_features)
                if child is Child.IMAGE
                else ChildMLP(in_dims[child], config.child_width, config.child_dropout))
        self.block_dropout = BlockDropout(config.block_dropout)
        concat = sum(config.width(c) for c in ALL_CHILDREN)
        self.trunk = _trunk(concat, config.trunk_widths, config.trunk_dropout)

    @property
    def out_features(self) -> int:
        """Width of the trunk's output."""
        return self.config.trunk_widths[-1]

    def fit_normalisers(self, inputs: PredictorInputs) -> None:
        """Sets the past/CAN/IMU normalisation statistics from a (large) batch."""
        self.norm_past.fit(inputs.past)
        self.norm_can.fit(inputs.can)
        self.norm_imu.fit(inputs.imu)

    def forward(self, inputs: PredictorInputs) -> torch.Tensor:
        """Trunk features [B, out_features]."""
        inputs = PredictorInputs(*inputs)  # torch.jit.trace hands over a plain tuple
        if not torch.jit.is_tracing():  # shape checks would be frozen into the trace
            check_inputs(inputs, self.config.past_dim)
        raw = {Child.PAST: self.norm_past(inputs.past), Child.CAN: self.norm_can(inputs.can),
               Child.IMU: self.norm_imu(inputs.imu), Child.IMAGE: inputs.images}
        enabled = [self.children_nets[c.value](raw[c]) for c in ALL_CHILDREN
                   if c.value in self.children_nets]
        enabled = self.block_dropout(enabled)
        parts: list[torch.Tensor] = []
        zeros = inputs.past.new_zeros(inputs.past.shape[0], 1)  # [B, 1]
        for child in ALL_CHILDREN:
            if child.value in self.children_nets:
                parts.append(enabled.pop(0))
            else:  # ablated: deterministic zeros, no dependence on the input
                parts.append(zeros.expand(-1, self.config.width(child)))
        return self.trunk(torch.cat(parts, dim=1))  # [B, sum of widths] -> [B, out]


class VariationalPredictor(nn.Module):
    """Backbone with a Gaussian-mixture head over D future-trajectory coefficients."""

    def __init__(self, config: NetworkConfig | None = None, components: int = 3,
                 future_dim: int = 6) -> None:
        super().__init__()
        if components < 1 or future_dim < 1:
            raise ValueError(f"components and future_dim must be >= 1, got {components},"
                             f" {future_dim}")
        self.backbone = Backbone(config or NetworkConfig())
        self.components = components
        self.future_dim = future_dim
        self.head = nn.Linear(self.backbone.out_features, components * (1 + 2 * future_dim))
        # The head works in standardised coefficients: raw coefficients span metres to tens
        # of metres, and unscaled, the NLL is cheaper to lower by widening the standard
        # deviations of the large coefficients than by learning their means.
        self.norm_target = Normaliser(future_dim)

    def forward(self, inputs: PredictorInputs) -> tuple[torch.Tensor, torch.Tensor,
                                                        torch.Tensor]:
        """GMM parameters raw_weights [B, K], means [B, K, D], log_std [B, K, D]."""
        out = self.head(self.backbone(inputs))  # [B, K (1 + 2 D)]
        k, d = self.components, self.future_dim
        raw_weights = out[:, :k]  # [B, K]
        scale, shift = self.norm_target.std, self.norm_target.mean  # [D], fitted on targets
        means = out[:, k:k + k * d].reshape(-1, k, d) * scale + shift  # [B, K, D]
        log_std = out[:, k + k * d:].reshape(-1, k, d) + torch.log(scale)  # [B, K, D]
        return raw_weights, means, log_std

    def distribution(self, inputs: PredictorInputs) -> td.MixtureSameFamily:
        """The predicted mixture over future coefficients, batch [B], event [D]."""
        return gmm(*self(inputs))


class ConfidenceEstimator(nn.Module):
    """Backbone with a head giving, per expert, the coefficients of its error(horizon) curve."""

    def __init__(self, config: NetworkConfig | None = None, experts: int = 2) -> None:
        super().__init__()
        if experts < 1:
            raise ValueError(f"experts must be >= 1, got {experts}")
        self.backbone = Backbone(config or NetworkConfig())
        self.experts = experts
        self.head = nn.Linear(self.backbone.out_features, experts * 3)

    def forward(self, inputs: PredictorInputs) -> torch.Tensor:
        """Coefficients [B, E, 3] (c0 [m], c1 [m/s], c2 [m/s^2]), for choose_experts."""
        return self.head(self.backbone(inputs)).reshape(-1, self.experts, 3)


def error_polynomial(coeffs: torch.Tensor, horizons_s: torch.Tensor) -> torch.Tensor:
    """Unclipped error curves [B, E, H] of coefficients [B, E, 3] at horizons [H]."""
    powers = torch.stack([torch.ones_like(horizons_s), horizons_s, horizons_s**2])  # [3, H]
    return coeffs @ powers.to(coeffs)


def confidence_loss(coeffs: torch.Tensor, horizons_s: torch.Tensor,
                    errors_m: torch.Tensor, expectile: float = 0.5) -> torch.Tensor:
    """Per-sample L2 loss [B]: mean over experts and horizons of (curve - realised error)^2.

    ``expectile`` tau makes the L2 asymmetric (expectile regression): an underestimate
    (curve below the realised error) weighs 2 tau, an overestimate 2 (1 - tau). tau = 0.5
    is the paper's plain L2 (weights 1, the conditional mean of the error); tau > 0.5
    estimates an upper expectile of the error. Why one would: the arbiter flags a case
    "uncertain" when the best estimate reaches the threshold, and realised errors are
    right-skewed (most drives are easy, a few go badly wrong), so the conditional mean
    sits below the threshold in many cases whose error ends above it. An upper expectile
    is still a least-squares fit (smooth, unique minimiser), just of a higher statistic
    of the same error distribution.

    The curve is not clipped at 0 here (the arbiter clips), so the gradient never vanishes.

    Args:
        coeffs: [B, E, 3] estimator output.
        horizons_s: [H] horizons in seconds.
        errors_m: [B, E, H] realised L2 errors of each expert in metres.
        expectile: tau in (0, 1).
    """
    if coeffs.ndim != 3 or coeffs.shape[-1] != 3 or horizons_s.ndim != 1 \
            or errors_m.shape != (*coeffs.shape[:2], horizons_s.shape[0]):
        raise ValueError(f"expected coeffs [B, E, 3], horizons [H], errors [B, E, H]; got"
                         f" {list(coeffs.shape)}, {list(horizons_s.shape)},"
                         f" {list(errors_m.shape)}")
    if not 0.0 < expectile < 1.0:
        raise ValueError(f"expectile must be in (0, 1), got {expectile}")
    residual = errors_m - error_polynomial(coeffs, horizons_s)  # > 0: underestimate
    weight = torch.where(residual > 0, 2.0 * expectile, 2.0 * (1.0 - expectile))
    return (weight * residual**2).mean(dim=(-2, -1))


def fit_error_polynomial(horizons_s: torch.Tensor, errors_m: torch.Tensor) -> torch.Tensor:
    """Least-squares coefficients [B, E, 3] of realised errors [B, E, H] (H >= 3 horizons)."""
    powers = torch.stack([torch.ones_like(horizons_s), horizons_s, horizons_s**2], dim=-1)
    sol = torch.linalg.lstsq(powers.to(errors_m), errors_m.flatten(0, 1).T).solution  # [3, BE]
    return sol.T.reshape(*errors_m.shape[:2], 3)
