"""Training samples: known-answer cutting, shards and manifest, determinism, resume, errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import testbed.logs.dataset_store as store
from testbed.cli import main
from testbed.datatypes import CanFrame, EgoState, GnssFrame, ImuFrame, SensorFrame
from testbed.errors import InputError
from testbed.experiments.dataset import build_dataset
from testbed.logs import EpisodeLogWriter, read_log
from testbed.logs.dataset_cut import CutOptions, cut_episode
from testbed.logs.dataset_store import Dataset
from testbed.logs.writer import TOPIC_META, TOPIC_SUMMARY

STEP = 0.1
NO_IMAGES = CutOptions(images=False)


def _pose_line(k: int, speed: float = 10.0, heading: float = math.radians(30)
               ) -> tuple[float, float, float, float]:
    d = speed * k * STEP
    return 5.0 + d * math.cos(heading), -3.0 + d * math.sin(heading), heading, 0.0


def _pose_circle(k: int, radius: float = 20.0, speed: float = 8.0
                 ) -> tuple[float, float, float, float]:
    w = speed / radius
    a = w * k * STEP  # counter-clockwise around (0, 0)
    return radius * math.cos(a), radius * math.sin(a), math.atan2(math.cos(a), -math.sin(a)), w


def write_log(path: Path, n_ticks: int = 120, pose=_pose_line, *, seed: int = 0,
              images: tuple[int, int] | None = None, can_dropout: range = range(0),
              profile: str = "attentive", speed: float = 10.0) -> Path:
    """A synthetic episode log: ego poses from ``pose(k)``, sensors every tick."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with EpisodeLogWriter(path) as log:
        for k in range(n_ticks):
            t = k * STEP
            x, y, h, w = pose(k)
            if k == 0:
                log.write_json(TOPIC_META, t, {
                    "scenario": "synthetic", "seed": seed, "backend": "sumo",
                    "mode": "driver-only", "intersection": "four_way_signalised",
                    "manoeuvre": "straight", "driver_profile": profile, "weather": "clear",
                    "step_s": STEP, "faults": []})
            log.write_ego(t, EgoState(x, y, h, speed, yaw_rate_radps=w))
            dropped = k in can_dropout
            nan = math.nan
            can = CanFrame(nan, nan, nan, nan, valid=False) if dropped else \
                CanFrame(0.01 * k, 0.2, 0.0, speed)
            imgs = None
            if images is not None:
                hh, ww = images
                imgs = {name: np.full((hh, ww, 3), (10 * i + k) % 256, dtype=np.uint8)
                        for i, name in enumerate(("front", "left", "right"))}
            log.write_sensors(SensorFrame(
                t, can, ImuFrame(w, 0.0, speed * w, speed), GnssFrame(x, y, h),
                np.zeros((1, 2)), np.zeros(1), imgs,
                ("can_dropout",) if dropped else ()))
        log.write_json(TOPIC_SUMMARY, (n_ticks - 1) * STEP, {"outcome": "goal"})
    return path


def _cut(path: Path, options: CutOptions = NO_IMAGES, **kw: object):
    return cut_episode(read_log(path), options, episode_id="e", log_name=path.name, **kw)


def test_straight_line_future_is_one_metre_per_tick_ahead(tmp_path: Path) -> None:
    got = _cut(write_log(tmp_path / "a.mcap", n_ticks=120))
    # ticks 0..119: prediction ticks are multiples of 5 with 30 ticks either side: 30..85
    assert got.meta["time_s"] == pytest.approx([k * STEP for k in range(30, 90, 5)])
    assert len(got) == 12
    fut, past = got.arrays["future_xy"], got.arrays["past_xy"]
    assert fut.shape == (12, 30, 2)
    assert past.shape == (12, 31, 2)
    want_fut = np.stack([np.arange(1, 31, dtype=float), np.zeros(30)], axis=1)
    want_past = np.stack([np.arange(-30, 1, dtype=float), np.zeros(31)], axis=1)
    np.testing.assert_allclose(fut, np.broadcast_to(want_fut, fut.shape), atol=1e-5)
    np.testing.assert_allclose(past, np.broadcast_to(want_past, past.shape), atol=1e-5)
    assert got.arrays["can"].shape == (12, 31, 4)
    assert got.arrays["can_valid"].all()
    np.testing.assert_allclose(got.arrays["can"][0, -1], [0.3, 0.2, 0.0, 10.0], atol=1e-6)
    assert got.meta["speed_mps"][0] == 10.0
    assert got.meta["class_name"][0] == "four_way_signalised/straight/attentive/clear"
    assert got.meta["outcome"][0] == "goal"


