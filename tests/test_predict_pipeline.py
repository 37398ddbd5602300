"""testbed dataset -> train -> evaluate on small synthetic logs: files, keys, errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from test_dataset import _pose_circle, _pose_line, write_log

from testbed.cli import main
from testbed.experiments.dataset import build_dataset
from testbed.logs.dataset_cut import CutOptions
from testbed.predict.model import ModelSpec
from testbed.predict.networks import ALL_CHILDREN, NetworkConfig
from testbed.predict.pipeline import ablation_path, run_evaluation, run_training
from testbed.predict.train import TrainConfig

SPEC = ModelSpec(image_size=(16, 12), samples=4,
                 network=NetworkConfig(image_channels=(4, 8), image_features=4,
                                       trunk_widths=(32, 32)))
SUMMARY_KEYS = {"test_samples", "variational_l2_3s_m", "odometry_l2_3s_m", "mixture_l2_3s_m",
                "oracle_l2_3s_m", "better_expert_picked_share", "uncertain_detected_share",
                "certain_undershoot_share", "ablation"}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("pipe")
    for i in range(30):
        pose = _pose_line if i % 2 else (lambda k, r=15.0 + i: _pose_circle(k, radius=r))
        write_log(root / "logs" / f"ep{i}" / "episode.mcap", n_ticks=90, pose=pose, seed=i,
                  images=(12, 16), speed=10.0 if i % 2 else 8.0,  # the poses' speeds
                  profile=("attentive", "distracted")[i % 2])
    out = root / "data"
    build_dataset(root / "logs", out, options=CutOptions(every_s=0.5), workers=1)
    return out


def test_train_then_evaluate(dataset: Path, tmp_path: Path) -> None:
    model = tmp_path / "m.pt"
    report = run_training(dataset, model, spec=SPEC, ablations=True,
                          cfg=TrainConfig(epochs=2, batch_size=32, patience=5, threads=1))
    assert model.is_file()
    assert set(report["samples"]) == {"predictor", "estimator", "validation"}
    for child in ALL_CHILDREN:
        assert ablation_path(model, child).is_file()
    # the same command again resumes from the finished checkpoints instead of retraining
    ckpt = tmp_path / ".m.work" / "full-predictor.ckpt"
    stamp = ckpt.stat().st_mtime_ns
    again = run_training(dataset, tmp_path / "m.pt", spec=SPEC,
                         cfg=TrainConfig(epochs=2, batch_size=32, patience=5, threads=1))
    assert ckpt.stat().st_mtime_ns == stamp
    assert again["predictor"]["history"] == report["predictor"]["history"]
    out = tmp_path / "eval"
    s = run_evaluation(model, dataset, out)
    assert set(s) >= SUMMARY_KEYS
    assert s["test_samples"] > 0
    assert set(s["ablation"]) == {"full", *(f"w/o {c}" for c in ALL_CHILDREN)}
    assert s["ablation"]["full"]["info_gain"] is None
    assert all(math.isfinite(r["info_gain"]) for k, r in s["ablation"].items() if k != "full")
    assert json.loads((out / "summary.json").read_text())["test_samples"] == s["test_samples"]
    for name in ("evaluation.md", "temporal.png", "error_histogram.png",
                 "error_vs_acceleration.png"):
        assert (out / name).stat().st_size > 0, name
    # the odometry expert is exact on these constant-turn-rate drives
    assert s["odometry_l2_3s_m"] < 0.05
    assert s["split"] == "test"
    assert set(s["episode_bootstrap"]) == {"detected_p5", "undershoot_p5"}
    assert main(["evaluate", "--model", str(model), "--data", str(dataset),
                 "--out", str(tmp_path / "val"), "--split", "val"]) == 0
    v = json.loads((tmp_path / "val" / "summary.json").read_text())
    assert v["split"] == "val"
    assert set(v) >= SUMMARY_KEYS
    assert (tmp_path / "val" / "evaluation.md").read_text().startswith(
        "# Predictor evaluation\n\nValidation split")


def test_cli_errors_name_the_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "m.pt")]) == 2
    assert "none" in capsys.readouterr().err
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"junk")
    assert main(["evaluate", "--model", str(bad), "--data", str(tmp_path),
                 "--out", str(tmp_path / "e")]) == 2
    assert "bad.pt" in capsys.readouterr().err
    assert main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "m.pt"),
                 "--epochs", "0"]) == 2
    with pytest.raises(SystemExit) as exc:  # argparse rejects an unknown split
        main(["evaluate", "--model", str(bad), "--data", str(tmp_path),
              "--out", str(tmp_path / "e"), "--split", "train"])
    assert exc.value.code == 2


def test_episode_bootstrap_draws_whole_episodes() -> None:
    import numpy as np

    from testbed.predict.evaluate import Errors, episode_bootstrap

    # 20 episodes of 50 samples, one horizon; both experts' true error 3 m (uncertain).
    # Episodes 0-9 are detected (estimate 3 m), 10-19 are missed (1 m): the share is 50 %.
    true = np.full((1000, 2, 1), 3.0)
    est = np.where(np.repeat(np.arange(20), 50)[:, None, None] < 10, 3.0, 1.0) * np.ones(
        (1000, 2, 1))
    episodes = np.repeat(np.arange(20), 50)
    b = episode_bootstrap(Errors(true, est), episodes, 2.54, resamples=2000)
    # Whole episodes drawn (20 coin flips, sd 11 points): the 5th percentile is near
    # 50 - 1.645 * 11 = 32 %; drawing samples (1000 flips) would give 47 %.
    assert 0.25 < b["detected_p5"] < 0.40
    assert b["undershoot_p5"] is None  # no certain case at all
    assert episode_bootstrap(Errors(true, est), episodes, 2.54, resamples=2000) == b
