"""A battery's KPIs (ARCHITECTURE.md's contract), overall and per scenario class.

Computed from the rows of ``episodes.parquet`` (one per episode and mode). A *pair* is a
job whose driver-only and assisted episodes both finished; the paired rates use pairs
only, the per-mode figures every finished episode of that mode.

Rates, each ``{"value", "low", "high", "n", "k"}`` with the 95 % Wilson interval
(:mod:`testbed.metrics.rates`; ``value`` None when ``n`` is 0):

- ``pair_collision_rate``: pairs whose driver-only episode collided over all pairs
  (``n`` 0 without pairs: ``driver_only_collision_rate`` counts every driver-only episode);
- ``collision_prevented_rate``: pairs whose driver-only episode collided and whose
  assisted episode did not, over the pairs whose driver-only episode collided (the same
  definition as the paired evaluation's key of that name);
- ``induced_rate``: pairs where the assisted episode collided, over the pairs whose
  driver-only episode did not (the chance that the co-pilot turns a safe drive into a
  collision);
- ``intervention_rate``: assisted episodes with at least one intervention;
- ``nuisance_no_collision_rate``: pairs whose driver-only episode did not collide and
  whose assisted episode had an intervention (the paired evaluation's
  ``nuisance_rate`` leaves out near misses as well);
- ``warning_rate``: assisted episodes with at least one warning;
- ``collision_rate``: collisions over the assisted episodes (``n`` 0 without any);
  ``driver_only_collision_rate``: collisions over the driver-only episodes;
- ``offroad_rate``: assisted episodes that left the road.

Counts and means: ``episodes`` (rows), ``failed_episodes``, ``pairs``,
``interventions_per_km`` (assisted interventions per assisted km), intervention
magnitude and duration means, ``lead_time_s`` (median lead of the first intervention
before the counterfactual collision), ``min_ttc_s`` (median per mode), MPC solve time
``mpc_p50_ms``/``mpc_p99_ms`` over every solve (wall clock: these two are the only
machine-dependent KPIs), MPC failure and fallback counts, and the predictor's mean ADE
and FDE per expert (``prediction_errors``).
"""

from __future__ import annotations

import math
import statistics
from collections import defaultdict
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from testbed.metrics.pairs import lead_time_s
from testbed.metrics.rates import rate

DRIVER_ONLY = "driver-only"
ASSISTED = "assisted"
#: The rate KPIs (each a {value, low, high, n, k} object).
RATES = ("pair_collision_rate", "collision_prevented_rate", "induced_rate",
         "intervention_rate", "nuisance_no_collision_rate", "warning_rate", "collision_rate",
         "driver_only_collision_rate", "offroad_rate")
#: KPIs that depend on the machine (wall clock); left out of exact comparisons.
TIMING_KPIS = ("mpc_p50_ms", "mpc_p99_ms")


def _mean(values: Iterable[float | None]) -> float | None:
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    return round(statistics.fmean(v), 6) if v else None


def _median(values: Iterable[float | None]) -> float | None:
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    return round(statistics.median(v), 6) if v else None


def kpis(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The KPIs of a set of rows (see the module doc)."""
    ok = [r for r in rows if not r["failed"]]
    by_job: dict[str, dict[str, dict[str, Any]]] = defaultdict(dict)
    for r in ok:
        by_job[r["job_id"]][r["mode"]] = r
    pairs = [(v[DRIVER_ONLY], v[ASSISTED]) for _, v in sorted(by_job.items())
             if DRIVER_ONLY in v and ASSISTED in v]
    drv = [r for r in ok if r["mode"] == DRIVER_ONLY]
    ast = [r for r in ok if r["mode"] == ASSISTED]
    haz = [(d, a) for d, a in pairs if d["collision"]]
    safe = [(d, a) for d, a in pairs if not d["collision"]]
    km = sum(float(r["distance_m"]) for r in ast) / 1e3
    solve_ms = np.array([v for r in ast for v in (r.get("mpc_solve_ms") or [])], float)
    leads = [lead_time_s(d, a) for d, a in haz]
    out: dict[str, Any] = {
        "episodes": len(rows), "failed_episodes": len(rows) - len(ok), "pairs": len(pairs),
        "pair_collision_rate": rate(len(haz), len(pairs)),
        "collision_prevented_rate": rate(sum(not a["collision"] for _, a in haz), len(haz)),
        "induced_rate": rate(sum(bool(a["collision"]) for _, a in safe), len(safe)),
        "intervention_rate": rate(sum(r["interventions"] > 0 for r in ast), len(ast)),
        "nuisance_no_collision_rate": rate(sum(a["interventions"] > 0 for _, a in safe),
                                           len(safe)),
        "warning_rate": rate(sum(r["warnings"] > 0 for r in ast), len(ast)),
        "collision_rate": rate(sum(bool(r["collision"]) for r in ast), len(ast)),
        "driver_only_collision_rate": rate(sum(bool(r["collision"]) for r in drv), len(drv)),
        "offroad_rate": rate(sum(r["outcome"] == "offroad" for r in ast), len(ast)),
        "interventions": int(sum(r["interventions"] for r in ast)),
        "interventions_per_km": round(sum(r["interventions"] for r in ast) / km, 6)
        if km > 0 else None,
        "intervention_magnitude_mean": _mean(r["intervention_magnitude"] for r in ast),
        "intervention_s_mean": _mean(r["intervention_s"] for r in ast),
        "lead_time_s": _median(leads),
        "min_ttc_s": {DRIVER_ONLY: _median(r["min_ttc_s"] for r in drv),
                      ASSISTED: _median(r["min_ttc_s"] for r in ast)},
        "mpc_solves": int(sum(r["mpc_solves"] for r in ast)),
        "mpc_failures": int(sum(r["mpc_failures"] for r in ast)),
        "mpc_fallbacks": int(sum(r["mpc_fallbacks"] for r in ast)),
        "mpc_p50_ms": round(float(np.percentile(solve_ms, 50)), 3) if solve_ms.size else None,
        "mpc_p99_ms": round(float(np.percentile(solve_ms, 99)), 3) if solve_ms.size else None,
        "prediction_errors": {
            expert: {"ade_m": _mean(r.get(f"ade_{expert}_m") for r in ast),
                     "fde_m": _mean(r.get(f"fde_{expert}_m") for r in ast)}
            for expert in ("variational", "odometry", "mixture")},
    }
    return out


def _grouped(rows: Sequence[dict[str, Any]], column: str) -> dict[str, Any]:
    groups: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[str(r[column])].append(r)
    return {name: kpis(g) for name, g in sorted(groups.items())}


def battery_kpis(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """``{"overall": KPIS, "by_class": {scenario class: KPIS}, "by_profile": {driver
    profile: KPIS}}``, groups sorted by name.

    The scenario class is ``intersection/manoeuvre`` (``@backend`` appended off SUMO):
    the situation the co-pilot faces; the driver profile, weather and faults are the
    conditions it faces it under (``class_name`` in the rows has them all).
    """
    return {"overall": kpis(rows), "by_class": _grouped(rows, "scenario_class"),
            "by_profile": _grouped(rows, "driver_profile")}
