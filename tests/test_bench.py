"""Smoke test of the benchmark command: it runs and writes valid JSON (no timing asserts)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest


def test_bench_quick_writes_valid_json(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    res = subprocess.run([sys.executable, "-m", "testbed.cli", "bench", "--quick", "--out",
                          str(out)], capture_output=True, text=True, timeout=1200)
    assert res.returncode == 0, res.stderr
    data = json.loads(out.read_text())
    for key in ("machine", "real_time_factor", "tick_ms", "budget", "ratio_to_raw", "mpc",
                "predictor", "battery", "memory", "reference", "targets"):
        assert key in data, key
    names = {f"{b}-{m}-{c}-{n}" for b, ns in (("sumo", (20, 100)), ("highway", (20,)))
             for n in ns for m in ("driver-only", "assisted") for c in ("cameras", "nocameras")}
    assert set(data["real_time_factor"]) == names
    for name in names:
        assert data["real_time_factor"][name] > 0
        assert data["ratio_to_raw"][name] > 0
        stages = data["tick_ms_by_config"][name]
        for stage in ("driver", "sensors", "log", "sim_step", "world", "metrics", "tick"):
            assert 0 < stages[stage]["p50"] <= stages[stage]["p99"], (name, stage)
        if "-assisted-" in name:
            for stage in ("predictor", "risk", "gate", "mpc"):
                assert stages[stage]["p99"] > 0, (name, stage)
        if "-cameras-" in name:
            assert stages["camera"]["p50"] > 0
        spread = data["spread"][name]  # one quick seed: its figure is the median
        assert spread["real_time_factor_by_seed"] == [data["real_time_factor"][name]]
        assert spread["steal_s"] is None or spread["steal_s"] >= 0
    assert set(data["tick_ms"]) >= {"predictor", "risk", "camera", "mpc", "tick"}
    rows = {(r["solver"], r["N"], r["road_users"]) for r in data["mpc"]}
    assert {(n, k) for _, n, k in rows} == {(n, k) for n in (20, 30) for k in (1, 4, 8)}
    assert len({s for s, _, _ in rows}) >= 2  # the chosen solver and an alternative
    for r in data["mpc"]:
        assert 0.0 <= r["success_rate"] <= 1.0
    assert data["predictor"]["batch_1"]["p50_ms"] > 0
    assert data["predictor"]["batch_256"]["samples_per_s"] > 0
    assert data["predictor"]["training"]["samples_per_s"] > 0
    assert set(data["battery"]["runs"]) == {"1", "2"}
    assert data["memory"]["battery_worker_peak_rss_mb"] > 0
    assert {"raw-libsumo-20", "raw-libsumo-100", "raw-highway-env-20"} <= set(data["reference"])
    assert all({"claim", "value", "target", "met"} <= set(t) for t in data["targets"])
    assert (tmp_path / "bench.md").read_text().startswith("# testbed bench")


def test_machine_ceiling_measures_two_processes_against_one() -> None:
    from testbed.bench.battery import machine_ceiling

    c = machine_ceiling(0.2)
    assert c["alone_s"] > 0
    assert len(c["two_at_once_s"]) == 2
    # the figure is what it says: the time alone over the slower of the two at once
    assert c["efficiency"] > 0
    assert c["efficiency"] == pytest.approx(c["alone_s"] / max(c["two_at_once_s"]), rel=0.1)
    if c["steal_s"] is not None:
        assert c["steal_s"]["alone"] >= 0
        assert c["steal_s"]["two_at_once"] >= 0
