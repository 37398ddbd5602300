"""MPC benchmark: solve time and failure rate of each solver configuration on world states
recorded from driver-only episodes of our scenarios, all in the same run.

Every recorded tick with a road user within 60 m is one solve, in tick order (so warm
starts carry over as during an intervention; a new episode or a gap in the ticks starts
cold), with the driver's input held as the reference and the road users as the co-pilot
forecasts them (``RiskMonitor.forecast``, its motion model having observed every tick of
the episode) as obstacles.

- :func:`run_mpc_bench` (``testbed bench --mpc``): every configuration at the default
  problem, up to ``max_users`` users (the nearest in gap) in the slots; writes
  ``results/bench/mpc.json`` and ``mpc.md``.
- :func:`mpc_grid` (for ``testbed bench``): solve times per solver, horizon N and number of
  road users passed as obstacles.

Solves are timed in the calling process; run it on one core (``taskset -c 0``).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from testbed.bench.machine import machine
from testbed.control.base import CoPilot
from testbed.control.copilot import CoPilotConfig
from testbed.control.corridor import Corridor
from testbed.control.motion import UserForecast
from testbed.control.mpc import (
    DEFAULT_MPC,
    FATROP_WARM,
    IPOPT_WARM,
    QP_OSQP,
    QP_PIQP,
    QP_PIQP_RTI,
    QP_QRQP,
    Mpc,
    MpcConfig,
    SolverConfig,
)
from testbed.control.risk import RiskMonitor
from testbed.datatypes import AppliedControl, DriverInput, WorldState
from testbed.fileio import write_atomic
from testbed.loop.episode import run_episode
from testbed.loop.setup import prepare

SCENARIOS = ("scenarios/library/four_way_signalised.yaml",
             "scenarios/library/four_way_unsignalised.yaml")
CONFIGS: tuple[SolverConfig, ...] = (QP_PIQP, QP_PIQP_RTI, IPOPT_WARM, FATROP_WARM, QP_QRQP,
                                     QP_OSQP)
#: the grid's alternatives to the co-pilot's solver, the first one also in a quick run
#: (not fatrop: it fails conflicts that PIQP solves, e.g. tests/control_cases.py's left
#: turn; ``testbed bench --mpc`` still measures it beside every other configuration)
GRID_ALTERNATIVES: tuple[SolverConfig, ...] = (QP_PIQP, IPOPT_WARM)
NEAR_M = 60.0  # a tick is a case when a road user is this close
TICK_S = 0.1  # the loop's tick: consecutive recorded ticks carry the warm start


class _Recorder(CoPilot):
    def __init__(self) -> None:
        self.ticks: list[tuple[WorldState, AppliedControl]] = []

    def correct(self, world: WorldState, driver: DriverInput, control: AppliedControl
                ) -> AppliedControl:
        self.ticks.append((world, control))
        return control


def record(scenario: str, seed: int) -> tuple[list[tuple[WorldState, AppliedControl]], Corridor]:
    """The world states and driver controls of one driver-only episode."""
    setup = prepare(Path(scenario), seed=seed)
    rec = _Recorder()
    run_episode(setup, rec)
    return rec.ticks, Corridor.from_route(setup.route)


@dataclasses.dataclass(frozen=True, slots=True, eq=False)
class _Case:
    """A recorded tick with a road user near: what one solve gets."""

    world: WorldState
    control: AppliedControl
    corridor: Corridor
    episode: int
    users: UserForecast  # the co-pilot's forecast at dt, 2 dt, ... (the longest horizon)


def _cases(seeds: int, steps: int, dt_s: float) -> list[_Case]:
    """Every tick of driver-only episodes (``SCENARIOS`` x seeds) with a road user within
    ``NEAR_M``, in tick order, with the road users forecast for ``steps`` steps of
    ``dt_s``. Each episode's risk monitor observes all of its ticks (the turn rates of
    its motion model), as the co-pilot's does."""
    times = np.asarray((np.arange(steps) + 1) * dt_s, dtype=np.float64)
    cases = []
    for episode, (scenario, seed) in enumerate(
            (sc, sd) for sc in SCENARIOS for sd in range(seeds)):
        ticks, corridor = record(scenario, seed)
        monitor = RiskMonitor()
        observe = getattr(monitor.motion, "observe", None)
        for world, control in ticks:
            if observe is not None:
                observe(world.time_s, world.others)
            if len(world.others) == 0:
                continue
            d = np.hypot(world.others.xy_m[:, 0] - world.ego.x_m,
                         world.others.xy_m[:, 1] - world.ego.y_m)
            if d.min() < NEAR_M:
                cases.append(_Case(world, control, corridor, episode,
                                   monitor.forecast(world, times)))
    return cases


