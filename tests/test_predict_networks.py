"""Tests of the predictor and confidence-estimator torch modules (shapes, dropout, ablation)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from testbed.predict.arbiter import choose_experts
from testbed.predict.batch import Normaliser, PredictorInputs
from testbed.predict.mixture import gmm_nll
from testbed.predict.networks import (
    BlockDropout,
    Child,
    ConfidenceEstimator,
    NetworkConfig,
    VariationalPredictor,
    confidence_loss,
    error_polynomial,
    fit_error_polynomial,
)

K, D, E = 3, 6, 2


def make_inputs(batch: int, seed: int = 0, uint8: bool = True) -> PredictorInputs:
    gen = torch.Generator().manual_seed(seed)
    if uint8:
        images = torch.randint(0, 256, (batch, 3, 3, 96, 128), generator=gen, dtype=torch.uint8)
    else:
        images = torch.rand(batch, 3, 3, 96, 128, generator=gen)
    return PredictorInputs(past=torch.randn(batch, 6, generator=gen),
                           can=torch.randn(batch, 2, generator=gen),
                           imu=torch.randn(batch, 2, generator=gen), images=images)


@pytest.fixture
def predictor() -> VariationalPredictor:
    torch.manual_seed(0)
    return VariationalPredictor(components=K, future_dim=D)


@pytest.mark.parametrize("batch", [1, 8])
@pytest.mark.parametrize("uint8", [True, False])
def test_output_shapes(batch: int, uint8: bool) -> None:
    torch.manual_seed(0)
    pred = VariationalPredictor(components=K, future_dim=D).eval()
    conf = ConfidenceEstimator(experts=E).eval()
    x = make_inputs(batch, uint8=uint8)
    with torch.no_grad():
        raw_weights, means, log_std = pred(x)
        coeffs = conf(x)
    assert raw_weights.shape == (batch, K)
    assert means.shape == log_std.shape == (batch, K, D)
    assert coeffs.shape == (batch, E, 3)
    for t in (raw_weights, means, log_std, coeffs):
        assert torch.isfinite(t).all()
    choice = choose_experts(coeffs.numpy(), np.linspace(0.1, 3.0, 30))
    assert choice.expert_index.shape == (batch, 30)


def test_train_mode_batch_shapes(predictor: VariationalPredictor) -> None:
    predictor.train()
    raw_weights, means, _ = predictor(make_inputs(8))
    assert raw_weights.shape == (8, K)
    assert means.shape == (8, K, D)


def test_bad_input_shape_names_the_field(predictor: VariationalPredictor) -> None:
    x = make_inputs(2)._replace(can=torch.zeros(2, 3))
    with pytest.raises(ValueError, match="can"):
        predictor.eval()(x)


def _child_grads_nonzero(model: torch.nn.Module, loss: torch.Tensor) -> dict[str, bool]:
    loss.backward()
    backbone = model.backbone  # type: ignore[attr-defined]
    out = {}
    for name, child in backbone.children_nets.items():
        grads = [p.grad for p in child.parameters()]
        assert all(g is not None and torch.isfinite(g).all() for g in grads)
        out[name] = any(bool(g.abs().sum() > 0) for g in grads if g is not None)
    return out


def test_gradients_reach_every_child(predictor: VariationalPredictor) -> None:
    predictor.train()
    torch.manual_seed(1)
    raw_weights, means, log_std = predictor(make_inputs(8))
    loss = gmm_nll(raw_weights, means, log_std, torch.randn(8, D)).mean()
    assert _child_grads_nonzero(predictor, loss) == dict.fromkeys(
        ("past", "can", "imu", "image"), True)


def test_gradients_reach_every_child_of_confidence_estimator() -> None:
    torch.manual_seed(0)
    conf = ConfidenceEstimator(experts=E).train()
    horizons = torch.linspace(0.1, 3.0, 30)
    loss = confidence_loss(conf(make_inputs(8)), horizons, torch.rand(8, E, 30)).mean()
    assert all(_child_grads_nonzero(conf, loss).values())


def test_eval_is_deterministic(predictor: VariationalPredictor) -> None:
    predictor.eval()
    x = make_inputs(4)
    with torch.no_grad():
        first, second = predictor(x), predictor(x)
    for a, b in zip(first, second, strict=True):
        assert torch.equal(a, b)


def test_block_dropout_eval_is_identity() -> None:
    drop = BlockDropout(p=1.0).eval()
    blocks = [torch.randn(5, 3), torch.randn(5, 4)]
    assert all(a is b for a, b in zip(drop(blocks), blocks, strict=True))


def test_block_dropout_p1_keeps_exactly_one_block_per_sample() -> None:
    torch.manual_seed(0)
    drop = BlockDropout(p=1.0).train()
    out = drop([torch.ones(200, 3), torch.ones(200, 4), torch.ones(200, 2), torch.ones(200, 5)])
    kept = torch.stack([(o != 0).all(dim=1) for o in out], dim=1)  # [B, 4]
    assert torch.equal(kept.sum(dim=1), torch.ones(200, dtype=torch.long))
    assert all(bool(kept[:, i].any()) for i in range(4))  # the survivor is drawn at random
    for o in out:  # whole blocks: all zero or all scaled by n / n_kept = 4
        assert torch.all((o == 0) | (o == 4.0))


def test_block_dropout_preserves_scale() -> None:
    torch.manual_seed(0)
    drop = BlockDropout(p=0.5).train()
    out = torch.stack([o[:, 0] for o in drop([torch.ones(20_000, 1) for _ in range(4)])], 1)
    # n / n_kept scaling: the scaled blocks of a sample always sum to n ...
    assert torch.allclose(out.sum(dim=1), torch.full((20_000,), 4.0))
    # ... so by symmetry each block has mean 1; Monte-Carlo tolerance ~ 6 standard errors.
    assert torch.allclose(out.mean(dim=0), torch.ones(4), atol=0.06)


@pytest.mark.parametrize("ablated", ["past", "can", "imu", "image"])
def test_ablated_child_has_no_influence(ablated: str) -> None:
    torch.manual_seed(0)
    children = tuple(c for c in ("past", "can", "imu", "image") if c != ablated)
    model = VariationalPredictor(NetworkConfig(children=children), K, D)
    assert ablated not in model.backbone.children_nets
    x = make_inputs(4)
    field = "images" if ablated == "image" else ablated
    perturbed = x._replace(**{field: torch.flip(getattr(x, field), dims=(0,))})
    for mode_train in (False, True):
        model.train(mode_train)
        torch.manual_seed(3)
        base = model(x)
        torch.manual_seed(3)
        moved = model(perturbed)
        for a, b in zip(base, moved, strict=True):
            assert torch.equal(a, b)


def test_enabled_child_does_influence(predictor: VariationalPredictor) -> None:
    predictor.eval()
    x = make_inputs(4)
    with torch.no_grad():
        base = predictor(x)[1]
        moved = predictor(x._replace(imu=x.imu + 5.0))[1]
    assert not torch.allclose(base, moved)


def test_config_validates_children() -> None:
    assert NetworkConfig(children=("can", "image")).children == (Child.CAN, Child.IMAGE)
    with pytest.raises(ValueError, match="lidar"):
        NetworkConfig(children=("lidar",))
    with pytest.raises(ValueError, match="unique"):
        NetworkConfig(children=("can", "can"))
    with pytest.raises(ValueError, match="block_dropout"):
        dataclasses.replace(NetworkConfig(), block_dropout=1.5)


def test_distribution_log_prob_of_sample_is_finite(predictor: VariationalPredictor) -> None:
    predictor.eval()
    with torch.no_grad():
        dist = predictor.distribution(make_inputs(8))
        sample = dist.sample()  # [B, D]
        log_prob = dist.log_prob(sample)
    assert sample.shape == (8, D)
    assert log_prob.shape == (8,)
    assert torch.isfinite(log_prob).all()


def test_confidence_loss_is_zero_on_exact_polynomials() -> None:
    gen = torch.Generator().manual_seed(0)
    coeffs = torch.randn(5, E, 3, generator=gen, dtype=torch.float64)
    horizons = torch.linspace(0.1, 3.0, 30, dtype=torch.float64)
    t = horizons
    errors = coeffs[..., 0:1] + coeffs[..., 1:2] * t + coeffs[..., 2:3] * t**2  # [B, E, H]
    assert torch.allclose(error_polynomial(coeffs, horizons), errors)
    assert torch.allclose(confidence_loss(coeffs, horizons, errors),
                          torch.zeros(5, dtype=torch.float64), atol=1e-20)
    fitted = fit_error_polynomial(horizons, errors)
    assert torch.allclose(fitted, coeffs, atol=1e-9)
    assert torch.all(confidence_loss(coeffs + 0.1, horizons, errors) > 0)


def test_confidence_loss_known_value() -> None:
    # error(t) = 1 everywhere vs realised 0 -> squared error 1 at every horizon.
    coeffs = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])  # [1, 2, 3]
    loss = confidence_loss(coeffs, torch.tensor([1.0, 2.0]), torch.zeros(1, 2, 2))
    assert torch.allclose(loss, torch.tensor([0.5]))  # mean over E=2, H=2 of (1, 1, 0, 0)
    with pytest.raises(ValueError, match="errors"):
        confidence_loss(coeffs, torch.tensor([1.0, 2.0]), torch.zeros(1, 2, 3))


def test_normaliser_fit_and_state_dict() -> None:
    gen = torch.Generator().manual_seed(0)
    data = torch.randn(500, 3, generator=gen) * torch.tensor([2.0, 0.5, 0.0]) + 7.0
    norm = Normaliser(3).fit(data)
    out = norm(data)
    assert torch.allclose(out[:, :2].mean(0), torch.zeros(2), atol=1e-5)
    assert torch.allclose(out[:, :2].std(0, unbiased=False), torch.ones(2), atol=1e-5)
    assert torch.isfinite(out).all()  # the constant feature maps to 0, not inf
    assert set(norm.state_dict()) == {"mean", "std"}


def test_model_state_dict_carries_normalisation(predictor: VariationalPredictor) -> None:
    fit_batch = make_inputs(64, seed=1)
    predictor.backbone.fit_normalisers(fit_batch._replace(imu=fit_batch.imu * 10 + 3))
    clone = VariationalPredictor(components=K, future_dim=D)
    clone.load_state_dict(predictor.state_dict())
    assert "backbone.norm_imu.mean" in predictor.state_dict()
    x = make_inputs(2)
    with torch.no_grad():
        for a, b in zip(predictor.eval()(x), clone.eval()(x), strict=True):
            assert torch.equal(a, b)


# torch 2.13 deprecates torch.jit.trace in favour of torch.export; the brief asks for trace.
@pytest.mark.filterwarnings("ignore:`torch.jit.trace:DeprecationWarning")
def test_jit_trace_in_eval(predictor: VariationalPredictor) -> None:
    predictor.eval()
    traced = torch.jit.trace(predictor, (make_inputs(1),))
    x = make_inputs(3, seed=2)
    with torch.no_grad():
        for a, b in zip(traced(x), predictor(x), strict=True):
            assert torch.allclose(a, b, atol=1e-6)
