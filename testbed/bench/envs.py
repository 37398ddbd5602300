"""``testbed bench --envs``: environment steps per second, against raw highway-env.

Configurations: each backend with and without the cameras (assistance off), and each
backend without cameras with the co-pilot (``full``). The reference is raw highway-env
``intersection-v2`` measured in the same run, twice: with the exact configuration our
highway world gives it (10 Hz continuous control, the scenario's traffic: the fair
baseline of the ratio) and with its own default configuration (1 Hz meta-actions over
15 Hz simulation, kinematics observation: what its users see). Only ``step`` is timed,
resets are not; each measurement runs in its own process, one after the other.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import time
from pathlib import Path
from typing import Any

import numpy as np

from testbed.bench.machine import machine
from testbed.envs.intersection import DEFAULT_SCENARIO, IntersectionEnv
from testbed.fileio import write_atomic
from testbed.scenario import load_scenario
from testbed.sim.highway import raw_reference

CONFIGS = (("sumo", False, "off"), ("sumo", True, "off"), ("highway", False, "off"),
           ("highway", True, "off"), ("sumo", False, "full"), ("highway", False, "full"))
_ACTION = np.array([0.0, 0.25, 0.0], np.float32)
_WARMUP_S = (20.0, 20.0)


def _timed(env: Any, steps: int, seed: int, action: Any) -> list[float]:
    times: list[float] = []
    env.reset(seed=seed)
    while len(times) < steps:
        t0 = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        times.append(time.perf_counter() - t0)
        if terminated or truncated:
            seed += 1
            env.reset(seed=seed)
    return times


def _stats(times: list[float]) -> dict[str, float]:
    ms = np.array(times) * 1e3
    return {"steps": len(times), "steps_per_s": round(len(times) / float(ms.sum() / 1e3), 2),
            "step_ms_p50": round(float(np.percentile(ms, 50)), 3),
            "step_ms_p99": round(float(np.percentile(ms, 99)), 3)}


def _env_rate(args: tuple[str, bool, str, int, int]) -> dict[str, Any]:
    backend, cameras, assistance, steps, seed = args
    env = IntersectionEnv(backend=backend, cameras=cameras, assistance=assistance,
                          warmup_s=_WARMUP_S, duration_s=60.0)
    try:
        return _stats(_timed(env, steps, seed, _ACTION))
    finally:
        env.close()


def _raw_highway_rate(args: tuple[bool, int, int]) -> dict[str, Any]:
    # The raw reference (testbed/sim/highway.py, the package's only importer of
    # highway_env): with the configuration our world gives it, the fair reference, or
    # with the environment's own default.

    ours, steps, seed = args
    sc = load_scenario(DEFAULT_SCENARIO) if ours else None
    return _stats(raw_reference(sc, seed, steps)["step_s"])


def _in_child(fn: Any, arg: Any) -> Any:
    ctx = mp.get_context("spawn")  # a fresh interpreter: no simulator left from before
    with ctx.Pool(1, maxtasksperchild=1) as pool:
        return pool.apply(fn, (arg,))


def run_env_bench(out: Path, quick: bool = False) -> dict[str, Any]:
    """Measure and write ``out`` (JSON) and a markdown table beside it."""
    steps = 60 if quick else 400
    result: dict[str, Any] = {
        "machine": machine(),
        "steps": steps, "scenario": DEFAULT_SCENARIO.name, "envs": {}, "reference": {},
        "ratio_to_raw_highway": {}}
    result["reference"]["raw-intersection-v2-our-config"] = _in_child(
        _raw_highway_rate, (True, steps, 0))
    result["reference"]["raw-intersection-v2-default"] = _in_child(
        _raw_highway_rate, (False, steps, 0))
    raw = result["reference"]["raw-intersection-v2-our-config"]["steps_per_s"]
    for backend, cameras, assistance in CONFIGS:
        name = f"{backend}-{'cameras' if cameras else 'nocameras'}-{assistance}"
        r = _in_child(_env_rate, (backend, cameras, assistance, steps, 0))
        result["envs"][name] = r
        # How many times slower than raw highway-env with our configuration.
        result["ratio_to_raw_highway"][name] = round(raw / r["steps_per_s"], 2)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, json.dumps(result, indent=2) + "\n")
    lines = ["| configuration | steps/s | p50 step [ms] | p99 step [ms] | x raw highway-env |",
             "|---|---|---|---|---|"]
    for name, r in {**result["envs"], **result["reference"]}.items():
        ratio = result["ratio_to_raw_highway"].get(name)
        lines.append(f"| {name} | {r['steps_per_s']:.1f} | {r['step_ms_p50']:.2f} | "
                     f"{r['step_ms_p99']:.2f} | "
                     f"{'-' if ratio is None else f'{ratio:.2f}'} |")
    table = "\n".join(lines) + "\n"
    write_atomic(out.with_suffix(".md"),
        f"Environment steps per second ({steps} steps each, {result['machine']['cores']} "
        f"cores, `testbed bench --envs`); the ratio is raw `intersection-v2` (our "
        f"configuration) steps/s over ours.\n\n" + table)
    print(table)
    return result