def _nearest(case: _Case, k: int, steps: int) -> UserForecast | None:
    """The ``k`` forecast users nearest the ego now (within ``NEAR_M``), over the first
    ``steps`` forecast steps; None when fewer than ``k`` are that near."""
    world, fc = case.world, case.users
    index = {uid: i for i, uid in enumerate(world.others.ids)}
    rows = [index[uid] for uid in fc.ids]
    xy = world.others.xy_m[rows].reshape(-1, 2)
    d = np.hypot(xy[:, 0] - world.ego.x_m, xy[:, 1] - world.ego.y_m)
    order = [i for i in np.argsort(d, kind="stable").tolist() if d[i] < NEAR_M][:k]
    if len(order) < k:
        return None
    sel = np.asarray(order, dtype=np.int64)
    return UserForecast(tuple(fc.ids[i] for i in order), fc.xy_m[sel, :steps],
                        fc.heading_rad[sel, :steps], fc.length_m[sel], fc.width_m[sel])


def _solver_name(solver: SolverConfig) -> str:
    return solver.name + (f"-{solver.max_iter}it" if solver.plugin == "qp" else "")


def _solve_series(cfg: MpcConfig, solver: SolverConfig,
                  cases: Iterable[tuple[_Case, UserForecast]]) -> dict[str, object]:
    """Time one solve per case, in order (warm starts carry over between consecutive ticks
    of an episode), with the driver's control held as the reference."""
    t0 = time.perf_counter()
    mpc = Mpc(cfg, solver=solver)
    build_s = time.perf_counter() - t0
    ms, ok, soft = [], 0, 0
    prev: _Case | None = None
    for case, users in cases:
        if (prev is None or case.episode != prev.episode
                or abs(case.world.time_s - prev.world.time_s - TICK_S) > 1e-6):
            mpc.reset()  # a new stretch: cold start
        prev = case
        c = case.control
        ref = np.tile([c.road_wheel_angle_rad, c.accel_mps2], (cfg.steps, 1))
        sol = mpc.solve(case.world.ego, c, ref, users, case.corridor)
        ms.append(sol.solve_s * 1e3)
        ok += bool(sol.ok)
        soft += bool(sol.ok and sol.max_slack > cfg.slack_tol)
    a = np.array(ms)
    n = len(a)

    def pct(q: float) -> float | None:
        return round(float(np.percentile(a, q)), 3) if n else None

    return {"solver": _solver_name(solver), "solves": n, "p50_ms": pct(50),
            "p99_ms": pct(99), "max_ms": pct(100),
            "success_rate": round(ok / n, 4) if n else None,
            "failure_rate": round((n - ok) / n, 4) if n else None,
            "soft_rate": round(soft / n, 4) if n else None, "build_s": round(build_s, 3)}


def run_mpc_bench(out: Path, *, seeds: int = 1, max_ticks: int = 400,
                  configs: tuple[SolverConfig, ...] = CONFIGS) -> dict[str, object]:
    """Measure every configuration on the same recorded ticks; write ``out`` (.json, .md)."""
    cfg = dataclasses.replace(DEFAULT_MPC, deadline_s=None)
    cases = _cases(seeds, cfg.steps, cfg.dt_s)[:max_ticks]
    rows = [_solve_series(cfg, solver, ((c, c.users) for c in cases)) for solver in configs]
    for r in rows:  # the file keeps its columns
        del r["success_rate"], r["build_s"]
    users = [min(len(c.users), cfg.max_users) for c in cases]
    result = {"steps": cfg.steps, "dt_s": cfg.dt_s, "max_users": cfg.max_users,
              "scenarios": list(SCENARIOS), "seeds": seeds,
              "users_per_solve_mean": round(float(np.mean(users)), 2),
              "users_per_solve_max": int(max(users)), "configs": rows,
              "machine": machine()}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, json.dumps(result, indent=2) + "\n")
    lines = ["| solver | solves | p50 [ms] | p99 [ms] | max [ms] | failures | soft |",
             "|---|---|---|---|---|---|---|"]
    lines += [f"| {r['solver']} | {r['solves']} | {r['p50_ms']} | {r['p99_ms']} | "
              f"{r['max_ms']} | {100 * float(r['failure_rate']):.1f}% | "  # type: ignore[arg-type]
              f"{100 * float(r['soft_rate']):.1f}% |" for r in rows]  # type: ignore[arg-type]
    write_atomic(out.with_suffix(".md"),
        f"MPC N={cfg.steps}, dt={cfg.dt_s} s, up to {cfg.max_users} road users "
        f"(mean {result['users_per_solve_mean']}), {len(cases)} recorded ticks\n\n"
        + "\n".join(lines) + "\n")
    return result


