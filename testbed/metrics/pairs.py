"""Pairs: the same scenario and seed driven by the driver alone and with the co-pilot.

The verdicts of one pair (:func:`pair_record`, from the two episode summaries):

- ``prevented``: the driver alone collided and the assisted run did not;
- ``induced``: the assisted run collided and the driver alone did not
  (``induced_offroad``: the assisted run left the road and the driver alone did not);
- ``made_safe``: the driver-only episode was hazardous (collision or min TTC < 1 s,
  :mod:`testbed.metrics.episode`) and the assisted one was not: the stricter success;
- ``lead_time_s``: the driver-only collision's time minus the assisted run's first
  intervention (None without both, or when the intervention came after it).

The rates over many pairs (:func:`pair_rates`, the paired evaluation's table), each a
rate of :mod:`testbed.metrics.rates`:

- ``made_safe_rate`` (the headline): hazardous pairs made safe;
- ``collision_prevented_rate``: driver-only collisions that the assisted run avoided;
- ``no_collision_rate``: hazardous pairs whose assisted run did not collide (lenient: a
  near miss counts);
- ``induced_rate_all_pairs``: pairs where the assisted run collided and the driver alone
  did not, over all pairs (the battery's ``induced_rate`` is over the pairs whose
  driver alone did not collide); ``induced_offroad_rate``: the same for leaving the road;
- ``nuisance_rate``: pairs whose driver-only episode was not hazardous, with at least one
  intervention (the battery's ``nuisance_no_collision_rate`` counts every pair whose
  driver alone did not collide);
- ``intervention_rate``, ``warning_rate``: pairs with at least one of them.
"""

from __future__ import annotations

import statistics
from typing import Any

from testbed.metrics.rates import rate

#: Summary fields copied into each side of a pair record.
SIDE_FIELDS = ("outcome", "collision", "collision_with", "hazardous", "min_ttc_s",
               "duration_s")


def lead_time_s(driver_only: dict[str, Any], assisted: dict[str, Any]) -> float | None:
    """The driver-only collision time minus the assisted run's first intervention (None
    without both, or when the intervention came after it)."""
    first = assisted.get("first_intervention_s")
    if not driver_only.get("collision") or first is None:
        return None
    collision_s = float(driver_only["duration_s"])
    return round(collision_s - float(first), 3) if first <= collision_s else None


def pair_record(driver_only: dict[str, Any], assisted: dict[str, Any]) -> dict[str, Any]:
    """The comparison of a driver-only and an assisted summary of one scenario and seed."""
    d_coll, a_coll = bool(driver_only["collision"]), bool(assisted["collision"])
    d_haz, a_haz = bool(driver_only["hazardous"]), bool(assisted["hazardous"])
    first = assisted.get("first_intervention_s")
    collision_s = float(driver_only["duration_s"]) if d_coll else None
    return {
        "scenario": driver_only["scenario"], "seed": driver_only["seed"],
        "driver_profile": driver_only["driver_profile"],
        "intersection": driver_only["intersection"], "manoeuvre": driver_only["manoeuvre"],
        "driver_only_collision": d_coll, "assisted_collision": a_coll,
        "driver_only_hazardous": d_haz, "assisted_hazardous": a_haz,
        "prevented": d_coll and not a_coll, "induced": a_coll and not d_coll,
        "made_safe": d_haz and not a_haz,
        "induced_offroad": assisted.get("outcome") == "offroad"
        and driver_only.get("outcome") != "offroad",
        "lead_time_s": lead_time_s(driver_only, assisted),
        "driver_only_collision_s": collision_s,
        "first_intervention_s": first,
        "interventions": assisted.get("interventions", 0),
        "intervention_s": assisted.get("intervention_s", 0.0),
        "intervention_magnitude": assisted.get("intervention_magnitude", 0.0),
        "warnings": assisted.get("warnings", 0),
        "predictor": assisted.get("predictor"),
        "driver_only": {k: driver_only.get(k) for k in SIDE_FIELDS},
        "assisted": {k: assisted.get(k) for k in SIDE_FIELDS},
    }


def pair_rates(pairs: list[dict[str, Any]]) -> dict[str, object]:
    """The paired evaluation's counts and rates over pair records (see the module doc)."""
    haz = [p for p in pairs if p["driver_only_hazardous"]]
    safe = [p for p in pairs if not p["driver_only_hazardous"]]
    coll = [p for p in pairs if p["driver_only_collision"]]
    leads = [p["lead_time_s"] for p in pairs if p["lead_time_s"] is not None]
    return {
        "pairs": len(pairs), "hazardous": len(haz),
        "driver_only_collisions": len(coll),
        "assisted_collisions": sum(p["assisted_collision"] for p in pairs),
        "made_safe_rate": rate(sum(p["made_safe"] for p in haz), len(haz)),
        "no_collision_rate": rate(sum(not p["assisted_collision"] for p in haz), len(haz)),
        "collision_prevented_rate": rate(sum(p["prevented"] for p in coll), len(coll)),
        "induced_rate_all_pairs": rate(sum(p["induced"] for p in pairs), len(pairs)),
        "induced_offroad_rate": rate(sum(p["induced_offroad"] for p in pairs), len(pairs)),
        "nuisance_rate": rate(sum(p["interventions"] > 0 for p in safe), len(safe)),
        "intervention_rate": rate(sum(p["interventions"] > 0 for p in pairs), len(pairs)),
        "warning_rate": rate(sum(p["warnings"] > 0 for p in pairs), len(pairs)),
        "intervention_s_mean": round(statistics.fmean(
            [p["intervention_s"] for p in pairs]), 3) if pairs else None,
        "intervention_magnitude_mean": round(statistics.fmean(
            [p["intervention_magnitude"] for p in pairs]), 4) if pairs else None,
        "lead_time_s_median": round(statistics.median(leads), 3) if leads else None,
    }
