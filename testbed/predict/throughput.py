"""Throughput of the trajectory predictor's networks: batched inference and training steps.

``testbed bench`` reports these figures under ``predictor``. The batch-1 latency of the
online predictor is :mod:`testbed.bench.predictor`'s; this is
what offline work costs (batched evaluation of a dataset, training), both measured in the
calling process on one torch thread (the caller pins the process to one core).

Inputs are **synthetic**: random tensors of the shapes the model spec asks for (past
coefficients, CAN, IMU, three uint8 camera images at the spec's image size, future
coefficients as the training target), turned into network inputs by
``TrajectoryModel.inputs``. The networks' cost does not depend on the values (no
data-dependent control flow), so no dataset is needed; the figures exclude data loading
and image resizing (the images are generated at the spec's size).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from testbed.predict.batch import CAMERAS, PredictorInputs
from testbed.predict.model import ModelSpec, TrajectoryModel, use_threads
from testbed.predict.train import TrainConfig, _predictor_loss, train_step

INFERENCE_BATCH = 256
#: (warm-up, timed) iterations: inference batches, training steps
_ITERS = {"quick": ((2, 6), (2, 5)), "full": ((5, 60), (3, 40))}


def predictor_throughput(model: Path | None, quick: bool = False) -> dict[str, Any]:
    """Inference and training throughput of the variational predictor (and estimator).

    Args:
        model: a model file (``TrajectoryModel.load``), or None: an untrained model of the
            default :class:`~testbed.predict.model.ModelSpec`.
        quick: a few iterations only (a few seconds).

    Returns:
        ``{"batch_256": {"samples_per_s", "ms_per_batch", "batches"},
        "training": {"samples_per_s", "ms_per_step", "batch_size", "steps"}, "model",
        "threads", "inputs"}``. ``batch_256``: one forward pass of the variational
        predictor and the confidence estimator on 256 samples (eval mode, no_grad).
        ``training``: one optimiser step of the predictor as ``testbed.predict.train``
        takes it (GMM loss with the regularisers, backward, gradient clipping, Adam) on
        batches of ``TrainConfig().batch_size``. Warm-up iterations are not counted.
    """
    (inf_warm, inf_n), (train_warm, train_n) = _ITERS["quick" if quick else "full"]
    threads_before = torch.get_num_threads()
    use_threads(1)
    try:
        net = TrajectoryModel.load(model) if model is not None else TrajectoryModel(
            ModelSpec()).eval()
        spec = net.spec
        rng = np.random.default_rng(0)
        w, h = spec.image_size
        horizons = len(spec.horizons_s)

        def synthetic(b: int) -> tuple[PredictorInputs, Any, Any]:
            """Random inputs, target coefficients [b, D] and future positions [b, H, 2]."""
            inputs = net.inputs(
                5.0 * rng.standard_normal((b, spec.network.past_dim)),  # past coefficients
                np.stack([0.5 * rng.standard_normal(b), rng.random(b)], axis=1),  # steer, gas
                np.stack([0.2 * rng.standard_normal(b), 15.0 * rng.random(b)], axis=1),  # yaw, v
                rng.integers(0, 256, (b, len(CAMERAS), h, w, 3), dtype=np.uint8))
            target = torch.as_tensor(5.0 * rng.standard_normal((b, spec.future_dim)),
                                     dtype=torch.float32)
            return inputs, target, torch.zeros(b, horizons, 2)

        # -- inference at batch 256 -------------------------------------------------------
        batches = [synthetic(INFERENCE_BATCH)[0] for _ in range(4)]
        net.eval()
        times = []
        with torch.no_grad():
            for i in range(inf_warm + inf_n):
                inputs = batches[i % len(batches)]
                t0 = time.perf_counter()
                net.predictor(inputs)
                net.estimator(inputs)
                if i >= inf_warm:
                    times.append(time.perf_counter() - t0)
        inf_s = sum(times) / len(times)

        # -- training steps (train_step, as train._epochs takes them) -----------------------
        cfg = TrainConfig()
        loss_fn = _predictor_loss(cfg)
        train_batches = [synthetic(cfg.batch_size) for _ in range(4)]
        opt = torch.optim.Adam(net.predictor.parameters(), lr=cfg.lr)
        net.predictor.train()
        torch.manual_seed(0)  # dropout
        steps = []
        for i in range(train_warm + train_n):
            inputs, target, future = train_batches[i % len(train_batches)]
            t0 = time.perf_counter()
            train_step(net, net.predictor, loss_fn, opt, inputs, target, future)
            if i >= train_warm:
                steps.append(time.perf_counter() - t0)
        net.predictor.eval()
        step_s = sum(steps) / len(steps)
    finally:
        use_threads(threads_before)
    return {
        "batch_256": {"samples_per_s": round(INFERENCE_BATCH / inf_s, 1),
                      "ms_per_batch": round(1e3 * inf_s, 3), "batches": len(times)},
        "training": {"samples_per_s": round(cfg.batch_size / step_s, 1),
                     "ms_per_step": round(1e3 * step_s, 3), "batch_size": cfg.batch_size,
                     "steps": len(steps)},
        "model": str(model) if model is not None else "untrained default spec",
        "threads": 1,
        "inputs": "synthetic random tensors of the spec's shapes",
    }
