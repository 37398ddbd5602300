"""The driver calibration table: per intersection and driver profile, how often the
driver alone collides, is in a hazardous episode (``testbed.metrics.episode``), reaches
its goal, leaves the road or times out.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from typing import Any

from testbed.metrics.rates import rate


def calibration_table(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per (intersection, profile), sorted: ``episodes`` (finished), ``failed``,
    the rates ``collision_rate``, ``hazard_rate``, ``goal_rate`` and the counts
    ``offroad``, ``timeout``."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[(str(r.get("intersection", r["scenario_file"])), str(r["driver_profile"]))
               ].append(r)
    table: list[dict[str, Any]] = []
    for (inter, prof), rs in sorted(groups.items()):
        ok = [r for r in rs if not r["failed"]]
        n = len(ok)
        table.append({
            "intersection": inter, "profile": prof, "episodes": n, "failed": len(rs) - n,
            "collision_rate": rate(sum(bool(r["collision"]) for r in ok), n),
            "hazard_rate": rate(sum(bool(r["hazardous"]) for r in ok), n),
            "goal_rate": rate(sum(r["outcome"] == "goal" for r in ok), n),
            "offroad": sum(r["outcome"] == "offroad" for r in ok),
            "timeout": sum(r["outcome"] == "timeout" for r in ok),
        })
    return table
