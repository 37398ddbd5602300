"""Paired runs: driver-only against assisted from the same seed, and their rates."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from testbed.loop.paired import pair_record
from testbed.metrics.pairs import pair_rates

REPO = Path(__file__).resolve().parents[1]
#: A distracted driver turning left from the minor road of the unsignalised crossroads
#: (across the oncoming lane and the crossing traffic) collides at seed 2 when alone.
KNOWN = REPO / "scenarios" / "library" / "four_way_unsignalised.yaml"
KNOWN_SEED = 2


def _summary(collision: bool, hazardous: bool, duration: float = 20.0,
             **extra: object) -> dict[str, object]:
    return {"scenario": "s", "seed": 0, "driver_profile": "distracted",
            "intersection": "x", "manoeuvre": "left", "outcome":
            "collision" if collision else "goal", "collision": collision,
            "collision_with": "bg1" if collision else None, "hazardous": hazardous,
            "min_ttc_s": 0.0 if collision else 2.0, "duration_s": duration, **extra}


def _assisted(collision: bool, hazardous: bool, first: float | None, n: int
              ) -> dict[str, object]:
    return _summary(collision, hazardous, interventions=n, intervention_s=0.1 * n * 5,
                    intervention_magnitude=0.01 * n, warnings=0, first_intervention_s=first,
                    predictor="odometry-ctrv")


def test_prevented_collision_and_its_lead_time() -> None:
    rec = pair_record(_summary(True, True, duration=21.5), _assisted(False, False, 18.3, 1))
    assert rec["prevented"]
    assert rec["made_safe"]
    assert not rec["induced"]
    assert rec["lead_time_s"] == pytest.approx(3.2)
    assert rec["driver_only_collision_s"] == 21.5


def test_induced_collision_and_no_lead_time_without_a_counterfactual_collision() -> None:
    rec = pair_record(_summary(False, False), _assisted(True, True, 5.0, 2))
    assert rec["induced"]
    assert not rec["prevented"]
    assert not rec["made_safe"]
    assert rec["lead_time_s"] is None
    # an intervention only after the counterfactual collision time has no lead
    late = pair_record(_summary(True, True, duration=10.0), _assisted(False, True, 12.0, 1))
    assert late["prevented"]
    assert not late["made_safe"]
    assert late["lead_time_s"] is None


def test_rates_count_hazardous_and_nuisance_pairs() -> None:
    pairs = [pair_record(_summary(True, True), _assisted(False, False, 15.0, 1)),
             pair_record(_summary(False, True), _assisted(False, True, 3.0, 1)),
             pair_record(_summary(False, False), _assisted(False, False, 4.0, 1)),
             pair_record(_summary(False, False), _assisted(False, False, None, 0)),
             pair_record(_summary(False, False), _assisted(True, True, None, 0))]
    r = pair_rates(pairs)
    assert r["hazardous"] == 2
    assert r["made_safe_rate"]["value"] == 0.5  # type: ignore[index]
    assert r["no_collision_rate"]["value"] == 1.0  # type: ignore[index]
    assert r["collision_prevented_rate"]["value"] == 1.0  # type: ignore[index]
    assert r["induced_rate_all_pairs"]["k"] == 1  # type: ignore[index]
    assert r["induced_rate_all_pairs"]["n"] == 5  # type: ignore[index]
    assert r["nuisance_rate"]["k"] == 1  # type: ignore[index]
    assert r["nuisance_rate"]["n"] == 3  # type: ignore[index]


@pytest.mark.slow
def test_distracted_left_turn_collision_is_prevented(tmp_path: Path) -> None:
    """Closed-loop known answer: alone, the distracted driver turns left into traffic and
    collides; with the co-pilot, the same seed ends without a collision."""
    raw = yaml.safe_load(KNOWN.read_text())
    raw["driver"] = {"profile": "distracted"}
    raw["sensors"] = {"cameras": False}
    scenario = tmp_path / "known.yaml"
    scenario.write_text(yaml.safe_dump(raw))
    out = tmp_path / "pair"
    env = dict(os.environ, TESTBED_CACHE=str(tmp_path / "cache"), MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, "-m", "testbed.cli", "run", str(scenario),
                           "--seed", str(KNOWN_SEED), "--paired", "--out", str(out)],
                          env=env, capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr
    rec = json.loads((out / "paired.json").read_text())
    assert rec["driver_only_collision"] is True
    assert rec["assisted_collision"] is False
    assert rec["prevented"] is True
    assert rec["induced"] is False
    assert rec["lead_time_s"] is not None
    assert rec["lead_time_s"] > 0.5
    for side in ("driver-only", "assisted"):
        assert {"summary.json", "episode.mcap", "trace.csv", "timing.json"} <= {
            p.name for p in (out / side).iterdir()}
    assisted = json.loads((out / "assisted" / "summary.json").read_text())
    assert assisted["mode"] == "assisted"
    assert assisted["interventions"] >= 1
