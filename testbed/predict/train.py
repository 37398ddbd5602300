"""Training the variational predictor and, on a separate split, the confidence estimator.

The data arrive as :class:`TrainingArrays` (numpy, e.g. memory-mapped dataset shards).
Samples are split by episode, never by sample: neighbouring samples of one drive are
nearly identical, so a sample-level split would leak the answer into validation.

    predictor split  -> VariationalPredictor, GMM NLL + the paper's regularisers
    estimator split  -> ConfidenceEstimator, L2 on the realised errors of both experts
                        (asymmetric with TrainConfig.estimator_expectile > 0.5: an upper
                        expectile of the error, see networks.confidence_loss; the shipped
                        model uses 0.93, chosen on validation)
    validation split -> early stopping of both

Training is seeded (torch, numpy, the batch order) and checkpointed after every epoch to
``work_dir``; a run that was interrupted resumes from its last checkpoint.
"""

from __future__ import annotations

import hashlib
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
import torch
from tqdm import tqdm

from testbed.fileio import atomic_path
from testbed.predict.batch import PredictorInputs
from testbed.predict.mixture import GmmLossWeights, gmm_loss, gmm_nll
from testbed.predict.model import ModelSpec, TrajectoryModel, past_coefficients, resize_images
from testbed.predict.networks import ALL_CHILDREN, Child, confidence_loss

FloatArray = npt.NDArray[np.float64]
SCHEDULES = ("onecycle", "constant")


class TrainingArrays(NamedTuple):
    """Samples as arrays (N samples, P past points, H future horizons).

    Attributes:
        past_xy: [N, P, 2] past positions in the ego frame at prediction time [m].
        past_t: [P] their times relative to prediction time (<= 0, last 0) [s].
        future_xy: [N, H, 2] true future positions at the spec's horizons [m].
        can: [N, 2] steering wheel angle [rad], gas [0, 1]; NaN where invalid.
        imu: [N, 2] yaw rate [rad/s], speed [m/s]; NaN where invalid.
        images: [N, 3, h, w, 3] uint8 RGB front, left, right.
        episode: [N] episode id of each sample (splits are by episode).
    """

    past_xy: npt.NDArray[np.floating[Any]]
    past_t: npt.NDArray[np.floating[Any]]
    future_xy: npt.NDArray[np.floating[Any]]
    can: npt.NDArray[np.floating[Any]]
    imu: npt.NDArray[np.floating[Any]]
    images: npt.NDArray[np.uint8]
    episode: npt.NDArray[Any]

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.past_xy.shape[0])

    def take(self, index: npt.NDArray[np.int64]) -> TrainingArrays:
        """The samples at ``index`` (loaded into memory)."""
        return TrainingArrays(np.asarray(self.past_xy[index]), self.past_t,
                              np.asarray(self.future_xy[index]), np.asarray(self.can[index]),
                              np.asarray(self.imu[index]), np.asarray(self.images[index]),
                              np.asarray(self.episode[index]))


@dataclass(frozen=True, slots=True)
class TrainConfig:
    """Optimisation settings (Adam as in the paper; more lr and fewer epochs for a CPU).

    The learning rate follows a one-cycle schedule by default (warm up to ``lr`` over the
    first 15 % of the steps, cosine down to lr / 1e4): on a fixed CPU budget of a few
    thousand steps it trains the predictor much further than a constant rate (validation
    L2 at 3 s of a no-image proxy after 3,000 steps: 1.39 m one-cycle at 3e-3, 1.72 m
    with a constant 1e-3 and the same floor on the standard deviations).

    Attributes:
        epochs: maximum epochs of each network.
        batch_size: samples per step.
        lr: Adam learning rate.
        patience: stop after this many epochs without a better validation loss.
        seed: seeds torch, the batch order and dropout.
        threads: torch CPU threads.
        samples_per_epoch: draw this many samples (without replacement) per epoch instead
            of the whole split: a fixed compute budget per epoch on a large dataset.
        schedule: "onecycle" (peak ``lr``, over epochs x steps per epoch) or "constant".
        estimator_expectile: tau of the confidence estimator's asymmetric L2 (0.5: the
            paper's plain L2; see ``networks.confidence_loss``).
        loss: GMM regulariser weights.
    """

    epochs: int = 40
    batch_size: int = 256
    lr: float = 3e-3
    patience: int = 6
    seed: int = 0
    threads: int = 2
    samples_per_epoch: int | None = None
    schedule: str = "onecycle"
    estimator_expectile: float = 0.5
    loss: GmmLossWeights = field(default_factory=GmmLossWeights)

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 2 or self.patience < 1 or self.threads < 1:
            raise ValueError("TrainConfig: epochs, patience, threads >= 1; batch_size >= 2")
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"TrainConfig.lr must be > 0, got {self.lr}")
        if self.samples_per_epoch is not None and self.samples_per_epoch < 2:
            raise ValueError("TrainConfig.samples_per_epoch must be >= 2")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"TrainConfig.schedule must be one of {SCHEDULES}, got"
                             f" {self.schedule!r}")
        if not 0.0 < self.estimator_expectile < 1.0:
            raise ValueError("TrainConfig.estimator_expectile must be in (0, 1), got"
                             f" {self.estimator_expectile}")


