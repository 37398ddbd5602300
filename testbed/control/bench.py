"""MPC benchmark: solve time and failure rate of each solver configuration on world states
recorded from driver-only episodes of our scenarios, all in the same run.

Every recorded tick with a road user within 60 m is one solve, in tick order (so warm
starts carry over as during an intervention), with the driver's input held as the
reference and the nearest ``max_users`` users as obstacles. ``results/bench/mpc.json`` and
``mpc.md`` hold the figures. Run on one core: ``taskset -c 0``.
"""

from __future__ import annotations

import dataclasses
import json
import platform
from pathlib import Path

import numpy as np

from testbed.control.corridor import Corridor
from testbed.control.mpc import (
    DEFAULT_MPC,
    FATROP_WARM,
    IPOPT_WARM,
    QP_OSQP,
    QP_PIQP,
    QP_PIQP_RTI,
    QP_QRQP,
    Mpc,
    SolverConfig,
)
from testbed.control.risk import RiskMonitor
from testbed.datatypes import AppliedControl, DriverInput, WorldState
from testbed.loop.episode import CoPilot, run_episode

SCENARIOS = ("scenarios/library/four_way_signalised.yaml",
             "scenarios/library/four_way_unsignalised.yaml")
CONFIGS: tuple[SolverConfig, ...] = (QP_PIQP, QP_PIQP_RTI, IPOPT_WARM, FATROP_WARM, QP_QRQP,
                                     QP_OSQP)


class _Recorder(CoPilot):
    def __init__(self) -> None:
        self.ticks: list[tuple[WorldState, AppliedControl]] = []

    def correct(self, world: WorldState, driver: DriverInput, control: AppliedControl
                ) -> AppliedControl:
        self.ticks.append((world, control))
        return control


def record(scenario: str, seed: int) -> tuple[list[tuple[WorldState, AppliedControl]], Corridor]:
    """The world states and driver controls of one driver-only episode."""
    from testbed.loop.setup import prepare

    setup = prepare(Path(scenario), seed=seed)
    rec = _Recorder()
    run_episode(setup, rec)
    return rec.ticks, Corridor.from_route(setup.route)


def run_mpc_bench(out: Path, *, seeds: int = 1, max_ticks: int = 400,
                  configs: tuple[SolverConfig, ...] = CONFIGS) -> dict[str, object]:
    """Measure every configuration on the same recorded ticks; write ``out`` (.json, .md)."""
    cfg = dataclasses.replace(DEFAULT_MPC, deadline_s=None)
    cases = []
    for scenario in SCENARIOS:
        for seed in range(seeds):
            ticks, corridor = record(scenario, seed)
            for world, control in ticks:
                if len(world.others) == 0:
                    continue
                d = np.hypot(world.others.xy_m[:, 0] - world.ego.x_m,
                             world.others.xy_m[:, 1] - world.ego.y_m)
                if d.min() < 60.0:
                    cases.append((world, control, corridor))
    cases = cases[:max_ticks]
    monitor = RiskMonitor()
    times = np.asarray((np.arange(cfg.steps) + 1) * cfg.dt_s, dtype=np.float64)
    forecasts = [monitor.forecast(w, times) for w, _, _ in cases]
    rows = []
    for solver in configs:
        mpc = Mpc(cfg, solver=solver)
        ms, fails, soft = [], 0, 0
        prev_t = None
        for (world, control, corridor), fc in zip(cases, forecasts, strict=True):
            if prev_t is None or abs(world.time_s - prev_t - 0.1) > 1e-6:
                mpc.reset()  # a new stretch: cold start
            prev_t = world.time_s
            ref = np.tile([control.road_wheel_angle_rad, control.accel_mps2], (cfg.steps, 1))
            sol = mpc.solve(world.ego, control, ref, fc, corridor)
            ms.append(sol.solve_s * 1e3)
            fails += not sol.ok
            soft += sol.ok and sol.max_slack > cfg.slack_tol
        a = np.array(ms)
        name = solver.name + (f"-{solver.max_iter}it" if solver.plugin == "qp" else "")
        rows.append({"solver": name, "solves": len(a),
                     "p50_ms": round(float(np.percentile(a, 50)), 3),
                     "p99_ms": round(float(np.percentile(a, 99)), 3),
                     "max_ms": round(float(a.max()), 3),
                     "failure_rate": round(fails / max(len(a), 1), 4),
                     "soft_rate": round(soft / max(len(a), 1), 4)})
    users = [min(len(fc), cfg.max_users) for fc in forecasts]
    result = {"steps": cfg.steps, "dt_s": cfg.dt_s, "max_users": cfg.max_users,
              "scenarios": list(SCENARIOS), "seeds": seeds,
              "users_per_solve_mean": round(float(np.mean(users)), 2),
              "users_per_solve_max": int(max(users)), "configs": rows,
              "machine": platform.processor() or platform.machine()}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    lines = ["| solver | solves | p50 [ms] | p99 [ms] | max [ms] | failures | soft |",
             "|---|---|---|---|---|---|---|"]
    lines += [f"| {r['solver']} | {r['solves']} | {r['p50_ms']} | {r['p99_ms']} | "
              f"{r['max_ms']} | {100 * float(r['failure_rate']):.1f}% | "  # type: ignore[arg-type]
              f"{100 * float(r['soft_rate']):.1f}% |" for r in rows]  # type: ignore[arg-type]
    out.with_suffix(".md").write_text(
        f"MPC N={cfg.steps}, dt={cfg.dt_s} s, up to {cfg.max_users} road users "
        f"(mean {result['users_per_solve_mean']}), {len(cases)} recorded ticks\n\n"
        + "\n".join(lines) + "\n")
    return result
