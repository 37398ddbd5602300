"""``testbed bench --sensors``: the sensor suite's cost per tick, with and without cameras."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from testbed.bench.loop import BENCH_DIR, in_child, one_core
from testbed.bench.machine import machine
from testbed.datatypes import DriverInput
from testbed.fileio import write_atomic
from testbed.loop.scene import recorded_states
from testbed.scenario import Weather
from testbed.scenario.sensors import CameraConfig
from testbed.sensors.suite import SensorSuite

SENSOR_SCENARIO = BENCH_DIR / "queues_70.yaml"
SENSOR_PASSES = 3  # timing passes over the recorded ticks; each tick's least counts


def _record_states(args: tuple[str, int, int]) -> tuple[list[Any], Any]:
    """World states of ``ticks`` closed-loop ticks (driver-only) and the map."""
    path, seed, ticks = args
    return recorded_states(Path(path), seed, ticks)


def _time_sensors(args: tuple[list[Any], Any, str, bool]) -> dict[str, Any]:
    states, geometry, weather, cameras = args
    one_core()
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
    states, geometry = in_child(_record_states, (str(SENSOR_SCENARIO), 0, ticks))
    n_users = float(np.mean([len(s.others) for s in states]))
    rows: dict[str, Any] = {}
    for name, weather, cams in (("sensors-nocameras", "clear", False),
                                ("sensors-3cameras-clear", "clear", True),
                                ("sensors-3cameras-rain", "rain", True),
                                ("sensors-3cameras-night", "night", True),
                                ("sensors-3cameras-low_sun", "low_sun", True)):
        rows[name] = in_child(_time_sensors, (states, geometry, weather, cams))
    result = {"machine": machine(),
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
    write_atomic(out.with_suffix(".md"), "\n".join(lines) + "\n")
    print("\n".join(lines))
    return result


