"""``testbed bench``: closed-loop speed against raw libsumo, measured in one run.

Each measurement runs in its own process (libsumo: one simulation per process) and on
one core at a time. The reference is plain libsumo stepping the same network, traffic
and warm-up, reading every road user's state with getters; our overhead is reported as
the ratio of the closed-loop tick to that reference tick.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import platform
import statistics
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from testbed.fileio import write_atomic
from testbed.scenario import LIBRARY_DIR, load_scenario

BENCH_DIR = LIBRARY_DIR.parent / "bench"
CONFIGS = {"20": BENCH_DIR / "light_20.yaml", "70": BENCH_DIR / "queues_70.yaml",
           "100": BENCH_DIR / "dense_100.yaml"}


def _closed_loop(args: tuple[str, int, float]) -> dict[str, Any]:
    from testbed.loop.episode import TICK_STAGES, run_episode
    from testbed.loop.setup import prepare

    path, seed, duration = args
    scenario = replace(load_scenario(path), duration_s=duration)
    result = run_episode(prepare(scenario, seed=seed))
    t = result.timing
    ticks = t["ticks"]
    loop_s = t["driver"] + t["copilot"] + t["world"] + t["metrics"]
    n_users = float(np.mean([r.n_others for r in result.ticks]))
    per_tick = 1e3 * np.array(result.tick_stage_s)  # [ticks, stages] ms
    stages = {name: per_tick[:, i] for i, name in enumerate(TICK_STAGES)}
    stages["tick"] = per_tick.sum(axis=1)
    return {
        "ticks": ticks, "road_users": n_users,
        "tick_ms": 1e3 * loop_s / ticks,
        "percentiles_ms": {k: {"p50": float(np.percentile(v, 50)),
                               "p99": float(np.percentile(v, 99))} for k, v in stages.items()},
        "stage_ms": {k: 1e3 * t[k] / ticks for k in
                     ("driver", "world", "sumo_step", "sumo_read", "metrics")},
        "real_time_factor": ticks * scenario.step_s / loop_s,
    }


def _raw(args: tuple[str, int, int]) -> dict[str, Any]:
    from testbed.loop.setup import prepare
    from testbed.sim.network import BuiltNetwork
    from testbed.sim.sumo import SumoWorld, raw_reference

    path, seed, ticks = args
    setup = prepare(path, seed=seed)
    assert isinstance(setup.network, BuiltNetwork)  # the benchmark runs SUMO
    world = SumoWorld(setup.scenario, setup.network, setup.route, setup.net, seed,
                      np.random.default_rng(np.random.SeedSequence(seed).spawn(2)[0]))
    ref = raw_reference(world, ticks)
    ref["real_time_factor"] = setup.scenario.step_s / ((ref["step_ms"] + ref["read_ms"]) / 1e3)
    return ref


def _in_child(fn: Any, arg: Any) -> Any:
    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    with ctx.Pool(1, maxtasksperchild=1) as pool:
        return pool.apply(fn, (arg,))


def run_bench(out: Path, quick: bool = False) -> dict[str, Any]:
    """Measure and write the JSON report (and a markdown table beside it)."""
    seeds = [0] if quick else [0, 1, 2, 3, 4]
    duration = 10.0 if quick else 60.0
    result: dict[str, Any] = {
        "machine": {"cpu": platform.processor() or platform.machine(),
                    "cores": os.cpu_count(), "python": platform.python_version(),
                    "platform": platform.platform()},
        "real_time_factor": {}, "tick_ms": {}, "stage_mean_ms": {}, "reference": {},
        "ratio_to_raw": {}, "road_users": {},
    }
    from importlib.metadata import version

    result["machine"]["sumo"] = version("eclipse-sumo")
    result["machine"]["numpy"] = np.__version__
    for n, path in CONFIGS.items():
        # Interleaved, so that a slow spell of a noisy machine hits both sides alike.
        loops, raws = [], []
        for s in seeds:
            loops.append(_in_child(_closed_loop, (str(path), s, duration)))
            raws.append(_in_child(_raw, (str(path), s, int(loops[-1]["ticks"]))))
        name = f"sumo-driver-only-nocameras-{n}"
        tick = statistics.median(r["tick_ms"] for r in loops)
        raw_tick = statistics.median(r["step_ms"] + r["read_ms"] for r in raws)
        result["real_time_factor"][name] = statistics.median(
            r["real_time_factor"] for r in loops)
        result["stage_mean_ms"][name] = {
            "total": tick,
            **{k: statistics.median(r["stage_ms"][k] for r in loops)
               for k in loops[0]["stage_ms"]}}
        # stage -> p50/p99 per tick (median over seeds), per configuration
        result["tick_ms"][name] = {
            k: {q: statistics.median(r["percentiles_ms"][k][q] for r in loops)
                for q in ("p50", "p99")} for k in loops[0]["percentiles_ms"]}
        result["road_users"][name] = statistics.median(r["road_users"] for r in loops)
        result["reference"][f"raw-libsumo-{n}"] = {
            "step_ms": statistics.median(r["step_ms"] for r in raws),
            "read_ms": statistics.median(r["read_ms"] for r in raws),
            "road_users": statistics.median(r["road_users"] for r in raws),
            "real_time_factor": statistics.median(r["real_time_factor"] for r in raws)}
        result["ratio_to_raw"][name] = tick / raw_tick
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, json.dumps(result, indent=2) + "\n")
    lines = ["| configuration | road users | real-time factor | mean tick [ms] | p99 tick [ms] "
             "| raw libsumo tick [ms] | ratio |", "|---|---|---|---|---|---|---|"]
    for name, rtf in result["real_time_factor"].items():
        n = name.rsplit("-", 1)[1]
        ref = result["reference"][f"raw-libsumo-{n}"]
        lines.append(f"| {name} | {result['road_users'][name]:.0f} | {rtf:.0f}x | "
                     f"{result['stage_mean_ms'][name]['total']:.3f} | "
                     f"{result['tick_ms'][name]['tick']['p99']:.3f} | "
                     f"{ref['step_ms'] + ref['read_ms']:.3f} | "
                     f"{result['ratio_to_raw'][name]:.2f} |")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return result


SENSOR_SCENARIO = BENCH_DIR / "queues_70.yaml"
SENSOR_PASSES = 3  # timing passes over the recorded ticks; each tick's least counts


def _record_states(args: tuple[str, int, int]) -> tuple[list[Any], Any]:
    """World states of ``ticks`` closed-loop ticks (driver-only) and the map."""
    from testbed.sensors.contact_sheet import recorded_states

    path, seed, ticks = args
    return recorded_states(Path(path), seed, ticks)


def _time_sensors(args: tuple[list[Any], Any, str, bool]) -> dict[str, Any]:
    import time

    import cv2

    from testbed.datatypes import DriverInput
    from testbed.scenario import Weather
    from testbed.sensors.camera import CameraConfig
    from testbed.sensors.suite import SensorSuite

    states, geometry, weather, cameras = args
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    cv2.setNumThreads(1)
    driver = DriverInput(0.0, 0.2, 0.0)
    ms = np.zeros((SENSOR_PASSES, len(states)))
    for k in range(SENSOR_PASSES):  # the same seed: every pass does the same work
        suite = SensorSuite(np.random.default_rng(0),
                            camera=CameraConfig() if cameras else None, geometry=geometry,
                            weather=Weather(weather))
        for i, s in enumerate(states):
            t0 = time.perf_counter()
            suite.measure(s, driver)
            ms[k, i] = 1e3 * (time.perf_counter() - t0)
    # The least of the passes per tick: what the tick costs without the time other
    # processes took from the core (on a loaded machine that is most of the spread).
    arr = ms.min(axis=0)[10:]  # the first ticks warm caches up
    return {"mean_ms": float(arr.mean()), "p50_ms": float(np.percentile(arr, 50)),
            "p99_ms": float(np.percentile(arr, 99)), "ticks": len(arr)}


def run_sensor_bench(out: Path, quick: bool = False) -> dict[str, Any]:
    """Per-tick cost of the sensor suite with and without the three cameras (default size),
    on one core, over recorded world states of the 70-user bench scenario; writes the JSON
    report and a markdown table beside it."""
    ticks = 60 if quick else 300
    states, geometry = _in_child(_record_states, (str(SENSOR_SCENARIO), 0, ticks))
    n_users = float(np.mean([len(s.others) for s in states]))
    rows: dict[str, Any] = {}
    for name, weather, cams in (("sensors-nocameras", "clear", False),
                                ("sensors-3cameras-clear", "clear", True),
                                ("sensors-3cameras-rain", "rain", True),
                                ("sensors-3cameras-night", "night", True),
                                ("sensors-3cameras-low_sun", "low_sun", True)):
        rows[name] = _in_child(_time_sensors, (states, geometry, weather, cams))
    result = {"machine": {"cpu": platform.processor() or platform.machine(),
                          "cores": os.cpu_count(), "python": platform.python_version(),
                          "load_average_1min": os.getloadavg()[0]},
              "scenario": SENSOR_SCENARIO.name, "road_users": n_users,
              "image": "3 x 128x96 RGB", "one_core": True, "per_tick": rows}
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, json.dumps(result, indent=2) + "\n")
    lines = ["| configuration | road users | mean tick [ms] | p50 [ms] | p99 [ms] |",
             "|---|---|---|---|---|"]
    for name, r in rows.items():
        lines.append(f"| {name} | {n_users:.0f} | {r['mean_ms']:.3f} | {r['p50_ms']:.3f} | "
                     f"{r['p99_ms']:.3f} |")
    lines += ["", f"One core, {SENSOR_SCENARIO.name}, 3 cameras at 128x96; 1-minute load "
                  f"average of the machine while measuring: {os.getloadavg()[0]:.2f} "
                  f"on {os.cpu_count()} cores (a loaded machine inflates every figure).",
              "Timed: one `SensorSuite.measure` call (CAN, IMU, GNSS, past trajectory and, "
              "with cameras, rendering, blur and noise of the three images); the JPEG "
              "encoding of the episode log happens in the log writer, outside it. Each "
              f"tick counts with the least of {SENSOR_PASSES} passes over the same ticks."]
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return result


def _time_predictor(args: tuple[list[Any], Any, str | None]) -> dict[str, Any]:
    import time

    import cv2

    from testbed.datatypes import DriverInput
    from testbed.predict.model import ModelSpec, TrajectoryModel, use_threads
    from testbed.sensors.camera import CameraConfig
    from testbed.sensors.suite import SensorSuite

    states, geometry, model_path = args
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    cv2.setNumThreads(1)
    use_threads(1)
    suite = SensorSuite(np.random.default_rng(0), camera=CameraConfig(), geometry=geometry)
    driver = DriverInput(0.0, 0.2, 0.0)
    frames = [suite.measure(s, driver) for s in states]
    model = (TrajectoryModel.load(Path(model_path)) if model_path
             else TrajectoryModel(ModelSpec()).eval()).compile().reseed(0)
    ms = []
    for f in frames:
        t0 = time.perf_counter()
        model.predict(f)
        ms.append(1e3 * (time.perf_counter() - t0))
    arr = np.array(ms[10:])
    return {"mean_ms": float(arr.mean()), "p50_ms": float(np.percentile(arr, 50)),
            "p99_ms": float(np.percentile(arr, 99)), "predictions": len(arr),
            "model": model_path or "untrained default spec",
            "train_s": model.meta.get("train_s"), "spec": model.spec.to_dict()}


def run_predictor_bench(out: Path, model: Path | None = None, quick: bool = False
                        ) -> dict[str, Any]:
    """One online prediction at batch 1 (variational net, confidence estimator, odometry
    expert and arbiter, three 128x96 cameras resized to the model's input) on one core,
    over sensor frames of the 70-user bench scenario."""
    ticks = 60 if quick else 300
    states, geometry = _in_child(_record_states, (str(SENSOR_SCENARIO), 0, ticks))
    r = _in_child(_time_predictor, (states, geometry, str(model) if model else None))
    result = {"machine": {"cpu": platform.processor() or platform.machine(),
                          "cores": os.cpu_count(), "python": platform.python_version(),
                          "load_average_1min": os.getloadavg()[0]},
              "one_core": True, "batch": 1, **r}
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, json.dumps(result, indent=2) + "\n")
    md = (f"| predictions | mean [ms] | p50 [ms] | p99 [ms] |\n|---|---|---|---|\n"
          f"| {r['predictions']} | {r['mean_ms']:.3f} | {r['p50_ms']:.3f} | "
          f"{r['p99_ms']:.3f} |\n\nModel: {r['model']}; training time "
          f"{r['train_s']} s. One core, batch 1, traced networks; 1-minute load average "
          f"while measuring: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores.\n")
    out.with_suffix(".md").write_text(md)
    print(md)
    return result


DEFAULT_BATTERY = Path(__file__).resolve().parent.parent / "scenarios" / "batteries" / \
    "default.yaml"


def run_battery_bench(out: Path, battery: Path | None = None, quick: bool = False
                      ) -> dict[str, Any]:
    """Battery throughput with 1 and 2 workers, and the parallel efficiency
    ``T1 / (2 * T2)``: the same battery (the default one unless given) run twice into
    temporary folders, without the report. ``quick``: only the first 4 episodes."""
    import tempfile

    from testbed.battery.runner import run_battery
    from testbed.battery.spec import plan

    battery = battery or DEFAULT_BATTERY
    _, jobs = plan(battery)
    only = tuple(f"{j.id}-{m}" for j in jobs for m in j.modes)[:4 if quick else None]
    runs: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="testbed-bench-battery-") as tmp:
        for workers in (1, 2):
            load = os.getloadavg()[0]
            t0 = time.perf_counter()
            res = run_battery(battery, Path(tmp) / f"w{workers}", workers=workers,
                              only=only, report=False)
            wall = time.perf_counter() - t0
            runs[str(workers)] = {
                "workers": workers, "wall_s": round(wall, 2), "episodes": len(res.rows),
                "failed": sum(bool(r["failed"]) for r in res.rows),
                "episodes_per_hour": round(3600 * len(res.rows) / wall, 1),
                "load_average_1min_before": load}
    t1, t2 = runs["1"]["wall_s"], runs["2"]["wall_s"]
    result = {"machine": {"cpu": platform.processor() or platform.machine(),
                          "cores": os.cpu_count(), "python": platform.python_version()},
              "battery": str(battery), "quick": quick, "runs": runs,
              "parallel_efficiency": round(t1 / (2 * t2), 4)}
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, json.dumps(result, indent=2) + "\n")
    md = ["| workers | episodes | wall [s] | episodes per hour |", "|---|---|---|---|"]
    md += [f"| {r['workers']} | {r['episodes']} | {r['wall_s']:.1f} | "
           f"{r['episodes_per_hour']:.0f} |" for r in runs.values()]
    md.append(f"\nParallel efficiency with 2 workers: {100 * result['parallel_efficiency']:.1f}"
              f" % ({battery.name}, {os.cpu_count()} cores).")
    out.with_suffix(".md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return result
