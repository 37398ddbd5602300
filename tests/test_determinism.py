"""Same scenario and seed in two separate processes: byte-identical outputs."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "scenarios" / "library" / "four_way_signalised.yaml"


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("testbed-cache")


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory, cache_dir: Path) -> dict[str, Path]:
    """Three episodes, each in its own process: seed 0 twice and seed 1 once.

    The second seed-0 run starts from a different working directory with a different
    hash seed, so neither may leak into the results.
    """
    root = tmp_path_factory.mktemp("runs")
    out: dict[str, Path] = {}
    for label, seed, cwd, hashseed in (("a", 0, REPO, "0"), ("b", 0, root, "12345"),
                                       ("c", 1, REPO, "0")):
        env = dict(os.environ, TESTBED_CACHE=str(cache_dir), MPLBACKEND="Agg",
                   PYTHONHASHSEED=hashseed)
        dest = root / label
        proc = subprocess.run([sys.executable, "-m", "testbed.cli", "run", str(SCENARIO),
                               "--seed", str(seed), "--out", str(dest)],
                              cwd=cwd, env=env, capture_output=True, text=True, timeout=300,
                              check=False)
        assert proc.returncode == 0, proc.stderr
        out[label] = dest
    return out


@pytest.mark.parametrize("name", ["summary.json", "trace.csv", "episode.mcap"])
def test_same_seed_is_byte_identical(runs: dict[str, Path], name: str) -> None:
    a = (runs["a"] / name).read_bytes()
    b = (runs["b"] / name).read_bytes()
    assert a, name
    assert a == b


def test_different_seed_gives_a_different_trace(runs: dict[str, Path]) -> None:
    assert (runs["a"] / "trace.csv").read_bytes() != (runs["c"] / "trace.csv").read_bytes()
    assert (runs["a"] / "summary.json").read_bytes() != \
        (runs["c"] / "summary.json").read_bytes()


def test_trace_is_not_trivially_constant(runs: dict[str, Path]) -> None:
    # guard against a vacuous comparison: the ego moves and its speed changes
    rows = (runs["a"] / "trace.csv").read_text().splitlines()
    header = rows[0].split(",")
    x = [r.split(",")[header.index("x_m")] for r in rows[1:]]
    v = [r.split(",")[header.index("speed_mps")] for r in rows[1:]]
    assert len(rows) > 50
    assert len(set(x)) > 50
    assert len(set(v)) > 10
