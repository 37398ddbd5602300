"""Closed-loop episodes on the highway-env backend (``testbed run --backend highway``)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from testbed.cli import main
from testbed.loop.episode import run_episode
from testbed.loop.setup import prepare
from testbed.scenario import Backend, load_scenario

ROOT = Path(__file__).resolve().parents[1]
UNSIG = ROOT / "scenarios" / "library" / "four_way_unsignalised.yaml"


@pytest.mark.slow
def test_cli_run_backend_highway_writes_summary(tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert main(["run", str(UNSIG), "--backend", "highway", "--seed", "0",
                 "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["backend"] == "highway"
    assert summary["intersection"] == "four_way_unsignalised"
    assert summary["manoeuvre"] == "left"
    assert summary["outcome"] in ("goal", "collision", "offroad", "timeout")


def test_cli_refuses_unsupported_network(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                         ) -> None:
    out = tmp_path / "out"
    path = ROOT / "scenarios" / "library" / "roundabout.yaml"
    assert main(["run", str(path), "--backend", "highway", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "network.library" in err
    assert "'roundabout' has no highway-env counterpart" in err
    assert not out.exists()


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_attentive_driver_reaches_the_goal(seed: int) -> None:
    """The route's foe lanes and right of way are right: an attentive driver turning
    left from the minor road gets through highway-env's traffic without a collision."""
    sc = load_scenario(UNSIG)
    sc = replace(sc, traffic=replace(sc.traffic, warmup_s=(5.0, 20.0)))
    setup = prepare(sc, backend=Backend.HIGHWAY, seed=seed)
    s = run_episode(setup).summary
    assert s["outcome"] == "goal", s
    assert not s["collision"]


def test_same_seed_same_summary() -> None:
    sc = load_scenario(UNSIG)
    sc = replace(sc, duration_s=8.0, traffic=replace(sc.traffic, warmup_s=(2.0, 2.0)))
    a = run_episode(prepare(sc, backend=Backend.HIGHWAY, seed=5)).summary
    b = run_episode(prepare(sc, backend=Backend.HIGHWAY, seed=5)).summary
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
