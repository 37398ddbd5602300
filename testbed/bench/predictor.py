"""``testbed bench --predictor``: the online predictor's latency."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from testbed.bench.loop import in_child, one_core
from testbed.bench.machine import machine
from testbed.bench.sensors import SENSOR_SCENARIO, _record_states
from testbed.datatypes import DriverInput
from testbed.fileio import write_atomic
from testbed.predict.model import ModelSpec, TrajectoryModel, use_threads
from testbed.scenario.sensors import CameraConfig
from testbed.sensors.suite import SensorSuite


def _time_predictor(args: tuple[list[Any], Any, str | None]) -> dict[str, Any]:
    states, geometry, model_path = args
    one_core()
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


def predictor_latency(model: Path | None = None, quick: bool = False) -> dict[str, Any]:
    """One online prediction at batch 1 on one core: mean, p50, p99 over sensor frames of
    the 70-user bench scenario (each in a fresh process)."""
    ticks = 60 if quick else 300
    states, geometry = in_child(_record_states, (str(SENSOR_SCENARIO), 0, ticks))
    r: dict[str, Any] = in_child(_time_predictor,
                                 (states, geometry, str(model) if model else None))
    return r


def run_predictor_bench(out: Path, model: Path | None = None, quick: bool = False
                        ) -> dict[str, Any]:
    """One online prediction at batch 1 (variational net, confidence estimator, odometry
    expert and arbiter, three 128x96 cameras resized to the model's input) on one core,
    over sensor frames of the 70-user bench scenario."""
    r = predictor_latency(model, quick)
    result = {"machine": machine(),
              "one_core": True, "batch": 1, **r}
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, json.dumps(result, indent=2) + "\n")
    md = (f"| predictions | mean [ms] | p50 [ms] | p99 [ms] |\n|---|---|---|---|\n"
          f"| {r['predictions']} | {r['mean_ms']:.3f} | {r['p50_ms']:.3f} | "
          f"{r['p99_ms']:.3f} |\n\nModel: {r['model']}; training time "
          f"{r['train_s']} s. One core, batch 1, the networks on ONNX Runtime; 1-minute "
          f"load average while measuring: {os.getloadavg()[0]:.2f} on {os.cpu_count()} "
          "cores.\n")
    write_atomic(out.with_suffix(".md"), md)
    print(md)
    return result


