"""Closed-loop speed: real-time factor and per-stage tick latency, against raw simulators.

Configurations are named ``BACKEND-MODE-CAMERAS-N``: SUMO or highway-env, driver-only or
assisted (the shipped predictor, risk monitor, gate and MPC), with the three cameras at
their default size or without, at about 20 or about 100 background road users
(``scenarios/bench/``). Every episode writes its MCAP log as ``testbed run`` does, so the
logging stage is real. Each measurement runs in a fresh process pinned to one core
(libsumo: one simulation per process); the loop's figures and the raw references of the
same traffic are taken interleaved, so that a slow spell of a noisy machine hits both.

References: plain libsumo stepping the same network, traffic and warm-up, reading every
road user's state with getters (measured faster than subscriptions here), and raw
highway-env ``intersection-v2`` with the configuration our highway world gives it. Our
overhead is the ratio of the mean closed-loop tick to the mean reference tick, with and
without the log stage (``ratio_to_raw``, ``ratio_to_raw_without_log``).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import resource
import statistics
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from testbed.bench.machine import steal_s
from testbed.loop.episode import run_episode
from testbed.loop.result import TICK_STAGES
from testbed.loop.setup import prepare
from testbed.scenario import LIBRARY_DIR, Mode, Scenario, load_scenario
from testbed.sim.highway import raw_reference as highway_raw_reference
from testbed.sim.network import BuiltNetwork
from testbed.sim.sumo import SumoWorld
from testbed.sim.sumo import raw_reference as sumo_raw_reference

BENCH_DIR = LIBRARY_DIR.parent / "bench"
#: (backend, about N road users) -> scenario
SCENARIOS = {("sumo", 20): BENCH_DIR / "light_20.yaml",
             ("sumo", 100): BENCH_DIR / "dense_100.yaml",
             ("highway", 20): BENCH_DIR / "highway_20.yaml"}
#: Why highway-env has no configuration at about 100 road users: each of its vehicles looks
#: up the others on every sub-step (quadratic in the count), and at the traffic rate for 100
#: users the ego's entry lane never clears. Measured here: 40 users already run at 0.87x
#: real time driver-only (900 vph per approach), 2000 and 3000 vph never let the ego in.
HIGHWAY_100_OMITTED = ("highway-env's intersection: quadratic vehicle interactions (40 road "
                       "users: 0.87x real time driver-only) and at about 100 users the "
                       "ego's entry lane never clears")
MODES = ("driver-only", "assisted")
#: the stages of one tick, in the order they run; ``tick`` is their sum
STAGES = ("driver", "sensors", "camera", "predictor", "risk", "gate", "mpc", "log",
          "sim_step", "sim_read", "world", "metrics", "tick")
DEFAULT_MODEL = LIBRARY_DIR.parents[1] / "results" / "models" / "default.pt"


def config_name(backend: str, mode: str, cameras: bool, n: int) -> str:
    """``BACKEND-MODE-CAMERAS-N``, e.g. ``sumo-assisted-cameras-20``."""
    return f"{backend}-{mode}-{'cameras' if cameras else 'nocameras'}-{n}"


def one_core() -> None:
    """Pin this process to one core, and the libraries that would spread to more."""
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    import cv2

    cv2.setNumThreads(1)


def _scenario(path: str, warmup_s: float | None, duration_s: float | None = None,
              cameras: bool | None = None) -> Scenario:
    """The bench scenario, with a fixed warm-up (None: the file's) and the overrides."""
    sc = load_scenario(path)
    if warmup_s is not None:
        sc = replace(sc, traffic=replace(sc.traffic, warmup_s=(warmup_s, warmup_s)))
    if duration_s is not None:
        sc = replace(sc, duration_s=duration_s)
    if cameras is not None:
        sc = replace(sc, sensors=replace(sc.sensors, cameras=cameras))
    return sc


def _closed_loop(args: tuple[str, str, bool, int, float, str | None, float | None]
                 ) -> dict[str, Any]:

    path, mode, cameras, seed, duration, model, warmup = args
    one_core()
    sc = _scenario(path, warmup, duration, cameras)
    assisted = mode == "assisted"
    setup = prepare(sc, seed=seed, mode=Mode(mode),
                    model=Path(model) if assisted and model else None)
    with tempfile.TemporaryDirectory(prefix="testbed-bench-") as tmp:
        result = run_episode(setup, log_path=Path(tmp) / "episode.mcap")
    coarse = np.array(result.tick_stage_s)  # [ticks, TICK_STAGES] seconds
    stages: dict[str, np.ndarray] = {n: coarse[:, i] for i, n in enumerate(TICK_STAGES)}
    detail = result.tick_detail_s
    for key in ("camera", "log", "sim_step", "sim_read", "predictor", "risk", "gate", "mpc"):
        stages[key] = np.array([d.get(key, 0.0) for d in detail])
    stages["tick"] = coarse.sum(axis=1) + stages["log"]
    ms = {k: 1e3 * v for k, v in stages.items()}
    mpc_timing: Any = result.copilot_timing.get("mpc") or {}
    solves = mpc_timing.get("solve_ms", [])
    return {
        "ticks": len(coarse), "road_users": float(np.mean([r.n_others for r in result.ticks])),
        "tick_mean_ms": float(ms["tick"].mean()),
        "tick_mean_without_log_ms": float((ms["tick"] - ms["log"]).mean()),
        "real_time_factor": len(coarse) * sc.step_s / float(stages["tick"].sum()),
        "real_time_factor_without_log": len(coarse) * sc.step_s / float(
            (stages["tick"] - stages["log"]).sum()),
        "stages": {k: {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)),
                       "mean": float(v.mean())} for k, v in ms.items()},
        "tick_max_ms": float(ms["tick"].max()),
        "mpc_solves": len(solves),
        "mpc_solve_p99_ms": float(np.percentile(solves, 99)) if len(solves) else None,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def _raw_sumo(args: tuple[str, int, int, float | None]) -> dict[str, Any]:
    path, seed, ticks, warmup = args
    one_core()
    setup = prepare(_scenario(path, warmup), seed=seed)
    assert isinstance(setup.network, BuiltNetwork)  # the reference runs SUMO
    world = SumoWorld(setup.scenario, setup.network, setup.route, setup.net, seed,
                      np.random.default_rng(np.random.SeedSequence(seed).spawn(2)[0]))
    ref = sumo_raw_reference(world, ticks)
    ref["tick_ms"] = ref["step_ms"] + ref["read_ms"]
    ref["real_time_factor"] = setup.scenario.step_s / (ref["tick_ms"] / 1e3)
    return ref