class Prepared(NamedTuple):
    """Network-ready tensors of a split."""

    past: torch.Tensor  # [N, P] coefficients
    can: torch.Tensor  # [N, 2]
    imu: torch.Tensor  # [N, 2]
    images: torch.Tensor  # [N, 3, 3, h, w] uint8
    target: torch.Tensor  # [N, D] future coefficients
    future_xy: torch.Tensor  # [N, H, 2]

    def batch(self, idx: torch.Tensor) -> tuple[PredictorInputs, torch.Tensor, torch.Tensor]:
        return (PredictorInputs(self.past[idx], self.can[idx], self.imu[idx], self.images[idx]),
                self.target[idx], self.future_xy[idx])


def future_coefficients(spec: ModelSpec, future_xy: npt.ArrayLike) -> FloatArray:
    """[N, D] coefficients of future positions [N, H, 2], with the known origin at t = 0."""
    xy = np.asarray(future_xy, dtype=np.float64)
    times = np.concatenate([[0.0], spec.horizons_s])
    full = np.concatenate([np.zeros((xy.shape[0], 1, 2)), xy], axis=1)
    return spec.future_basis.project_batch(times, full).reshape(xy.shape[0], -1)


def prepare_split(spec: ModelSpec, arrays: TrainingArrays, chunk: int = 4096) -> Prepared:
    """Coefficients and tensors of a split, images resized to the spec in chunks."""
    if arrays.future_xy.shape[1] != len(spec.horizons_s):
        raise ValueError(f"future_xy has {arrays.future_xy.shape[1]} horizons, the model "
                         f"spec {len(spec.horizons_s)}")
    n = arrays.n
    w, h = spec.image_size
    images = np.empty((n, 3, 3, h, w), dtype=np.uint8)
    for lo in range(0, n, chunk):
        part = resize_images(np.asarray(arrays.images[lo:lo + chunk]), spec.image_size)
        images[lo:lo + chunk] = part.transpose(0, 1, 4, 2, 3)
    return Prepared(
        torch.as_tensor(past_coefficients(spec, arrays.past_xy, arrays.past_t),
                        dtype=torch.float32),
        torch.as_tensor(np.asarray(arrays.can, dtype=np.float32)),
        torch.as_tensor(np.asarray(arrays.imu, dtype=np.float32)),
        torch.from_numpy(images),
        torch.as_tensor(future_coefficients(spec, arrays.future_xy), dtype=torch.float32),
        torch.as_tensor(np.asarray(arrays.future_xy, dtype=np.float32)))


def impute_missing(model: TrajectoryModel, inputs: PredictorInputs) -> PredictorInputs:
    bb = model.predictor.backbone
    return inputs._replace(
        can=torch.where(torch.isnan(inputs.can), bb.norm_can.mean.float(), inputs.can),
        imu=torch.where(torch.isnan(inputs.imu), bb.norm_imu.mean.float(), inputs.imu))


def _fit_normalisers(model: TrajectoryModel, data: Prepared) -> None:
    def finite_rows(x: torch.Tensor) -> torch.Tensor:
        return x[torch.isfinite(x).all(dim=1)]

    for net in (model.predictor, model.estimator):
        bb = net.backbone
        bb.norm_past.fit(data.past)
        bb.norm_can.fit(finite_rows(data.can))
        bb.norm_imu.fit(finite_rows(data.imu))
    model.predictor.norm_target.fit(data.target)


Loss = Callable[[TrajectoryModel, PredictorInputs, torch.Tensor, torch.Tensor], torch.Tensor]


def _predictor_loss(cfg: TrainConfig) -> Loss:
    def loss(model: TrajectoryModel, inputs: PredictorInputs, target: torch.Tensor,
             _future: torch.Tensor) -> torch.Tensor:
        raw_w, means, log_std = model.predictor(inputs)
        return gmm_loss(raw_w, means, log_std, target, cfg.loss)

    return loss


