"""CI's regression test on intervention rates: the regression battery against its
committed baseline (``results/baselines/regression.json``).

Statistical mode always (Fisher exact tests, see ``testbed.battery.regress``): CI runs on
machines whose CPUs may round floating point differently from the one that wrote the
baseline, so exact equality is not a fair demand here. Rewrite the baseline after an
intended change with::

    testbed battery scenarios/batteries/regression.yaml --out out/regression --workers 2
    testbed regress out/regression --baseline results/baselines/regression.json --update
"""

from __future__ import annotations

from pathlib import Path

from testbed.battery.regress import compare, current_of, load_baseline, table
from testbed.battery.runner import run_battery

ROOT = Path(__file__).resolve().parents[1]
BATTERY = ROOT / "scenarios" / "batteries" / "regression.yaml"
BASELINE = ROOT / "results" / "baselines" / "regression.json"


def test_intervention_rates_have_not_regressed(tmp_path: Path) -> None:
    out = tmp_path / "regression"
    run_battery(BATTERY, out, workers=2, report=False)
    baseline, current = load_baseline(BASELINE), current_of(out)
    assert current["overall"]["failed_episodes"] == 0
    assert current["overall"]["pairs"] == baseline["overall"]["pairs"]
    _, checks = compare(baseline, current, mode="stat")
    bad = [c for c in checks if c.regressed]
    assert not bad, "\n" + table(bad)
