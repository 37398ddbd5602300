"""KPIs on hand-made rows, and `testbed regress` (exact and statistical modes)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from testbed.battery.regress import compare, current_of, load_baseline, write_baseline
from testbed.cli import main
from testbed.errors import InputError
from testbed.metrics.kpis import battery_kpis, kpis, rate


def _row(job: str, mode: str, *, collision: bool = False, interventions: int = 0,
         warnings: int = 0, first: float | None = None, duration: float = 30.0,
         cls: str = "four_way_signalised/left", failed: bool = False) -> dict[str, Any]:
    return {"job_id": job, "mode": mode, "failed": failed, "scenario_class": cls,
            "driver_profile": "distracted", "collision": collision,
            "outcome": "collision" if collision else "goal", "hazardous": collision,
            "interventions": interventions, "warnings": warnings,
            "first_intervention_s": first, "duration_s": duration, "distance_m": 200.0,
            "min_ttc_s": 2.0, "intervention_magnitude": 0.1 * interventions,
            "intervention_s": 0.5 * interventions, "mpc_solves": 5 * interventions,
            "mpc_failures": 0, "mpc_fallbacks": 0, "mpc_solve_ms": [1.0] * 5 * interventions}


def _pairs() -> list[dict[str, Any]]:
    rows = []
    # job a: driver alone collides at 20 s, assisted intervenes at 17.5 s and does not
    rows += [_row("a", "driver-only", collision=True, duration=20.0),
             _row("a", "assisted", interventions=1, first=17.5)]
    # job b: driver alone collides, assisted collides too
    rows += [_row("b", "driver-only", collision=True), _row("b", "assisted", collision=True)]
    # job c: safe, assisted intervenes (a nuisance) and warns
    rows += [_row("c", "driver-only"), _row("c", "assisted", interventions=2, warnings=1,
                                             first=5.0)]
    # job d: safe, assisted collides (induced)
    rows += [_row("d", "driver-only"), _row("d", "assisted", collision=True)]
    # job e: safe both; job f: assisted failed (no pair)
    rows += [_row("e", "driver-only"), _row("e", "assisted", cls="roundabout/left")]
    rows += [_row("f", "driver-only"), _row("f", "assisted", failed=True)]
    return rows


def test_paired_rates_follow_the_contract() -> None:
    k = kpis(_pairs())
    assert (k["episodes"], k["failed_episodes"], k["pairs"]) == (12, 1, 5)
    assert (k["pair_collision_rate"]["k"], k["pair_collision_rate"]["n"]) == (2, 5)
    assert (k["collision_prevented_rate"]["k"], k["collision_prevented_rate"]["n"]) == (1, 2)
    assert (k["induced_rate"]["k"], k["induced_rate"]["n"]) == (1, 3)
    assert (k["nuisance_no_collision_rate"]["k"], k["nuisance_no_collision_rate"]["n"]) == (1, 3)
    assert (k["intervention_rate"]["k"], k["intervention_rate"]["n"]) == (2, 5)
    assert (k["warning_rate"]["k"], k["warning_rate"]["n"]) == (1, 5)
    assert (k["collision_rate"]["k"], k["collision_rate"]["n"]) == (2, 5)
    assert k["lead_time_s"] == 2.5
    assert k["interventions_per_km"] == pytest.approx(3 / 1.0)  # 5 assisted x 200 m
    assert k["mpc_solves"] == 15
    assert k["mpc_p99_ms"] == 1.0


def test_by_class_and_by_profile() -> None:
    k = battery_kpis(_pairs())
    assert set(k["by_class"]) == {"four_way_signalised/left", "roundabout/left"}
    assert k["by_class"]["roundabout/left"]["pairs"] == 0  # its halves are in two classes
    assert set(k["by_profile"]) == {"distracted"}


def test_rate_without_samples_has_no_value() -> None:
    assert rate(0, 0) == {"value": None, "low": None, "high": None, "n": 0, "k": 0}


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 500), st.integers(0, 500))
def test_wilson_interval_holds_the_rate(k: int, extra: int) -> None:
    r = rate(k, k + extra)
    if r["n"]:
        assert 0.0 <= r["low"] <= r["value"] <= r["high"] <= 1.0


def _battery_dir(tmp: Path, rows: list[dict[str, Any]], code: str = "c0") -> Path:
    tmp.mkdir(parents=True, exist_ok=True)
    (tmp / "kpis.json").write_text(json.dumps(battery_kpis(rows)))
    (tmp / "battery.json").write_text(json.dumps({
        "name": "t", "sha256": "b0", "model_sha256": None, "code_sha256": code,
        "units": sorted({f"{r['job_id']}-{r['mode']}" for r in rows})}))
    return tmp


def _many(n_jobs: int, intervening: int) -> list[dict[str, Any]]:
    rows = []
    for i in range(n_jobs):
        rows += [_row(f"j{i}", "driver-only"),
                 _row(f"j{i}", "assisted", interventions=int(i < intervening))]
    return rows


def test_exact_mode_reports_any_difference(tmp_path: Path) -> None:
    base = write_baseline(_battery_dir(tmp_path / "a", _many(20, 2)), tmp_path / "b.json")
    same = current_of(_battery_dir(tmp_path / "c", _many(20, 2)))
    mode, checks = compare(base, same)
    assert mode == "exact"
    assert not any(c.regressed for c in checks)
    one_more = current_of(_battery_dir(tmp_path / "d", _many(20, 3)))
    mode, checks = compare(base, one_more)
    assert mode == "exact"
    assert {c.kpi for c in checks if c.regressed and c.group == "overall"} == {
        "intervention_rate", "nuisance_no_collision_rate"}


def test_stat_mode_flags_a_significant_rise_only(tmp_path: Path) -> None:
    base = write_baseline(_battery_dir(tmp_path / "a", _many(40, 2)), tmp_path / "b.json")
    small = current_of(_battery_dir(tmp_path / "c", _many(40, 4), code="c1"))
    mode, checks = compare(base, small)
    assert mode == "stat"
    assert not any(c.regressed for c in checks)  # 2/40 -> 4/40 is noise
    big = current_of(_battery_dir(tmp_path / "d", _many(40, 20), code="c1"))
    _, checks = compare(base, big)
    bad = {c.kpi for c in checks if c.regressed and c.group == "overall"}
    assert bad == {"intervention_rate", "nuisance_no_collision_rate"}
    fewer = current_of(_battery_dir(tmp_path / "e", _many(40, 0), code="c1"))
    _, checks = compare(base, fewer)
    # nuisance only gets worse upwards; 2/40 -> 0/40 is not significant either way
    assert not any(c.regressed for c in checks)
    with pytest.raises(InputError, match="code_sha256"):
        compare(base, big, mode="exact")


def test_regress_cli_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a = _battery_dir(tmp_path / "a", _many(40, 2))
    baseline = tmp_path / "base" / "b.json"
    assert main(["regress", str(a), "--baseline", str(baseline), "--update"]) == 0
    assert load_baseline(baseline)["overall"]["intervention_rate"]["k"] == 2
    assert main(["regress", str(a), "--baseline", str(baseline)]) == 0
    worse = _battery_dir(tmp_path / "w", _many(40, 25), code="c1")
    capsys.readouterr()
    assert main(["regress", str(worse), "--baseline", str(baseline)]) == 1
    out = capsys.readouterr().out
    assert "REGRESSED" in out
    assert "intervention_rate" in out
    assert main(["regress", str(tmp_path / "nope"), "--baseline", str(baseline)]) == 2
    (tmp_path / "bad.json").write_text("{")
    assert main(["regress", str(a), "--baseline", str(tmp_path / "bad.json")]) == 2
    assert main(["regress", str(a), "--baseline", str(baseline), "--alpha", "2"]) == 2