def expert_errors(model: TrajectoryModel, inputs: PredictorInputs, future_xy: torch.Tensor
                  ) -> torch.Tensor:
    """[B, 2, H] realised L2 errors of the variational mean and the odometry expert."""
    with torch.no_grad():
        var_xy = model.variational_mean(inputs)  # [B, H, 2]
        speed = torch.where(torch.isnan(inputs.imu[:, 1]), torch.zeros(()), inputs.imu[:, 1])
        yaw = torch.where(torch.isnan(inputs.imu[:, 0]), torch.zeros(()), inputs.imu[:, 0])
        odo = torch.as_tensor(model.odometry(speed.double().numpy(), yaw.double().numpy()),
                              dtype=future_xy.dtype)
    return torch.stack([(var_xy.to(future_xy) - future_xy).norm(dim=-1),
                        (odo - future_xy).norm(dim=-1)], dim=1)


def with_expert_errors(model: TrajectoryModel, data: Prepared, batch_size: int = 1024
                       ) -> Prepared:
    """``data`` with ``target`` replaced by both experts' realised errors [N, 2, H].

    The predictor is frozen (eval mode, deterministic) while the estimator trains, so its
    errors are computed once here instead of once per estimator step.
    """
    model.predictor.eval()
    n = data.past.shape[0]
    parts = []
    for lo in range(0, n, batch_size):
        idx = torch.arange(lo, min(n, lo + batch_size))
        inputs, _, future = data.batch(idx)
        parts.append(expert_errors(model, impute_missing(model, inputs), future))
    return data._replace(target=torch.cat(parts).float())


def _estimator_loss(cfg: TrainConfig) -> Loss:
    def loss(model: TrajectoryModel, inputs: PredictorInputs, errors: torch.Tensor,
             _future: torch.Tensor) -> torch.Tensor:
        horizons = torch.as_tensor(model.spec.horizons_s, dtype=torch.float32)
        return confidence_loss(model.estimator(inputs), horizons, errors,
                               cfg.estimator_expectile)

    return loss


def state_digest(net: torch.nn.Module) -> str:
    """sha256 of a network's parameters and buffers."""
    h = hashlib.sha256()
    for name, value in net.state_dict().items():
        h.update(name.encode())
        h.update(value.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def train_step(model: TrajectoryModel, net: torch.nn.Module, loss_fn: Loss,
               opt: torch.optim.Optimizer, inputs: PredictorInputs, target: torch.Tensor,
               future: torch.Tensor) -> torch.Tensor:
    """One optimiser step of ``net`` on a batch: the mean loss (missing CAN/IMU values
    imputed), backward, gradient norm clipped at 10, ``opt.step()``; returns the loss."""
    loss = loss_fn(model, impute_missing(model, inputs), target, future).mean()
    opt.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
    opt.step()
    return loss


def _epochs(model: TrajectoryModel, net: torch.nn.Module, loss_fn: Loss, train: Prepared,
            val: Prepared, cfg: TrainConfig, ckpt: Path, label: str, stage_seed: int,
            depends_on: str = "") -> dict[str, Any]:
    """Adam with early stopping on the validation loss; resumes from ``ckpt`` unless it
    was made against a different ``depends_on`` (the estimator learns the predictor's
    errors, so a predictor that trained on invalidates it)."""
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    n = train.past.shape[0]
    per_epoch = len(range(0, min(n, cfg.samples_per_epoch or n) - 1, cfg.batch_size))
    sched = (torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, pct_start=0.15,
                                                 total_steps=max(1, cfg.epochs * per_epoch))
             if cfg.schedule == "onecycle" else None)
    state: dict[str, Any] = {"epoch": 0, "best": math.inf, "bad": 0, "history": [],
                             "best_state": None, "depends_on": depends_on}
    if ckpt.exists():
        saved = torch.load(ckpt, map_location="cpu", weights_only=True)
        if saved["state"].get("depends_on", "") == depends_on:
            net.load_state_dict(saved["net"])
            opt.load_state_dict(saved["opt"])
            if sched is not None and saved.get("sched") is not None:
                sched.load_state_dict(saved["sched"])
            state = saved["state"]
    bar = tqdm(total=cfg.epochs, initial=state["epoch"], desc=label, unit="epoch",
               disable=None)
    started = time.monotonic()
    while state["epoch"] < cfg.epochs and state["bad"] < cfg.patience:
        gen = torch.Generator().manual_seed(cfg.seed * 1000 + stage_seed * 100
                                            + state["epoch"])
        torch.manual_seed(cfg.seed * 1000 + stage_seed * 100 + state["epoch"])
        order = torch.randperm(n, generator=gen)[:cfg.samples_per_epoch or n]
        net.train()
        total, count = 0.0, 0
        for lo in range(0, len(order) - 1, cfg.batch_size):
            idx = order[lo:lo + cfg.batch_size]
            if len(idx) < 2:  # batch norm needs two samples
                continue
            inputs, target, future = train.batch(idx)
            loss = train_step(model, net, loss_fn, opt, inputs, target, future)
            if sched is not None and sched.last_epoch < sched.total_steps:
                sched.step()
            total += float(loss.detach()) * len(idx)
            count += len(idx)
        val_loss = evaluate_loss(model, net, loss_fn, val, cfg.batch_size)
        state["epoch"] += 1
        state["history"].append({"epoch": state["epoch"], "train": total / max(count, 1),
                                 "val": val_loss})
        if val_loss < state["best"]:
            state["best"], state["bad"] = val_loss, 0
            state["best_state"] = {k: v.clone() for k, v in net.state_dict().items()}
        else:
            state["bad"] += 1
        with atomic_path(ckpt) as tmp:
            torch.save({"net": net.state_dict(), "opt": opt.state_dict(), "state": state,
                        "sched": None if sched is None else sched.state_dict()}, tmp)
        bar.update(1)
        bar.set_postfix(train=f"{total / max(count, 1):.3f}", val=f"{val_loss:.3f}")
        if bar.disable:  # no terminal (a log, CI): tqdm is quiet, so one line per epoch
            print(f"{label}: epoch {state['epoch']}/{cfg.epochs}, train "
                  f"{total / max(count, 1):.3f}, val {val_loss:.3f}, "
                  f"{time.monotonic() - started:.0f} s", file=sys.stderr, flush=True)
    bar.close()
    if state["best_state"] is not None:
        net.load_state_dict(state["best_state"])
    return {"epochs": state["epoch"], "best_val": state["best"], "history": state["history"]}


