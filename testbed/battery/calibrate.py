"""Driver calibration: how often each profile collides or is hazardous per intersection.

This is the table that shows the synthetic drivers make interventions necessary and
measurable: attentive drivers almost never collide, distracted ones are often in
hazardous situations (collision, or time-to-collision below 1 s).
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

from testbed.battery.pool import EpisodeSpec, run_many


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a binomial proportion k/n."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def calibrate(scenarios: list[str], profiles: list[str], seeds: int, workers: int,
              out: Path) -> dict[str, object]:
    specs = [EpisodeSpec(s, seed, prof) for s in scenarios for prof in profiles
             for seed in range(seeds)]
    rows = list(run_many(specs, workers, desc="calibration"))
    groups: dict[tuple[str, str], list[dict[str, object]]] = defaultdict(list)
    for r in rows:
        groups[(str(r.get("intersection", r["scenario_file"])), str(r["driver_profile"]))
               ].append(r)
    table: list[dict[str, Any]] = []
    for (inter, prof), rs in sorted(groups.items()):
        ok = [r for r in rs if not r["failed"]]
        n = len(ok)
        coll = sum(bool(r["collision"]) for r in ok)
        haz = sum(bool(r["hazardous"]) for r in ok)
        goal = sum(r["outcome"] == "goal" for r in ok)
        table.append({
            "intersection": inter, "profile": prof, "episodes": n,
            "failed": len(rs) - n, "collision_rate": coll / n if n else None,
            "collision_ci95": wilson(coll, n), "hazard_rate": haz / n if n else None,
            "hazard_ci95": wilson(haz, n), "goal_rate": goal / n if n else None,
            "offroad": sum(r["outcome"] == "offroad" for r in ok),
            "timeout": sum(r["outcome"] == "timeout" for r in ok),
        })
    out.mkdir(parents=True, exist_ok=True)
    result = {"seeds": seeds, "scenarios": scenarios, "profiles": profiles, "table": table,
              "failures": [r for r in rows if r["failed"]]}
    (out / "drivers.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = ["| intersection | profile | n | collision % [95% CI] | hazardous % [95% CI] "
             "| goal % | off-road | timeout |", "|---|---|---|---|---|---|---|---|"]
    for t in table:
        n = t["episodes"]
        if not n:
            continue
        cl, ch = t["collision_ci95"]
        hl, hh = t["hazard_ci95"]
        lines.append(
            f"| {t['intersection']} | {t['profile']} | {n} | {100 * t['collision_rate']:.0f}"
            f" [{100 * cl:.0f}-{100 * ch:.0f}] | {100 * t['hazard_rate']:.0f} "
            f"[{100 * hl:.0f}-{100 * hh:.0f}] | {100 * t['goal_rate']:.0f} | {t['offroad']} "
            f"| {t['timeout']} |")
    (out / "drivers.md").write_text("\n".join(lines) + "\n")
    return result
