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

Every finished episode is appended to ``out/NAME.jobs.jsonl`` as it ends (a header line
with the settings first), so an interrupted evaluation continues with ``resume=True``
(``testbed paired-eval --resume``): episodes already there are not run again (failed
ones are), and the tables are computed over all of them.
"""

from __future__ import annotations

import json
import statistics
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from testbed.battery.calibrate import wilson
from testbed.battery.pool import run_many
from testbed.errors import InputError
from testbed.fileio import write_atomic
from testbed.loop.paired import pair_record
from testbed.scenario import DriverConfig, Mode, load_scenario

#: The mode of a monitor-only episode (``PairedJob.mode``): the driver-only episode, with
#: the co-pilot deciding along it and correcting nothing (``ParallelAutonomy.shadow``).
SHADOW = "shadow"


@dataclass(frozen=True, slots=True)
class PairedJob:
    """One side of a pair: scenario file, seed, driver profile, mode (``driver-only``,
    ``assisted`` or ``shadow``) and overrides."""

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
        shadow = job.mode == SHADOW
        setup = prepare(sc, seed=job.seed, mode=Mode.ASSISTED if shadow else Mode(job.mode))
        copilot = make_copilot(setup)
        if shadow:
            copilot.shadow = True  # type: ignore[attr-defined]
        result = run_episode(setup, copilot)
        if shadow:
            from testbed.battery.shadow import shadow_record

            return {**shadow_record(result, copilot.decisions),  # type: ignore[attr-defined]
                    "scenario_file": job.scenario, "mode": SHADOW, "failed": False}
        solve_ms = [iv.solve_s * 1e3 for iv in getattr(copilot, "interventions", [])]
        return {**result.summary, "scenario_file": job.scenario, "failed": False,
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


def job_key(scenario: object, seed: object, mode: object) -> str:
    """A journal entry's key: an episode's (scenario file, seed, mode)."""
    return json.dumps([scenario, seed, mode])


def open_journal(path: Path, header: dict[str, Any], wanted: set[str], resume: bool
                 ) -> dict[str, dict[str, Any]]:
    """The episodes already finished in ``path`` (job key -> result), for a resume; starts
    the journal (its header line) otherwise.

    Raises:
        InputError: the journal exists without ``resume``, or was written with other
            settings.
    """
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"header": header}) + "\n")
        return {}
    if not resume:
        raise InputError("--out", str(path.parent), f"{path.name} holds an earlier run: pass "
                         "--resume to continue it, or choose another --out or --name")
    lines = path.read_text().splitlines()
    try:
        first = json.loads(lines[0])["header"] if lines else None
    except (ValueError, KeyError, TypeError):
        first = None
    if first != header:
        raise InputError("--resume", str(path), f"written with other settings ({first}); "
                         f"this run has {header}")
    done: dict[str, dict[str, Any]] = {}
    for line in lines[1:]:
        try:
            entry = json.loads(line)
        except ValueError:  # the last line of a killed run can be cut short
            continue
        if entry.get("key") in wanted and not entry["result"].get("failed"):
            done[entry["key"]] = entry["result"]
    # Keep the journal to what is used (no cut-short line for the next entry to join).
    write_atomic(path, "".join(json.dumps(e) + "\n" for e in [
        {"header": header}, *({"key": k, "result": r} for k, r in done.items())]))
    return done


J = TypeVar("J")


def run_journalled(jobs: Sequence[J], key: Callable[[J], str],
                   result_key: Callable[[dict[str, Any]], str], journal: Path,
                   header: dict[str, Any], resume: bool, workers: int, desc: str,
                   fn: Callable[[J], dict[str, object]]) -> list[dict[str, Any]]:
    """Every job's result: those already in ``journal`` (a resume, see ``open_journal``)
    and the others, run by ``fn`` on ``workers`` processes and appended to the journal as
    each finishes (``result_key`` gives a result's key, the same as ``key`` of its job)."""
    done = open_journal(journal, header, {key(j) for j in jobs}, resume)
    todo = [j for j in jobs if key(j) not in done]
    results: list[dict[str, Any]] = list(done.values())
    with journal.open("a") as fh:
        for res in run_many(todo, workers, desc=desc, fn=fn, done=results):
            fh.write(json.dumps({"key": result_key(res), "result": res}) + "\n")
            fh.flush()
            results.append(res)
    return results


def paired_eval(scenarios: list[str], profile: str, seeds: int, workers: int, out: Path,
                *, name: str | None = None, cameras: bool = False,
                assistance: dict[str, Any] | None = None,
                resume: bool = False, seed_start: int = 0) -> dict[str, object]:
    """Run every scenario x seed (``seed_start`` .. ``seed_start + seeds - 1``) paired;
    write ``out/NAME.json`` and ``out/NAME.md``.

    ``resume``: continue the run recorded in ``out/NAME.jobs.jsonl`` (same settings).
    """
    extra = tuple(sorted((assistance or {}).items()))
    jobs = [PairedJob(s, seed, profile, str(mode), cameras, extra) for s in scenarios
            for seed in range(seed_start, seed_start + seeds)
            for mode in (Mode.DRIVER_ONLY, Mode.ASSISTED)]
    name = name or f"paired_{profile}"
    journal = out / f"{name}.jobs.jsonl"
    header = {"profile": profile, "cameras": cameras,
              "assistance": json.loads(json.dumps(dict(extra)))}
    results = run_journalled(jobs, lambda j: job_key(j.scenario, j.seed, j.mode),
                             lambda r: job_key(r["scenario_file"], r["seed"], r["mode"]),
                             journal, header, resume, workers, "paired", run_job)
    by: dict[tuple[str, int], dict[str, dict[str, Any]]] = defaultdict(dict)
    failures = [r for r in results if r["failed"]]
    solve_ms: list[float] = []
    for r in results:
        if not r["failed"]:
            by[(str(r["scenario_file"]), int(r["seed"]))][str(r["mode"])] = r
            solve_ms += r.get("solve_ms", [])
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
    result: dict[str, object] = {
        "profile": profile, "seeds": seeds, "seed_start": seed_start, "scenarios": scenarios,
        "cameras": cameras,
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