def mpc_grid(horizons: Sequence[int] = (20, 30), road_users: Sequence[int] = (1, 4, 8),
             solvers: Sequence[SolverConfig] | None = None, max_ticks: int = 200,
             quick: bool = False) -> list[dict[str, object]]:
    """Solve time and success of each solver per horizon N and number of road users.

    The ticks are recorded once (one driver-only episode of each of ``SCENARIOS``) and
    shared by every row. For ``road_users = k`` the cases are the recorded ticks with at
    least k forecast road users (the co-pilot's: in range, followers left out) within
    ``NEAR_M`` of the ego, the first ``max_ticks`` of them in tick order, and each solve
    gets exactly the k nearest as obstacles, in an MPC of ``max_users = k`` slots (so a
    row's problem size is its k). Warm starts carry over between consecutive ticks. The
    problem is ``DEFAULT_MPC`` with ``steps = N`` and no deadline.

    Args:
        horizons: the horizons N (each with ``DEFAULT_MPC.dt_s``; N dt >= 2 s).
        road_users: the numbers of road users k (>= 1).
        solvers: the solver configurations; None: the co-pilot's (``CoPilotConfig().solver``)
            and ``GRID_ALTERNATIVES``.
        max_ticks: solves per row at most.
        quick: about 20 solves per row and, with ``solvers`` None, only the first
            alternative (well under a minute).

    Returns:
        One row per (solver, N, k), in that nesting order: ``solver`` (name), ``default``
        (the co-pilot's configuration), ``N``,
        ``road_users``, ``solves``, ``p50_ms``, ``p99_ms``, ``max_ms`` (wall-clock solve
        times; None when no tick had k users near), ``success_rate`` (share of solves
        with ``sol.ok``), ``soft_rate`` (share solved with a slack above ``slack_tol``),
        ``build_s`` (building the MPC, not in the solve times).
    """
    if not horizons or min(horizons) < 1 or not road_users or min(road_users) < 1:
        raise ValueError("mpc_grid: horizons and road_users must be non-empty and >= 1")
    if solvers is None:
        default = CoPilotConfig().solver
        alternatives = [s for s in GRID_ALTERNATIVES if s != default]
        solvers = [default, *alternatives[:1 if quick else None]]
    ticks = min(max_ticks, 20) if quick else max_ticks
    dt = DEFAULT_MPC.dt_s
    cases = _cases(1, max(horizons), dt)
    per_k: dict[int, list[_Case]] = {}
    for k in road_users:
        picked: list[_Case] = []
        for c in cases:
            if len(picked) >= ticks:
                break
            if _nearest(c, k, 1) is not None:
                picked.append(c)
        per_k[k] = picked
    rows: list[dict[str, object]] = []
    for solver in solvers:
        for n in horizons:
            for k in road_users:
                cfg = dataclasses.replace(DEFAULT_MPC, steps=n, deadline_s=None, max_users=k)
                series = []
                for c in per_k[k]:
                    users = _nearest(c, k, n)
                    assert users is not None  # picked for having k users near
                    series.append((c, users))
                r = _solve_series(cfg, solver, series)
                rows.append({"solver": r["solver"], "N": n, "road_users": k,
                             "default": solver == CoPilotConfig().solver,
                             **{key: r[key] for key in ("solves", "p50_ms", "p99_ms",
                                                         "max_ms", "success_rate",
                                                         "soft_rate", "build_s")}})
    return rows
