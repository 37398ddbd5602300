"""``testbed bench --out NAME.json``: every performance figure, measured in one run.

The JSON's top-level keys:

- ``machine``: CPU model, cores, load before the run, versions of Python and of every
  library the figures depend on.
- ``real_time_factor``: configuration ``BACKEND-MODE-CAMERAS-N`` -> simulated seconds per
  wall second of the closed loop on one core, writing its MCAP log as ``testbed run`` does
  (:mod:`testbed.bench.loop`); ``real_time_factor_without_log`` the same ticks less the
  log stage (the loop as the gymnasium environments run it); ``road_users`` the mean
  number of background road users of each. highway-env has no configuration at about
  100 road users (``omitted`` says why).
- ``tick_ms``: stage -> ``p50``/``p99``/``mean`` of the headline configuration
  (``sumo-assisted-cameras-20``); ``tick_ms_by_config`` the same for every configuration.
  Stages: driver, sensors (camera included), camera, predictor, risk, gate, mpc, log,
  sim_step, sim_read, world (our world step: the ego, the simulator, the reads), metrics,
  tick (the sum).
- ``budget``: the worst assisted configuration's p99 tick against the 100 ms budget.
- ``ratio_to_raw`` (and ``ratio_to_raw_without_log``): mean closed-loop tick over the raw
  simulator's tick, same traffic.
- ``mpc``: rows ``{N, road_users, solver, p50_ms, p99_ms, success_rate, ...}``
  (``testbed.control.bench.mpc_grid``).
- ``predictor``: ``batch_1`` latency, ``batch_256`` throughput, ``training`` throughput.
- ``battery``: episodes per hour with 1 and 2 workers, the parallel efficiency, the
  machine's own ceiling (:mod:`testbed.bench.battery`).
- ``memory``: peak resident memory per closed-loop configuration and per battery worker.
- ``reference``: raw libsumo and raw highway-env of the same traffic.
- ``targets``: each of the project's performance claims with its figure and whether it
  holds on this machine.

A markdown summary is written beside the JSON. Nothing here is part of the test suite
beyond a smoke test of ``--quick``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from testbed.bench.battery import battery_figures, battery_table
from testbed.bench.loop import DEFAULT_MODEL, in_child, loop_figures, one_core
from testbed.bench.machine import machine
from testbed.bench.mpc import mpc_grid
from testbed.bench.predictor import predictor_latency
from testbed.fileio import write_atomic
from testbed.predict.throughput import predictor_throughput

HEADLINE = "sumo-assisted-cameras-20"
BUDGET_MS = 100.0
def _mpc_rows(quick: bool) -> list[dict[str, Any]]:
    one_core()
    return mpc_grid(quick=quick)


def _throughput(args: tuple[str | None, bool]) -> dict[str, Any]:
    model, quick = args
    one_core()
    return predictor_throughput(Path(model) if model else None, quick=quick)


def targets(result: dict[str, Any]) -> list[dict[str, Any]]:
    """The project's performance claims, each with this run's figure."""
    rtf, ratio = result["real_time_factor"], result["ratio_to_raw"]
    rtf_nolog, ratio_nolog = (result["real_time_factor_without_log"],
                              result["ratio_to_raw_without_log"])
    do100, do20 = "sumo-driver-only-nocameras-100", "sumo-driver-only-nocameras-20"
    rows = [
        ("assisted SUMO, 3 cameras, about 20 road users: real-time factor on one core "
         "(with the MCAP log)", rtf.get(HEADLINE), ">=", 15.0),
        ("the same without the log stage", rtf_nolog.get(HEADLINE), ">=", 15.0),
        ("driver-only SUMO, no cameras, about 100 road users: real-time factor "
         "(with the MCAP log)", rtf.get(do100), ">=", 100.0),
        ("the same without the log stage", rtf_nolog.get(do100), ">=", 100.0),
        ("driver-only tick over raw libsumo (step + reads), about 100 road users, "
         "without the log stage", ratio_nolog.get(do100), "<=", 2.0),
        ("the same with the MCAP log", ratio.get(do100), "<=", 2.0),
        ("driver-only tick over raw libsumo, about 20 road users, without the log stage",
         ratio_nolog.get(do20), "<=", 2.0),
        (f"worst assisted p99 tick ({result['budget']['worst_config']}) [ms]",
         result["budget"]["worst_p99_ms"], "<=", BUDGET_MS),
    ]
    default = [r for r in result["mpc"]
               if r.get("default") and r["N"] == 30 and r["p99_ms"] is not None]
    if default:
        worst = max(default, key=lambda r: r["p99_ms"])
        rows.append((f"MPC p99, N=30, {worst['road_users']} road users, {worst['solver']} [ms]",
                     worst["p99_ms"], "<=", 10.0))
        rows.append(("MPC failure rate, N=30, default solver",
                     round(1.0 - min(r["success_rate"] for r in default), 4), "<", 0.01))
    rows.append(("battery parallel efficiency, 2 workers",
                 result["battery"]["parallel_efficiency"], ">=", 0.85))
    out = []
    for claim, value, op, target in rows:
        met = None if value is None else (
            value >= target if op == ">=" else value <= target if op == "<=" else value < target)
        out.append({"claim": claim, "value": value, "target": f"{op} {target:g}", "met": met})
    return out


def run_bench(out: Path, quick: bool = False, model: Path | None = None,
              battery: Path | None = None) -> dict[str, Any]:
    """Measure everything (see the module doc), write ``out`` and ``out`` .md."""
    t0 = time.perf_counter()
    model = model if model is not None else DEFAULT_MODEL
    result: dict[str, Any] = {"machine": machine(), "quick": quick, "model": str(model)}

    def say(what: str) -> None:
        print(f"[{time.perf_counter() - t0:6.0f} s] {what}", flush=True)

    say("closed loop")
    result.update(loop_figures(quick, model, progress=lambda n: say(f"  {n}")))
    by = result["tick_ms_by_config"]
    result["tick_ms"] = {k: v for k, v in by[HEADLINE].items() if isinstance(v, dict)}
    assisted = {n: v["tick"]["p99"] for n, v in by.items() if "-assisted-" in n}
    worst = max(assisted, key=lambda n: assisted[n])
    result["budget"] = {"budget_ms": BUDGET_MS, "worst_config": worst,
                        "worst_p99_ms": assisted[worst],
                        "met": assisted[worst] <= BUDGET_MS}
    say("MPC")
    result["mpc"] = in_child(_mpc_rows, quick)
    say("predictor")
    result["predictor"] = {"batch_1": predictor_latency(model, quick),
                           **in_child(_throughput, (str(model) if model else None, quick))}
    say("battery")
    result["battery"] = battery_figures(battery, quick)
    result["memory"] = {"closed_loop_peak_rss_mb": result.pop("peak_rss_mb"),
                        "battery_worker_peak_rss_mb":
                            result["battery"]["peak_rss_mb_per_worker"]}
    result["targets"] = targets(result)
    result["wall_s"] = round(time.perf_counter() - t0, 1)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, json.dumps(result, indent=2) + "\n")
    md = summary_md(result)
    write_atomic(out.with_suffix(".md"), md)
    print(md)
    return result


def _f(v: Any, fmt: str = ".2f") -> str:
    return "-" if v is None else format(v, fmt)


def summary_md(r: dict[str, Any]) -> str:
    """The markdown summary of a bench JSON."""
    m = r["machine"]
    lines = [f"# testbed bench{' (quick)' if r['quick'] else ''}", "",
             f"{m['cpu']}, {m['cores']} cores, Python {m['versions']['python']}; load "
             f"average before the run {m['load_average_1min_before']}; {r['wall_s']} s.", "",
             "## Targets", "", "| claim | value | target | met |", "|---|---|---|---|"]
    lines += [f"| {t['claim']} | {_f(t['value'], '.3g')} | {t['target']} | "
              f"{'-' if t['met'] is None else 'yes' if t['met'] else 'no'} |"
              for t in r["targets"]]
    lines += ["", "## Closed loop (one core)", "",
              "| configuration | road users | real-time factor | by seed | without log | mean "
              "tick [ms] | p99 tick [ms] | x raw simulator | without log | peak RSS [MB] | "
              "host steal [s] |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, rtf in r["real_time_factor"].items():
        t = r["tick_ms_by_config"][name]
        spread = r.get("spread", {}).get(name, {})
        by_seed = ", ".join(f"{v:.1f}" for v in spread.get("real_time_factor_by_seed", []))
        lines.append(f"| {name} | {r['road_users'][name]:.0f} | {rtf:.1f}x | {by_seed or '-'} | "
                     f"{r['real_time_factor_without_log'][name]:.1f}x | "
                     f"{t['tick_mean_ms']:.2f} | {t['tick']['p99']:.2f} | "
                     f"{r['ratio_to_raw'][name]:.2f} | "
                     f"{r['ratio_to_raw_without_log'][name]:.2f} | "
                     f"{r['memory']['closed_loop_peak_rss_mb'][name]:.0f} | "
                     f"{_f(spread.get('steal_s'), '.1f')} |")
    lines += ["", "The real-time factor is the median over the seeds; host steal is the time "
              "the hypervisor ran others while this machine's two vCPUs wanted to run, during "
              "the configuration's runs (its raw reference included).",
              "", f"## Tick stages of {HEADLINE} [ms]", "", "| stage | p50 | p99 | mean |",
              "|---|---|---|---|"]
    lines += [f"| {k} | {v['p50']:.3f} | {v['p99']:.3f} | {v['mean']:.3f} |"
              for k, v in r["tick_ms"].items()]
    lines += ["", "## References (raw simulators, same traffic)", "",
              "| reference | road users | step [ms] | reads [ms] | real-time factor |",
              "|---|---|---|---|---|"]
    lines += [f"| {k} | {v['road_users']:.0f} | {v['step_ms']:.3f} | {v['read_ms']:.3f} | "
              f"{v['real_time_factor']:.0f}x |" for k, v in r["reference"].items()]
    lines += ["", "## MPC (one core)", "",
              "| solver | N | road users | solves | p50 [ms] | p99 [ms] | success |",
              "|---|---|---|---|---|---|---|"]
    lines += [f"| {x['solver']} | {x['N']} | {x['road_users']} | {x.get('solves', '-')} | "
              f"{_f(x['p50_ms'])} | {_f(x['p99_ms'])} | {100 * x['success_rate']:.1f} % |"
              for x in r["mpc"]]
    p = r["predictor"]
    lines += ["", "## Predictor (one core)", "",
              f"Batch 1: p50 {p['batch_1']['p50_ms']:.2f} ms, p99 {p['batch_1']['p99_ms']:.2f}"
              f" ms. Batch 256: {p['batch_256']['samples_per_s']:.0f} samples/s. Training: "
              f"{p['training']['samples_per_s']:.0f} samples/s.", "", "## Battery", "",
              battery_table(r["battery"])]
    return "\n".join(lines) + "\n"