@torch.no_grad()
def evaluate_loss(model: TrajectoryModel, net: torch.nn.Module, loss_fn: Loss, data: Prepared,
                  batch_size: int = 1024) -> float:
    """Mean loss over ``data`` in eval mode."""
    net.eval()
    n = data.past.shape[0]
    total = 0.0
    for lo in range(0, n, batch_size):
        idx = torch.arange(lo, min(n, lo + batch_size))
        inputs, target, future = data.batch(idx)
        total += float(loss_fn(model, impute_missing(model, inputs), target, future).sum())
    return total / max(n, 1)


@torch.no_grad()
def mean_nll(model: TrajectoryModel, data: Prepared, batch_size: int = 1024) -> float:
    """Mean negative log-likelihood of the true future coefficients (no regularisers)."""
    model.predictor.eval()
    n = data.past.shape[0]
    total = 0.0
    for lo in range(0, n, batch_size):
        idx = torch.arange(lo, min(n, lo + batch_size))
        inputs, target, _ = data.batch(idx)
        raw_w, means, log_std = model.predictor(impute_missing(model, inputs))
        total += float(gmm_nll(raw_w, means, log_std, target).sum())
    return total / max(n, 1)


def train_model(spec: ModelSpec, predictor_data: Prepared, estimator_data: Prepared,
                val_data: Prepared, cfg: TrainConfig, work_dir: Path,
                children: tuple[Child, ...] = ALL_CHILDREN, label: str = "full",
                estimator: bool = True) -> TrajectoryModel:
    """Train both networks (or only the predictor); checkpoints and the history land in
    ``work_dir``."""
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    work_dir.mkdir(parents=True, exist_ok=True)
    model = TrajectoryModel(spec, children)
    _fit_normalisers(model, predictor_data)
    t0 = time.perf_counter()
    pred = _epochs(model, model.predictor, _predictor_loss(cfg), predictor_data, val_data, cfg,
                   work_dir / f"{label}-predictor.ckpt", f"{label}: predictor", 1)
    t1 = time.perf_counter()
    est: dict[str, Any] = {}
    if estimator:
        est = _epochs(model, model.estimator, _estimator_loss(cfg),
                      with_expert_errors(model, estimator_data),
                      with_expert_errors(model, val_data), cfg,
                      work_dir / f"{label}-estimator.ckpt", f"{label}: estimator", 2,
                      depends_on=f"{state_digest(model.predictor)}"
                                 f":expectile={cfg.estimator_expectile}")
    t2 = time.perf_counter()
    model.meta.update({
        "children": [str(c) for c in children],
        "predictor": pred, "estimator": est,
        "samples": {"predictor": int(predictor_data.past.shape[0]),
                    "estimator": int(estimator_data.past.shape[0]),
                    "validation": int(val_data.past.shape[0])},
        # wall-clock figures of this training run (not part of any test)
        "train_s": {"predictor": round(t1 - t0, 1), "estimator": round(t2 - t1, 1)},
        "config": {"epochs": cfg.epochs, "batch_size": cfg.batch_size, "lr": cfg.lr,
                   "patience": cfg.patience, "seed": cfg.seed,
                   "samples_per_epoch": cfg.samples_per_epoch, "schedule": cfg.schedule,
                   "estimator_expectile": cfg.estimator_expectile}})
    return model.eval()
