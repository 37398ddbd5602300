"""Paired evaluation: driver-only against assisted over many scenario seeds.

Each (scenario, seed) runs twice, driver-only and assisted, each episode in its own
worker process (``testbed.battery.pool``); the two summaries are joined into a pair
record (``testbed.loop.paired.pair_record``). Rates over the pairs:

- hazardous: the driver-only episode collided or its min TTC fell below 1 s;
- ``made_safe_rate`` (the headline): hazardous pairs whose assisted episode was not
  hazardous (no collision and min TTC >= 1 s);
- ``collision_prevented_rate``: driver-only collisions that the assisted run avoided;
- ``no_collision_rate``: hazardous pairs whose assisted run did not collide (the
  contract's ``prevented_rate``, lenient: a near miss counts as prevented);
- ``induced_rate``: pairs where assisted collided and driver-only did not
  (``induced_offroad_rate``: assisted left the road and driver-only did not);
- ``nuisance_rate``: non-hazardous pairs with at least one intervention.

Cameras are off by default (the odometry stand-in reads none; rendering costs about 4 ms
a tick); the same setting drives both sides of a pair.
"""

from __future__ import annotations

import json
import statistics
from collections import defaultdict
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from testbed.battery.calibrate import wilson
from testbed.battery.pool import run_many
from testbed.loop.paired import pair_record
from testbed.scenario import DriverConfig, Mode, load_scenario


@dataclass(frozen=True, slots=True)
class PairedJob:
    """One side of a pair: scenario file, seed, driver profile, mode and overrides."""

    scenario: str
    seed: int
    profile: str
    mode: str
    cameras: bool = False
    assistance: tuple[tuple[str, Any], ...] = ()


def run_job(job: PairedJob) -> dict[str, object]:
    """One episode in this (worker) process: its summary and its MPC solve times."""
    import traceback

    from testbed.loop.assist import make_copilot
    from testbed.loop.episode import run_episode
    from testbed.loop.setup import prepare

    try:
        sc = load_scenario(Path(job.scenario))
        sc = replace(sc, driver=DriverConfig(profile=job.profile),
                     sensors=replace(sc.sensors, cameras=job.cameras),
                     assistance=replace(sc.assistance, **dict(job.assistance)))
        setup = prepare(sc, seed=job.seed, mode=Mode(job.mode))
        copilot = make_copilot(setup)
        summary = run_episode(setup, copilot).summary
        solve_ms = [iv.solve_s * 1e3 for iv in getattr(copilot, "interventions", [])]
        return {**summary, "scenario_file": job.scenario, "failed": False,
                "solve_ms": solve_ms}
    except Exception as exc:  # reported per episode; the evaluation goes on
        return {"scenario_file": job.scenario, "seed": job.seed, "mode": job.mode,
                "failed": True, "error": f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc(limit=5)}


def _rate(k: int, n: int) -> dict[str, object]:
    lo, hi = wilson(k, n)
    return {"k": k, "n": n, "rate": round(k / n, 4) if n else None,
            "ci95": [round(lo, 4), round(hi, 4)]}


def rates(pairs: list[dict[str, Any]]) -> dict[str, object]:
    """The evaluation's rates over pair records (with 95% Wilson intervals)."""
    haz = [p for p in pairs if p["driver_only_hazardous"]]
    safe = [p for p in pairs if not p["driver_only_hazardous"]]
    coll = [p for p in pairs if p["driver_only_collision"]]
    leads = [p["lead_time_s"] for p in pairs if p["lead_time_s"] is not None]
    return {
        "pairs": len(pairs), "hazardous": len(haz),
        "driver_only_collisions": len(coll),
        "assisted_collisions": sum(p["assisted_collision"] for p in pairs),
        "made_safe_rate": _rate(sum(p["made_safe"] for p in haz), len(haz)),
        "no_collision_rate": _rate(sum(not p["assisted_collision"] for p in haz), len(haz)),
        "collision_prevented_rate": _rate(sum(p["prevented"] for p in coll), len(coll)),
        "induced_rate": _rate(sum(p["induced"] for p in pairs), len(pairs)),
        "induced_offroad_rate": _rate(sum(p["induced_offroad"] for p in pairs), len(pairs)),
        "nuisance_rate": _rate(sum(p["interventions"] > 0 for p in safe), len(safe)),
        "intervention_rate": _rate(sum(p["interventions"] > 0 for p in pairs), len(pairs)),
        "warning_rate": _rate(sum(p["warnings"] > 0 for p in pairs), len(pairs)),
        "intervention_s_mean": round(statistics.fmean(
            [p["intervention_s"] for p in pairs]), 3) if pairs else None,
        "intervention_magnitude_mean": round(statistics.fmean(
            [p["intervention_magnitude"] for p in pairs]), 4) if pairs else None,
        "lead_time_s_median": round(statistics.median(leads), 3) if leads else None,
    }