def test_circle_rotates_into_the_ego_frame(tmp_path: Path) -> None:
    r, v = 20.0, 8.0
    got = _cut(write_log(tmp_path / "c.mcap", n_ticks=100,
                         pose=lambda k: _pose_circle(k, r, v), speed=v))
    w = v / r
    tau = np.arange(1, 31) * STEP
    want = np.stack([r * np.sin(w * tau), r * (1 - np.cos(w * tau))], axis=1)  # turning left
    for fut in got.arrays["future_xy"]:
        np.testing.assert_allclose(fut, want, atol=1e-4)
    tp = np.arange(-30, 1) * STEP
    want_past = np.stack([r * np.sin(w * tp), r * (1 - np.cos(w * tp))], axis=1)
    np.testing.assert_allclose(got.arrays["past_xy"][3], want_past, atol=1e-4)
    np.testing.assert_allclose(got.arrays["imu"][0, -1, 0], w, rtol=1e-6)


def test_invalid_can_frames_stay_nan_with_their_flag(tmp_path: Path) -> None:
    got = _cut(write_log(tmp_path / "n.mcap", can_dropout=range(40, 46)))
    t = np.array(got.meta["time_s"])
    j = int(np.argmin(abs(t - 4.5)))  # window 1.5..4.5 s holds the dropout at 4.0..4.5
    can, valid = got.arrays["can"][j], got.arrays["can_valid"][j]
    assert (~valid).sum() == 6
    assert np.isnan(can[~valid]).all()
    assert np.isfinite(can[valid]).all()
    assert got.meta["faults_active"][int(np.argmin(abs(t - 4.0)))] == ["can_dropout"]


def _episodes(root: Path, n: int = 4, **kw: object) -> Path:
    for i in range(n):
        write_log(root / f"ep{i}" / "episode.mcap", n_ticks=100 + 10 * i, seed=i, **kw)
    return root


def _files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes()
            for p in sorted((root / "shards").rglob("*")) if p.is_file()}


def test_shards_and_manifest_round_trip(tmp_path: Path) -> None:
    src = _episodes(tmp_path / "logs", images=(12, 16))
    manifest = build_dataset(src, tmp_path / "ds", shard_size=20)
    ds = Dataset(tmp_path / "ds")
    per_log = [8 + 2 * i for i in range(4)]  # (ticks - 60) / 5 + 1, rounded down
    assert len(ds) == manifest["samples"] == sum(per_log)
    assert [s["samples"] for s in manifest["shards"]] == [20, 20, sum(per_log) - 40]
    assert [s["samples"] for s in manifest["sources"]] == per_log
    assert manifest["fields"]["images"]["shape"] == [3, 12, 16, 3]
    shard = ds.shard(0)
    assert isinstance(shard["past_xy"], np.memmap)
    assert shard["images"].shape == (20, 3, 12, 16, 3)
    assert shard["images"].dtype == np.uint8
    # JPEG is lossy, but a flat grey survives to within a couple of levels.
    assert abs(int(shard["images"][0, 1, 5, 5, 0]) - (10 + 30) % 256) <= 2
    assert shard["image_valid"].all()
    meta = ds.metadata()
    assert meta.num_rows == len(ds)
    assert meta.column("sample").to_pylist() == list(range(len(ds)))
    assert set(meta.column("seed").to_pylist()) == {0, 1, 2, 3}
    idx = np.array([43, 3, 21])
    got = ds.take(["future_xy", "images"], idx)
    np.testing.assert_array_equal(got["future_xy"][1], ds.shard(0)["future_xy"][3])
    np.testing.assert_array_equal(got["future_xy"][0], ds.shard(2)["future_xy"][3])
    small = build_dataset(src, tmp_path / "small", options=CutOptions(image_size=(8, 6)))
    assert small["fields"]["images"]["shape"] == [3, 6, 8, 3]


def test_same_logs_and_options_give_byte_identical_shards(tmp_path: Path) -> None:
    src = _episodes(tmp_path / "logs", images=(12, 16))
    a = build_dataset(src, tmp_path / "a", shard_size=16)
    b = build_dataset(src, tmp_path / "b", shard_size=16, workers=2)
    assert _files(tmp_path / "a") == _files(tmp_path / "b")
    assert a == b
    assert (tmp_path / "a" / "manifest.json").read_bytes() == \
        (tmp_path / "b" / "manifest.json").read_bytes()


