"""Training: episode splits, target coefficients, a small seeded run, resume after a stop."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import testbed.predict.train as train_mod
from testbed.logs.dataset_store import split_of
from testbed.predict.model import ModelSpec
from testbed.predict.networks import NetworkConfig
from testbed.predict.odometry import ctrv_positions
from testbed.predict.train import (
    TrainConfig,
    TrainingArrays,
    future_coefficients,
    mean_nll,
    prepare_split,
    train_model,
)

SPEC = ModelSpec(image_size=(16, 12), samples=4,
                 network=NetworkConfig(image_channels=(4, 8), image_features=4,
                                       trunk_widths=(32, 32)))


def synthetic(n: int, seed: int) -> TrainingArrays:
    """Drives along circles: the future follows from speed and yaw rate (CTRV)."""
    rng = np.random.default_rng(seed)
    speed = rng.uniform(2.0, 14.0, n)
    yaw = rng.uniform(-0.4, 0.4, n)
    past_t = np.linspace(-3.0, 0.0, 31)
    past = ctrv_positions(speed, yaw, past_t)  # CTRV backwards in time
    future = ctrv_positions(speed, yaw, SPEC.horizons_s)
    can = np.stack([yaw * 15.0, rng.uniform(0, 0.3, n)], axis=1)
    imu = np.stack([yaw, speed], axis=1)
    images = rng.integers(0, 255, (n, 3, 12, 16, 3), dtype=np.uint8)
    episode = np.array([f"ep{i // 20}" for i in range(n)])
    return TrainingArrays(past.astype(np.float32), past_t, future.astype(np.float32),
                          can.astype(np.float32), imu.astype(np.float32), images, episode)


def test_future_coefficients_reconstruct_smooth_paths() -> None:
    t = SPEC.horizons_s
    xy = np.stack([3.0 * t + 0.2 * t**2, 0.1 * t**3], axis=1)[None]  # degree <= 4
    coeffs = future_coefficients(SPEC, xy)
    back = SPEC.future_basis.reconstruct(coeffs.reshape(SPEC.future_degree + 1, 2), t)
    np.testing.assert_allclose(back, xy[0], atol=1e-9)


def _cfg(epochs: int) -> TrainConfig:
    return TrainConfig(epochs=epochs, batch_size=64, lr=3e-3, patience=50, seed=1, threads=1)


@pytest.fixture(scope="module")
def data() -> tuple:
    arrays = synthetic(1200, 0)
    which = np.array([split_of(str(e), (0.6, 0.2, 0.2)) for e in arrays.episode])
    return tuple(prepare_split(SPEC, arrays.take(np.nonzero(which == k)[0]))
                 for k in ("train", "val", "test"))


def test_training_learns_and_is_seeded(data: tuple, tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    p, e, v = data
    untrained = train_model(SPEC, p, e, v, _cfg(1), tmp_path / "a0")
    # No terminal here: tqdm is quiet, and each epoch says how it went on a plain line.
    assert "epoch 1/1, train" in capsys.readouterr().err
    nll_1 = mean_nll(untrained, v)
    model = train_model(SPEC, p, e, v, _cfg(6), tmp_path / "a")
    nll_6 = mean_nll(model, v)
    assert nll_6 < nll_1
    hist = model.meta["predictor"]["history"]
    assert len(hist) == 6
    again = train_model(SPEC, p, e, v, _cfg(6), tmp_path / "b")
    for a, b in zip(model.predictor.state_dict().values(),
                    again.predictor.state_dict().values(), strict=True):
        assert torch.equal(a, b)


@pytest.mark.parametrize("stop_at", [3, 7])  # in the predictor's 3rd, the estimator's 3rd
def test_resume_after_interruption_gives_the_same_model(data: tuple, tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch,
                                                        stop_at: int) -> None:
    p, e, v = data
    straight = train_model(SPEC, p, e, v, _cfg(4), tmp_path / "s")
    real = train_mod.evaluate_loss
    calls = []

    def interrupted(*args: object, **kwargs: object) -> float:
        calls.append(1)  # one validation per epoch, after its steps, before its checkpoint
        if len(calls) == stop_at:
            raise KeyboardInterrupt
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(train_mod, "evaluate_loss", interrupted)
    with pytest.raises(KeyboardInterrupt):  # mid-schedule: the lr schedule must resume too
        train_model(SPEC, p, e, v, _cfg(4), tmp_path / "r")
    monkeypatch.setattr(train_mod, "evaluate_loss", real)
    resumed = train_model(SPEC, p, e, v, _cfg(4), tmp_path / "r")
    for a, b in zip(straight.predictor.state_dict().values(),
                    resumed.predictor.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    for a, b in zip(straight.estimator.state_dict().values(),
                    resumed.estimator.state_dict().values(), strict=True):
        assert torch.equal(a, b)