def paired_eval(scenarios: list[str], profile: str, seeds: int, workers: int, out: Path,
                *, name: str | None = None, cameras: bool = False,
                assistance: dict[str, Any] | None = None) -> dict[str, object]:
    """Run every scenario x seed paired; write ``out/NAME.json`` and ``out/NAME.md``."""
    extra = tuple(sorted((assistance or {}).items()))
    jobs = [PairedJob(s, seed, profile, str(mode), cameras, extra) for s in scenarios
            for seed in range(seeds) for mode in (Mode.DRIVER_ONLY, Mode.ASSISTED)]
    results = list(run_many(jobs, workers, desc="paired", fn=run_job))
    by: dict[tuple[str, int], dict[str, dict[str, Any]]] = defaultdict(dict)
    failures = [r for r in results if r["failed"]]
    solve_ms: list[float] = []
    for r in results:
        if not r["failed"]:
            by[(str(r["scenario_file"]), int(r["seed"]))][str(r["mode"])] = r  # type: ignore[call-overload]
            solve_ms += r.get("solve_ms", [])  # type: ignore[arg-type]
    pairs = [pair_record(v[str(Mode.DRIVER_ONLY)], v[str(Mode.ASSISTED)])
             for _, v in sorted(by.items()) if len(v) == 2]
    assisted = [v[str(Mode.ASSISTED)] for _, v in sorted(by.items()) if len(v) == 2]
    groups: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for p in pairs:
        groups[f"{p['intersection']} ({p['manoeuvre']})"].append(p)
    ms = np.array(solve_ms)
    mpc = {"solves": len(ms),
           "p50_ms": round(float(np.percentile(ms, 50)), 3) if len(ms) else None,
           "p99_ms": round(float(np.percentile(ms, 99)), 3) if len(ms) else None,
           "max_ms": round(float(ms.max()), 3) if len(ms) else None,
           "failures": sum(int(a["mpc"]["failures"]) for a in assisted),
           "fallbacks": sum(int(a["mpc"]["fallbacks"]) for a in assisted),
           "soft": sum(int(a["mpc"]["soft"]) for a in assisted)}
    name = name or f"paired_{profile}"
    result: dict[str, object] = {
        "profile": profile, "seeds": seeds, "scenarios": scenarios, "cameras": cameras,
        "assistance": dict(extra), "overall": rates(pairs),
        "by_class": {k: rates(v) for k, v in sorted(groups.items())}, "mpc": mpc,
        "failures": failures, "pairs": pairs}
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / f"{name}.md").write_text(table_md(result) + "\n")
    return result


def _pct(r: Any) -> str:
    if r["rate"] is None:
        return "-"
    lo, hi = r["ci95"]
    return f"{100 * r['rate']:.0f}% ({r['k']}/{r['n']}) [{100 * lo:.0f}-{100 * hi:.0f}]"


def table_md(result: dict[str, Any]) -> str:
    """The evaluation as a Markdown table (one row per class, then overall)."""
    head = ("| class | pairs | hazardous | made safe | no collision | collisions prevented "
            "| induced | induced off-road | nuisance | lead time [s] |")
    lines = [head, "|" + "---|" * 10]
    rows = [*result["by_class"].items(), ("**overall**", result["overall"])]
    for name, r in rows:
        lines.append(f"| {name} | {r['pairs']} | {r['hazardous']} | {_pct(r['made_safe_rate'])}"
                     f" | {_pct(r['no_collision_rate'])} | "
                     f"{_pct(r['collision_prevented_rate'])} | {_pct(r['induced_rate'])} | "
                     f"{_pct(r['induced_offroad_rate'])} | "
                     f"{_pct(r['nuisance_rate'])} | {r['lead_time_s_median'] or '-'} |")
    m = result["mpc"]
    lines.append("")
    lines.append(f"MPC in closed loop: {m['solves']} solves, p50 {m['p50_ms']} ms, p99 "
                 f"{m['p99_ms']} ms, max {m['max_ms']} ms, {m['failures']} failures, "
                 f"{m['fallbacks']} fallbacks, {m['soft']} soft (slack used)")
    return "\n".join(lines)
