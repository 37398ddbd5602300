"""``testbed train`` and ``testbed evaluate`` on a dataset made by ``testbed dataset``.

Splits: the dataset's own per-episode split (train / val / test, hash of the episode id);
the train split is split again by episode (salted hash) into the predictor's share and the
confidence estimator's share, as the paper trains them on different data.

Ablations (Table I): one more predictor per removed child, saved beside the model as
``<stem>.wo-<child>.pt``; ``evaluate`` reads them when present.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from testbed.errors import InputError
from testbed.fileio import write_atomic
from testbed.logs.dataset_cut import CAN_FIELDS, IMU_FIELDS
from testbed.logs.dataset_store import Dataset, split_of
from testbed.predict.evaluate import (
    by_class,
    curves,
    episode_bootstrap,
    expert_results,
    headline,
    plots,
    variant_row,
    write_evaluation,
)
from testbed.predict.model import ModelSpec, TrajectoryModel
from testbed.predict.networks import ALL_CHILDREN, Child
from testbed.predict.train import Prepared, TrainConfig, TrainingArrays, prepare_split, train_model

ESTIMATOR_SHARE = 0.3  # of the train split's episodes
#: train / val / test shares of the episodes: a large test split, since the evaluation
#: must rest on >= 20k held-out samples
SPLIT_FRACTIONS = (0.7, 0.1, 0.2)
_FIELDS = ["past_xy", "future_xy", "can", "can_valid", "imu", "imu_valid", "images"]
LABELS = ("intersection", "manoeuvre", "driver_profile", "weather")


def ablation_path(model_path: Path, child: Child) -> Path:
    return model_path.with_name(f"{model_path.stem}.wo-{child}{model_path.suffix}")


def _open(data_dir: Path) -> Dataset:
    if not Path(data_dir).is_dir():
        raise InputError(str(data_dir), "--data", "no such dataset directory")
    ds = Dataset(data_dir)
    if "images" not in ds.fields:
        raise InputError(str(data_dir), "images", "the dataset has no images (made with "
                                                  "--no-images); the predictor needs them")
    return ds


def load_arrays(ds: Dataset, indices: npt.NDArray[np.int64], spec: ModelSpec
                ) -> tuple[TrainingArrays, dict[str, npt.NDArray[Any]]]:
    """The samples at ``indices`` as training arrays, plus their metadata columns."""
    got = ds.take(_FIELDS, indices)
    can_i = [CAN_FIELDS.index("steering_wheel_angle_rad"), CAN_FIELDS.index("gas")]
    imu_i = [IMU_FIELDS.index("yaw_rate_radps"), IMU_FIELDS.index("speed_mps")]
    can = got["can"][:, -1][:, can_i].astype(np.float32)  # at prediction time
    can[~got["can_valid"][:, -1]] = np.nan
    imu = got["imu"][:, -1][:, imu_i].astype(np.float32)
    imu[~got["imu_valid"][:, -1]] = np.nan
    meta = ds.metadata().take(indices)
    past_t = np.asarray(ds.manifest["past_times_s"], dtype=np.float64)
    future_t = np.asarray(ds.manifest["future_times_s"], dtype=np.float64)
    if future_t.shape != spec.horizons_s.shape or not np.allclose(future_t, spec.horizons_s):
        raise InputError(str(ds.root), "future_times_s", f"the dataset's future times "
                                                         f"{future_t.tolist()[:3]}... do not "
                                                         f"match the model's horizons")
    arrays = TrainingArrays(got["past_xy"], past_t, got["future_xy"], can, imu, got["images"],
                            np.asarray(meta.column("episode_id").to_pylist()))
    labels = {k: np.asarray(meta.column(k).to_pylist()) for k in LABELS}
    labels["accel"] = np.stack([np.asarray(meta.column("accel_long_mps2").to_numpy()),
                                np.asarray(meta.column("accel_lat_mps2").to_numpy())], axis=1)
    return arrays, labels


def _splits(ds: Dataset) -> dict[str, npt.NDArray[np.int64]]:
    train = ds.split("train", SPLIT_FRACTIONS)
    episodes = ds.metadata().take(train).column("episode_id").to_pylist()
    est = np.array([split_of(e, (1 - ESTIMATOR_SHARE, ESTIMATOR_SHARE, 0.0), "estimator")
                    == "val" for e in episodes], dtype=bool)
    out = {"predictor": train[~est], "estimator": train[est],
           "val": ds.split("val", SPLIT_FRACTIONS), "test": ds.split("test", SPLIT_FRACTIONS)}
    for name, idx in out.items():
        if len(idx) < 2 and name != "test":
            raise InputError(str(ds.root), "", f"the {name} split has {len(idx)} samples; "
                                               "the dataset is too small to train on")
    return out


def run_training(data_dir: Path, model_path: Path, *, spec: ModelSpec | None = None,
                 cfg: TrainConfig | None = None, ablations: bool = False,
                 work_dir: Path | None = None) -> dict[str, Any]:
    """Train the model (and optionally the ablation variants) and save it."""
    spec, cfg = spec or ModelSpec(), cfg or TrainConfig()
    ds = _open(data_dir)
    model_path = Path(model_path)
    work = work_dir or model_path.with_name(f".{model_path.stem}.work")
    plan = {"data": str(Path(data_dir).resolve()), "dataset_sha": ds.manifest.get("sha256", ""),
            "shards": len(ds.shards), "samples": len(ds), "spec": spec.to_dict(),
            # the estimator's own settings are left out: its checkpoint records them (with
            # the predictor it learnt from), so changing them retrains only the estimator
            "config": {k: getattr(cfg, k) for k in ("epochs", "batch_size", "lr", "patience",
                                                    "seed", "samples_per_epoch",
                                                    "schedule")}}
    plan = json.loads(json.dumps(plan))  # as read back: tuples become lists
    work.mkdir(parents=True, exist_ok=True)
    plan_file = work / "plan.json"
    if plan_file.exists() and json.loads(plan_file.read_text()) != plan:
        for ckpt in work.glob("*.ckpt"):  # other data or settings: do not resume from them
            ckpt.unlink()
    write_atomic(plan_file, json.dumps(plan, indent=1, sort_keys=True))
    idx = _splits(ds)
    t0 = time.perf_counter()
    prepared: dict[str, Prepared] = {}
    for name in ("predictor", "estimator", "val"):
        arrays, _ = load_arrays(ds, idx[name], spec)
        prepared[name] = prepare_split(spec, arrays)
    load_s = time.perf_counter() - t0
    model = train_model(spec, prepared["predictor"], prepared["estimator"], prepared["val"],
                        cfg, work)
    model.meta.update({"dataset": plan["data"], "dataset_samples": len(ds),
                       "load_s": round(load_s, 1)})
    model_path.parent.mkdir(parents=True, exist_ok=True)
    model.save(model_path)
    report = {"model": str(model_path), **{k: model.meta[k] for k in
                                           ("samples", "train_s", "predictor", "estimator")}}
    if ablations:
        for child in ALL_CHILDREN:
            kept = tuple(c for c in ALL_CHILDREN if c is not child)
            variant = train_model(spec, prepared["predictor"], prepared["estimator"],
                                  prepared["val"], cfg, work, children=kept,
                                  label=f"wo-{child}", estimator=False)
            variant.save(ablation_path(model_path, child))
            report[f"wo-{child}"] = variant.meta["train_s"]
    return report


EVAL_SPLITS = ("val", "test")


def run_evaluation(model_path: Path, data_dir: Path, out: Path, split: str = "test"
                   ) -> dict[str, Any]:
    """The paper's figures for a model on one held-out split, written to ``out``.

    ``split`` is ``"test"`` (the reported figures) or ``"val"`` (the validation split that
    also stops training early: model choices are made there, never on test). The summary
    keys keep their ``test_`` names either way and ``split`` says which split it was.
    """
    if split not in EVAL_SPLITS:
        raise InputError("--split", "", f"must be one of {', '.join(EVAL_SPLITS)}, got "
                                        f"{split!r}")
    model = TrajectoryModel.load(model_path)
    ds = _open(data_dir)
    test = ds.split(split, SPLIT_FRACTIONS)
    if len(test) == 0:
        raise InputError(str(data_dir), "", f"the {split} split is empty")
    arrays, labels = load_arrays(ds, test, model.spec)
    data = prepare_split(model.spec, arrays)
    errors = expert_results(model, data)
    full = variant_row(model, data, errors, None)
    summary: dict[str, Any] = {
        "model": str(model_path), "data": str(data_dir), "split": split,
        "test_samples": int(len(test)),
        "test_episodes": len(set(arrays.episode.tolist())),
        **headline(errors, model.spec.threshold_m)}
    summary["episode_bootstrap"] = episode_bootstrap(errors, arrays.episode,
                                                     model.spec.threshold_m)
    summary["ablation"] = {"full": full}
    for child in ALL_CHILDREN:
        path = ablation_path(Path(model_path), child)
        if path.exists():
            variant = TrajectoryModel.load(path)
            summary["ablation"][f"w/o {child}"] = variant_row(
                variant, data, expert_results(variant, data), full["mean_log_likelihood"])
    summary["curves"] = curves(errors, model.spec.threshold_m)
    summary["horizons_s"] = model.spec.horizons_s.tolist()
    summary["by_class"] = by_class(errors, {k: labels[k] for k in LABELS})
    out.mkdir(parents=True, exist_ok=True)
    summary["plots"] = plots(errors, summary, labels["accel"], model.spec.horizons_s, out)
    write_evaluation(summary, out)
    return summary