def test_resume_after_an_interruption(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    src = _episodes(tmp_path / "logs", n=5)
    build_dataset(src, tmp_path / "whole", options=NO_IMAGES, shard_size=7)
    real = store.write_shard
    calls = {"n": 0}

    def dying(*args: object, **kwargs: object) -> object:
        calls["n"] += 1
        if calls["n"] == 4:
            # killed mid-shard: a temp directory is left behind, not a finished shard
            (tmp_path / "cut" / "shards" / ".shard-00003.tmp").mkdir()
            raise KeyboardInterrupt
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(store, "write_shard", dying)
    with pytest.raises(KeyboardInterrupt):
        build_dataset(src, tmp_path / "cut", options=NO_IMAGES, shard_size=7)
    assert not (tmp_path / "cut" / "manifest.json").exists()
    with pytest.raises(InputError):
        Dataset(tmp_path / "cut")
    monkeypatch.setattr(store, "write_shard", real)
    resumed = []
    monkeypatch.setattr(store, "write_shard", lambda *a, **k: resumed.append(a[1]) or real(
        *a, **k))
    build_dataset(src, tmp_path / "cut", options=NO_IMAGES, shard_size=7)
    assert resumed[0] == 3  # shards 0-2 were kept
    assert _files(tmp_path / "cut") == _files(tmp_path / "whole")


def test_split_is_by_episode(tmp_path: Path) -> None:
    src = tmp_path / "logs"
    for i in range(30):
        write_log(src / f"ep{i:02d}.mcap", n_ticks=70, seed=i)
    build_dataset(src, tmp_path / "ds", options=NO_IMAGES, shard_size=13)
    ds = Dataset(tmp_path / "ds")
    episodes = np.array(ds.metadata().column("episode_id").to_pylist())
    parts = {name: ds.split(name) for name in ("train", "val", "test")}
    assert sum(len(p) for p in parts.values()) == len(ds)
    seen = [set(episodes[p]) for p in parts.values()]
    assert not (seen[0] & seen[1])
    assert not (seen[0] & seen[2])
    assert not (seen[1] & seen[2])
    assert len(seen[0]) > len(seen[1])


def test_errors_name_what_is_wrong(tmp_path: Path) -> None:
    src = _episodes(tmp_path / "logs", n=2)
    with pytest.raises(InputError, match="source not found"):
        build_dataset(tmp_path / "nope", tmp_path / "o")
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(InputError, match="not an episode log"):
        build_dataset(tmp_path / "notes.txt", tmp_path / "o")
    with pytest.raises(InputError, match="no camera images"):
        build_dataset(src, tmp_path / "o")
    assert not (tmp_path / "o").exists()  # a refused build writes nothing
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no finished episode logs"):
        build_dataset(tmp_path / "empty", tmp_path / "o")
    bad = tmp_path / "bad" / "episode.mcap"
    write_log(bad)
    data = bytearray(bad.read_bytes())
    data[1000] ^= 0xFF  # inside the first chunk: its CRC fails
    bad.write_bytes(bytes(data))
    with pytest.raises(InputError, match="corrupt log") as info:
        build_dataset(tmp_path / "bad", tmp_path / "o2", options=NO_IMAGES)
    assert str(bad) in str(info.value)


def test_out_holding_another_dataset_is_refused_unless_overwrite(tmp_path: Path) -> None:
    src = _episodes(tmp_path / "logs", n=2)
    build_dataset(src, tmp_path / "ds", options=NO_IMAGES)
    # the same options again: nothing to do
    assert build_dataset(src, tmp_path / "ds", options=NO_IMAGES)["samples"] > 0
    with pytest.raises(InputError, match="different dataset"):
        build_dataset(src, tmp_path / "ds", options=CutOptions(every_s=1.0, images=False))
    got = build_dataset(src, tmp_path / "ds", options=CutOptions(every_s=1.0, images=False),
                        overwrite=True)
    assert Dataset(tmp_path / "ds").manifest["options"]["every_s"] == 1.0
    assert len(Dataset(tmp_path / "ds")) == got["samples"]


def test_partial_logs_are_skipped_and_reported(tmp_path: Path) -> None:
    src = _episodes(tmp_path / "logs", n=2)
    (src / "ep1" / ".episode.mcap.partial").write_bytes(b"unfinished")
    m = build_dataset(src, tmp_path / "ds", options=NO_IMAGES)
    assert m["skipped_partial"] == ["ep1/.episode.mcap.partial"]
    assert [s["log"] for s in m["sources"]] == ["ep0/episode.mcap", "ep1/episode.mcap"]


def test_cli_dataset_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["dataset", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    assert "source not found" in capsys.readouterr().err
    assert main(["dataset", str(tmp_path), "--out", str(tmp_path / "o"),
                 "--image-size", "big"]) == 2
    src = _episodes(tmp_path / "logs", n=1)
    assert main(["dataset", str(src), "--out", str(tmp_path / "o"), "--no-images",
                 "--workers", "1"]) == 0
    manifest = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert manifest["samples"] == 8
    assert not (tmp_path / "o" / "images").exists()
