"""End to end: the smoke battery run into logs and cut into a dataset, then resumed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from testbed.battery.spec import plan
from testbed.experiments.dataset import build_dataset
from testbed.logs.dataset_cut import CutOptions
from testbed.logs.dataset_store import Dataset

SMOKE = Path(__file__).resolve().parents[1] / "scenarios" / "batteries" / "smoke.yaml"


@pytest.mark.slow
def test_smoke_battery_to_dataset_and_resume(tmp_path: Path) -> None:
    _battery, jobs = plan(SMOKE)
    out = tmp_path / "ds"
    options = CutOptions(images=False)
    manifest = build_dataset(SMOKE, out, options=options, shard_size=64, workers=2)
    assert manifest["failed_jobs"] == []
    assert [s["job_id"] for s in manifest["sources"]] == [j.id for j in jobs]
    ds = Dataset(out)
    assert len(ds) == manifest["samples"] > 50
    meta = ds.metadata()
    assert set(meta.column("job_id").to_pylist()) == {j.id for j in jobs}
    assert set(meta.column("mode").to_pylist()) == {"driver-only"}
    assert "roundabout" in set(meta.column("intersection").to_pylist())
    future = ds.take(["future_xy"], np.arange(len(ds)))["future_xy"]
    assert np.isfinite(future).all()
    # driving forward: 3 s ahead lies ahead of the car, within 3 s at 20 m/s
    assert (future[:, -1, 0] > -1.0).all()
    assert (np.hypot(*future[:, -1].T) < 60.0).all()
    logs = sorted((out / "logs").rglob("episode.mcap"))
    assert len(logs) == len(jobs)
    stamps = [p.stat().st_mtime_ns for p in logs]
    shards = {p.name: p.read_bytes() for p in (out / "shards").rglob("*.npy")}
    (out / "manifest.json").unlink()  # as if interrupted after the last shard
    again = build_dataset(SMOKE, out, options=options, shard_size=64, workers=2)
    assert again == manifest
    assert [p.stat().st_mtime_ns for p in logs] == stamps  # no episode was rerun
    assert {p.name: p.read_bytes() for p in (out / "shards").rglob("*.npy")} == shards