def _raw_highway(args: tuple[str, int, int, float | None]) -> dict[str, Any]:
    """Raw highway-env ``intersection-v2`` with our world's configuration of the scenario
    (10 Hz continuous control, its traffic), stepped with a constant action after the
    same warm-up as our world's (the middle of the scenario's range; not timed)."""

    path, seed, ticks, warmup = args
    one_core()
    sc = _scenario(path, warmup)
    warm = int(round(0.5 * sum(sc.traffic.warmup_s) / sc.step_s))
    ref = highway_raw_reference(sc, seed, ticks, warm, duration_s=3600.0)
    tick_ms = 1e3 * float(np.mean(ref["step_s"]))
    return {"tick_ms": tick_ms, "step_ms": tick_ms, "read_ms": 0.0,
            "road_users": float(np.mean(ref["road_users"])),
            "real_time_factor": sc.step_s / (tick_ms / 1e3)}


def in_child(fn: Any, arg: Any) -> Any:
    """``fn(arg)`` in a fresh forked process (one simulation per process)."""
    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    with ctx.Pool(1, maxtasksperchild=1) as pool:
        return pool.apply(fn, (arg,))


def _median(rows: list[dict[str, Any]], key: str) -> float:
    return float(statistics.median(r[key] for r in rows))


def loop_figures(quick: bool = False, model: Path | None = None,
                 progress: Any = None) -> dict[str, Any]:
    """Every closed-loop configuration and its raw reference: ``real_time_factor`` (the
    loop with its MCAP log, as ``testbed run`` and batteries run it),
    ``real_time_factor_without_log`` (the same ticks less the log stage: the loop as the
    gymnasium environments run it), ``road_users``, ``tick_ms_by_config`` (stage ->
    p50/p99/mean per configuration, median over seeds), ``ratio_to_raw`` and
    ``ratio_to_raw_without_log``, ``reference``, ``peak_rss_mb``, ``mpc_solves`` and
    ``spread`` (each seed's real-time factor, and the hypervisor's steal time over both
    vCPUs while the configuration ran, including the raw reference runs beside it: how
    far the machine was from itself during the figure).
    ``progress(name)`` is called before each configuration."""
    seeds = [0] if quick else [0, 1]
    duration = 4.0 if quick else 40.0
    warmup = 5.0 if quick else None  # None: the scenario's
    model = model if model is not None else DEFAULT_MODEL
    out: dict[str, Any] = {"real_time_factor": {}, "real_time_factor_without_log": {},
                           "road_users": {}, "tick_ms_by_config": {},
                           "ratio_to_raw": {}, "ratio_to_raw_without_log": {},
                           "reference": {}, "peak_rss_mb": {},
                           "mpc_solves": {}, "spread": {},
                           "omitted": {"highway-*-100": HIGHWAY_100_OMITTED},
                           "episodes": {"seeds": seeds, "duration_s": duration,
                                        "warmup_s": warmup or "the scenario's"}}
    for (backend, n), path in SCENARIOS.items():
        raws: list[dict[str, Any]] = []
        ticks = 0
        for mode in MODES:
            for cameras in (False, True):
                name = config_name(backend, mode, cameras, n)
                if progress is not None:
                    progress(name)
                runs = []
                steal0 = steal_s()
                for seed in seeds:
                    runs.append(in_child(_closed_loop, (str(path), mode, cameras, seed,
                                                        duration, str(model), warmup)))
                    ticks = max(ticks, runs[-1]["ticks"])
                    if mode == "driver-only" and not cameras:  # interleaved with the loop's
                        raw_fn = _raw_sumo if backend == "sumo" else _raw_highway
                        raws.append(in_child(raw_fn, (str(path), seed, ticks, warmup)))
                steal1 = steal_s()
                out["real_time_factor"][name] = round(_median(runs, "real_time_factor"), 2)
                out["spread"][name] = {
                    "real_time_factor_by_seed": [round(r["real_time_factor"], 2) for r in runs],
                    "steal_s": None if steal0 is None or steal1 is None else
                    round(steal1 - steal0, 2)}
                out["real_time_factor_without_log"][name] = round(
                    _median(runs, "real_time_factor_without_log"), 2)
                out["road_users"][name] = round(_median(runs, "road_users"), 1)
                out["peak_rss_mb"][name] = round(max(r["peak_rss_mb"] for r in runs), 1)
                out["mpc_solves"][name] = sum(r["mpc_solves"] for r in runs)
                out["tick_ms_by_config"][name] = {
                    k: {q: round(float(statistics.median(r["stages"][k][q] for r in runs)), 4)
                        for q in ("p50", "p99", "mean")} for k in STAGES}
                out["tick_ms_by_config"][name]["tick_mean_ms"] = round(
                    _median(runs, "tick_mean_ms"), 4)
                out["tick_ms_by_config"][name]["tick_mean_without_log_ms"] = round(
                    _median(runs, "tick_mean_without_log_ms"), 4)
                out["tick_ms_by_config"][name]["tick_max_ms"] = round(
                    max(r["tick_max_ms"] for r in runs), 3)
                solved = [r["mpc_solve_p99_ms"] for r in runs
                          if r["mpc_solve_p99_ms"] is not None]
                if solved:
                    out["tick_ms_by_config"][name]["mpc_solve_p99_ms"] = round(max(solved), 3)
        ref_name = f"raw-libsumo-{n}" if backend == "sumo" else f"raw-highway-env-{n}"
        out["reference"][ref_name] = {k: round(_median(raws, k), 4) for k in
                                      ("step_ms", "read_ms", "tick_ms", "road_users",
                                       "real_time_factor")}
        raw_tick = out["reference"][ref_name]["tick_ms"]
        for mode in MODES:
            for cameras in (False, True):
                name = config_name(backend, mode, cameras, n)
                t = out["tick_ms_by_config"][name]
                out["ratio_to_raw"][name] = round(t["tick_mean_ms"] / raw_tick, 3)
                out["ratio_to_raw_without_log"][name] = round(
                    t["tick_mean_without_log_ms"] / raw_tick, 3)
    return out
