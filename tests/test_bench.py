"""Smoke test of the benchmark command: it runs and writes valid JSON (no timing asserts)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path


def test_bench_quick_writes_valid_json(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    res = subprocess.run([sys.executable, "-m", "testbed.cli", "bench", "--quick", "--out",
                          str(out)], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    data = json.loads(out.read_text())
    for key in ("machine", "real_time_factor", "tick_ms", "reference", "ratio_to_raw"):
        assert key in data
    for stages in data["tick_ms"].values():
        for stage in ("driver", "world", "metrics", "tick"):
            assert 0 < stages[stage]["p50"] <= stages[stage]["p99"]
    for name in ("sumo-driver-only-nocameras-20", "sumo-driver-only-nocameras-70",
                 "sumo-driver-only-nocameras-100"):
        assert data["real_time_factor"][name] > 0
        assert data["ratio_to_raw"][name] > 0
    assert (tmp_path / "bench.md").read_text().startswith("| configuration")
