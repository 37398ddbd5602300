"""Parts of the unified benchmark: the MPC grid and the predictor's throughput (quick runs;
no wall-clock thresholds, only the shape and sanity of the figures)."""

from __future__ import annotations

import itertools
import math

import pytest

from testbed.bench.mpc import mpc_grid
from testbed.control.copilot import CoPilotConfig
from testbed.predict.throughput import predictor_throughput


@pytest.fixture(scope="module")
def grid() -> list[dict[str, object]]:
    return mpc_grid(quick=True)


def test_mpc_grid_has_every_row(grid: list[dict[str, object]]) -> None:
    solvers = list(dict.fromkeys(str(r["solver"]) for r in grid))
    assert len(solvers) == 2  # the co-pilot's solver and the first alternative
    assert solvers[0].startswith(CoPilotConfig().solver.name)
    keys = {(r["solver"], r["N"], r["road_users"]) for r in grid}
    assert keys == set(itertools.product(solvers, (20, 30), (1, 4, 8)))
    assert len(grid) == len(keys)


def test_mpc_grid_figures_are_sane(grid: list[dict[str, object]]) -> None:
    for r in grid:
        for key in ("N", "road_users", "solver", "p50_ms", "p99_ms", "success_rate",
                    "solves", "max_ms", "soft_rate"):
            assert key in r
        assert isinstance(r["solves"], int)
        assert 0 < r["solves"] <= 20
        p50, p99, top = (float(r[k]) for k in ("p50_ms", "p99_ms", "max_ms"))  # type: ignore[arg-type]
        assert 0 < p50 <= p99 <= top
        success, soft = float(r["success_rate"]), float(r["soft_rate"])  # type: ignore[arg-type]
        assert 0.0 <= success <= 1.0
        assert 0.0 <= soft <= success


def test_mpc_grid_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError, match="road_users"):
        mpc_grid(road_users=(0,), quick=True)


def test_predictor_throughput_quick() -> None:
    r = predictor_throughput(None, quick=True)
    inf, train = r["batch_256"], r["training"]
    assert inf["samples_per_s"] > 0
    assert math.isfinite(inf["samples_per_s"])
    assert inf["ms_per_batch"] > 0
    assert train["samples_per_s"] > 0
    assert math.isfinite(train["samples_per_s"])
    assert train["batch_size"] == 256
    assert train["steps"] > 0
