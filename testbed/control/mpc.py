"""Model-predictive correction of the driver's input (CasADi).

The model is the simulator's kinematic bicycle (``testbed.sim.dynamics``), referenced at
the rear axle and discretised per step with the midpoint heading:
    arc = v dt + a dt^2 / 2,  dpsi = tan(delta) / L * arc,
    x += arc cos(psi + dpsi / 2),  y += arc sin(psi + dpsi / 2),  v += a dt.
State per stage: (x, y, psi, v, delta_prev, a_prev), the last two being the previous
stage's command, so that the steering-rate and jerk bounds and the smoothness cost are
stage-wise (what the structure-exploiting solvers need). Controls per stage:
(delta, a, s_obs, s_road, s_lat): the command and three slacks.

Constraints, each on the state the step leads to (so they are functions of one stage's
variables only):
- steering-rate and jerk: |delta - delta_prev| <= rate dt, |a - a_prev| <= jerk dt (hard);
- steering lock and acceleration range: bounds on the command (hard);
- lateral acceleration v^2 tan(delta) / L within +-a_lat (soft, s_lat);
- the route's corridor lo <= n . centre <= hi (soft, s_road), and speed >= 0 (s_road);
- each nearby road user: n . centre >= rhs (soft, s_obs), a half-plane between the ego's
  box and the user's predicted box at that step. The half-planes are chosen per tick
  around the warm start (the best separating axis of the two boxes there, or of the
  ego's current box when the warm start overlaps), so the problem is convex in the
  positions: a sequential convex programme, one re-linearisation per tick. Margins grow
  with the horizon.
Slacks carry an exact (linear) plus a quadratic penalty, so when the hard problem is
feasible its solution is the soft problem's.

The NLP is built once per episode (SX, so the Hessian is exact and cheap) with every
tick-dependent number a parameter or a bound; the solver is warm-started with the
previous solution's primal and dual values shifted by one step.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from testbed.control.corridor import Corridor
from testbed.control.motion import UserForecast
from testbed.datatypes import AppliedControl, EgoState, FloatArray
from testbed.sim.dynamics import DEFAULT_VEHICLE, VehicleParams

NX, NU = 6, 5  # state and control sizes per stage


@dataclass(frozen=True, slots=True)
class SolverConfig:
    """Which CasADi solver runs the MPC, and how.

    Attributes:
        plugin: the nlpsol plugin ('ipopt', 'fatrop', 'sqpmethod'), or 'qp': one convex QP
            per tick, the model linearised around the warm start (real-time iteration).
        qpsol: the QP solver of 'sqpmethod' and 'qp' ('osqp', 'qrqp', 'hpipm', 'daqp', ...).
        max_iter: iteration cap.
        warm_start: start from the previous solution (primal and dual), shifted one step.
    """

    plugin: str = "ipopt"
    qpsol: str = ""
    max_iter: int = 60
    warm_start: bool = True

    def __post_init__(self) -> None:
        if self.plugin not in ("ipopt", "fatrop", "sqpmethod", "qp"):
            raise ValueError(f"SolverConfig.plugin: unknown {self.plugin!r}")
        if (self.plugin in ("sqpmethod", "qp")) != bool(self.qpsol):
            raise ValueError("SolverConfig.qpsol is needed by (only) sqpmethod and qp")
        if self.max_iter < 1:
            raise ValueError("SolverConfig.max_iter must be >= 1")

    @property
    def name(self) -> str:
        base = self.plugin if not self.qpsol else f"{self.plugin[:3]}-{self.qpsol}"
        return f"{base}-{'warm' if self.warm_start else 'cold'}"


IPOPT_WARM = SolverConfig("ipopt")
FATROP_WARM = SolverConfig("fatrop")
QP_OSQP = SolverConfig("qp", "osqp", max_iter=3)
QP_PIQP = SolverConfig("qp", "piqp", max_iter=3)
#: one QP per tick, no re-linearisation within the tick (plain real-time iteration)
QP_PIQP_RTI = SolverConfig("qp", "piqp", max_iter=1)
QP_QRQP = SolverConfig("qp", "qrqp", max_iter=3)


@dataclass(frozen=True, slots=True)
class MpcConfig:
    """The MPC problem.

    Attributes:
        steps, dt_s: horizon N and step (N dt >= 2 s).
        max_users: road-user slots (the nearest in gap over the horizon fill them).
        ignore_gap_m: users whose boxes stay farther apart than this get no constraint.
        w_steer, w_accel: weights of the deviation from the driver's reference
            (per rad^2, per (m/s^2)^2).
        w_steer_rate, w_jerk: smoothness weights (per (rad/s)^2, per (m/s^3)^2).
        w_slack_lin, w_slack_quad: penalty on slack (exact linear plus quadratic).
        max_jerk_mps3: jerk bound of the command.
        max_lat_accel_mps2: lateral-acceleration (friction) limit.
        margin_m, margin_growth_mps: safety distance at the first step and its growth
            per second of horizon.
        slack_tol: slack above this counts as a violated (soft) constraint.
        deadline_s: wall-clock budget of a solve (None: no deadline, deterministic).
    """

    steps: int = 30
    dt_s: float = 0.1
    max_users: int = 8
    ignore_gap_m: float = 15.0
    w_steer: float = 100.0
    w_accel: float = 1.0
    w_steer_rate: float = 1.0
    w_jerk: float = 0.01
    w_slack_lin: float = 1e3
    w_slack_quad: float = 1e4
    max_jerk_mps3: float = 25.0
    max_lat_accel_mps2: float = 6.0
    margin_m: float = 0.3
    margin_growth_mps: float = 0.15
    slack_tol: float = 1e-3
    deadline_s: float | None = 0.05

    def __post_init__(self) -> None:
        if self.steps < 1 or self.dt_s <= 0 or self.steps * self.dt_s < 2.0 - 1e-9:
            raise ValueError("MpcConfig: the horizon steps * dt_s must be at least 2 s")
        if self.max_users < 0:
            raise ValueError("MpcConfig.max_users must be >= 0")
        weights = (self.w_steer, self.w_accel, self.w_steer_rate, self.w_jerk,
                   self.w_slack_lin, self.w_slack_quad)
        if min(weights) < 0 or self.max_jerk_mps3 <= 0 or self.max_lat_accel_mps2 <= 0:
            raise ValueError("MpcConfig: weights >= 0, jerk and lateral limits > 0")
        if self.margin_m < 0 or self.margin_growth_mps < 0:
            raise ValueError("MpcConfig: margins must be >= 0")
        if self.deadline_s is not None and self.deadline_s <= 0:
            raise ValueError("MpcConfig.deadline_s must be > 0 or None")

    @property
    def horizon_s(self) -> float:
        return self.steps * self.dt_s


DEFAULT_MPC = MpcConfig()


class MpcSolution(NamedTuple):
    """What one solve produced.

    Attributes:
        ok: the solver succeeded and its first command is finite and within bounds.
        command: the first command (meaningful only when ok).
        inputs: [N, 2] planned (delta, a) per step.
        states: [N + 1, 6] planned states (rear axle x, y, psi, v, delta_prev, a_prev).
        max_slack: largest slack of the plan.
        solver_status: the solver's return status.
        iterations: solver iterations.
        solve_s: wall-clock seconds.
    """

    ok: bool
    command: AppliedControl
    inputs: FloatArray
    states: FloatArray
    max_slack: float
    solver_status: str
    iterations: int
    solve_s: float


def step_model(x: Any, u: Any, dt: float, wheelbase: float) -> Any:
    """One step of the discretised bicycle, for CasADi symbols or numpy arrays [..., 6]."""
    lib: Any = ca if isinstance(x, ca.SX | ca.MX) else np
    xr, yr, psi, v = x[0], x[1], x[2], x[3]
    delta, a = u[0], u[1]
    arc = v * dt + 0.5 * a * dt * dt
    dpsi = lib.tan(delta) / wheelbase * arc
    mid = psi + 0.5 * dpsi
    out = [xr + arc * lib.cos(mid), yr + arc * lib.sin(mid), psi + dpsi, v + a * dt, delta, a]
    return ca.vertcat(*out) if lib is ca else np.array(out)


def _ipopt_opts(cfg: MpcConfig, s: SolverConfig) -> dict[str, Any]:
    ip: dict[str, Any] = {"print_level": 0, "max_iter": s.max_iter, "tol": 1e-6,
                          "acceptable_tol": 1e-4, "acceptable_iter": 3, "sb": "yes"}
    if s.warm_start:
        ip.update({"warm_start_init_point": "yes", "warm_start_bound_push": 1e-6,
                   "warm_start_bound_frac": 1e-6, "warm_start_slack_bound_push": 1e-6,
                   "warm_start_slack_bound_frac": 1e-6, "warm_start_mult_bound_push": 1e-6,
                   "mu_init": 1e-3})
    if cfg.deadline_s is not None:
        ip["max_wall_time"] = cfg.deadline_s
    return {"ipopt": ip}


def _solver_opts(cfg: MpcConfig, s: SolverConfig) -> dict[str, Any]:
    opts: dict[str, Any] = {"print_time": False, "error_on_fail": False}
    if s.plugin == "ipopt":
        opts.update(_ipopt_opts(cfg, s))
    elif s.plugin == "fatrop":
        opts.update({"structure_detection": "auto", "expand": True, "debug": False,
                     # no "warm_start_init_point": with it every fresh MPC's first solve
                     # failed ("Fatrop option not supported"); the warm start is the x0
                     # passed with each call
                     "fatrop": {"print_level": 0, "max_iter": s.max_iter, "tol": 1e-6,
                                "mu_init": 1e-3 if s.warm_start else 1e-1}})
    else:
        opts.update({"qpsol": s.qpsol, "max_iter": s.max_iter, "print_header": False,
                     "print_iteration": False, "print_status": False,
                     "convexify_strategy": "regularize", "tol_pr": 1e-6, "tol_du": 1e-4,
                     "qpsol_options": {"error_on_fail": False, "print_time": False}})
        if s.qpsol == "osqp":
            opts["qpsol_options"]["osqp"] = {"verbose": False, "eps_abs": 1e-6,
                                             "eps_rel": 1e-6, "max_iter": 4000}
        elif s.qpsol == "qrqp":
            opts["qpsol_options"]["print_iter"] = False
            opts["qpsol_options"]["print_header"] = False
    return opts


def _qp_opts(s: SolverConfig) -> dict[str, Any]:
    opts: dict[str, Any] = {"error_on_fail": False, "print_time": False}
    if s.qpsol == "osqp":
        opts["osqp"] = {"verbose": False, "eps_abs": 1e-5, "eps_rel": 1e-5, "max_iter": 4000,
                        "polish": True}
        opts["warm_start_primal"] = s.warm_start
        opts["warm_start_dual"] = s.warm_start
    elif s.qpsol == "qrqp":
        opts.update({"print_iter": False, "print_header": False, "max_iter": 200})
    elif s.qpsol == "hpipm":
        opts["hpipm"] = {"iter_max": 100, "warm_start": 1 if s.warm_start else 0}
    return opts


@dataclass
class Mpc:
    """The CasADi MPC of one episode: built once, solved per tick (``solve``).

    Attributes:
        config: the problem.
        vehicle: the ego's dynamics and bounds.
        solver: which solver, and warm-started or not.
    """

    config: MpcConfig = DEFAULT_MPC
    vehicle: VehicleParams = DEFAULT_VEHICLE
    solver: SolverConfig = IPOPT_WARM
    _fn: Any = field(init=False, repr=False)
    _warm: dict[str, FloatArray] | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self._build()

    # -- construction --------------------------------------------------------------------
    def _build(self) -> None:
        cfg, vp = self.config, self.vehicle
        n, m, dt, wb = cfg.steps, cfg.max_users, cfg.dt_s, vp.wheelbase_m
        d = vp.rear_axle_to_centre_m
        self._np_stage = 2 + 3 * m + 4 + NX + 2  # + the linearisation point (x, delta, a)
        lin = self.solver.plugin == "qp"
        p = ca.SX.sym("p", n * self._np_stage + 1)
        a_lat = p[-1]
        xsym, usym = ca.SX.sym("x", NX), ca.SX.sym("u", 2)
        f_step = ca.Function("f", [xsym, usym], [step_model(xsym, usym, dt, wb)])
        f_jac = ca.Function("fj", [xsym, usym], [ca.jacobian(f_step(xsym, usym), xsym),
                                                 ca.jacobian(f_step(xsym, usym), usym)])
        xs = [ca.SX.sym(f"x{k}", NX) for k in range(n + 1)]
        us = [ca.SX.sym(f"u{k}", NU) for k in range(n)]
        w: list[Any] = []
        g: list[Any] = []
        lbg: list[float] = []
        ubg: list[float] = []
        cost: Any = 0
        for k in range(n):
            x, u = xs[k], us[k]
            pk = p[k * self._np_stage:(k + 1) * self._np_stage]
            w += [x, u]
            base = 2 + 3 * m + 4
            xb, ub = pk[base:base + NX], pk[base + NX:base + NX + 2]
            if lin:
                xnb = f_step(xb, ub)
                jx, ju = f_jac(xb, ub)
                xn = xnb + ca.mtimes(jx, x - xb) + ca.mtimes(ju, u[0:2] - ub)
                cb, sb = ca.cos(xnb[2]), ca.sin(xnb[2])
                cx = xn[0] + d * (cb - sb * (xn[2] - xnb[2]))
                cy = xn[1] + d * (sb + cb * (xn[2] - xnb[2]))
                tb = ca.tan(ub[0])
                ay = (xb[3] ** 2 * tb + 2 * xb[3] * tb * (x[3] - xb[3])
                      + xb[3] ** 2 * (1 + tb * tb) * (u[0] - ub[0])) / wb
            else:
                xn = step_model(x, u, dt, wb)
                cx = xn[0] + d * ca.cos(xn[2])
                cy = xn[1] + d * ca.sin(xn[2])
                ay = x[3] * x[3] * ca.tan(u[0]) / wb
            g.append(xs[k + 1] - xn)
            lbg += [0.0] * NX
            ubg += [0.0] * NX
            s_obs, s_road, s_lat = u[2], u[3], u[4]
            g += [u[0] - x[4], u[1] - x[5]]
            lbg += [-vp.max_road_wheel_rate_radps * dt, -cfg.max_jerk_mps3 * dt]
            ubg += [vp.max_road_wheel_rate_radps * dt, cfg.max_jerk_mps3 * dt]
            for j in range(m):
                nx_, ny_, rhs = pk[2 + 3 * j], pk[3 + 3 * j], pk[4 + 3 * j]
                g.append(nx_ * cx + ny_ * cy + s_obs - rhs)
                lbg.append(0.0)
                ubg.append(math.inf)
            cnx, cny, lo, hi = pk[2 + 3 * m], pk[3 + 3 * m], pk[4 + 3 * m], pk[5 + 3 * m]
            lat = cnx * cx + cny * cy
            g += [lat + s_road - lo, hi - lat + s_road, xn[3] + s_road]
            lbg += [0.0, 0.0, 0.0]
            ubg += [math.inf] * 3
            g += [a_lat - ay + s_lat, a_lat + ay + s_lat]
            lbg += [0.0, 0.0]
            ubg += [math.inf, math.inf]
            cost += (cfg.w_steer * (u[0] - pk[0]) ** 2 + cfg.w_accel * (u[1] - pk[1]) ** 2
                     + cfg.w_steer_rate * ((u[0] - x[4]) / dt) ** 2
                     + cfg.w_jerk * ((u[1] - x[5]) / dt) ** 2)
            slack = u[2:5]
            cost += cfg.w_slack_lin * ca.sum1(slack) + cfg.w_slack_quad * ca.sumsqr(slack)
        w.append(xs[n])
        self._ng_stage = len(lbg) // n
        nlp = {"x": ca.vertcat(*w), "p": p, "f": cost, "g": ca.vertcat(*g)}
        opts = _solver_opts(cfg, self.solver)
        if self.solver.plugin == "fatrop":
            opts["equality"] = [lo == up for lo, up in zip(lbg, ubg, strict=True)]
        if lin:
            self._fn = ca.qpsol("mpc", self.solver.qpsol, nlp, _qp_opts(self.solver))
        else:
            self._fn = ca.nlpsol("mpc", self.solver.plugin, nlp, opts)
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)
        self._nw = n * (NX + NU) + NX

    def reset(self) -> None:
        """Forget the warm start (a new episode)."""
        self._warm = None

    # -- per tick ------------------------------------------------------------------------
    def ego_state(self, ego: EgoState, prev: AppliedControl) -> FloatArray:
        """The MPC state [6] of the ego (rear axle), with the previous command clipped
        into the bounds."""
        vp = self.vehicle
        d = vp.rear_axle_to_centre_m
        lock = vp.max_road_wheel_angle_rad
        a_hi = vp.max_accel_at(ego.speed_mps)
        return np.array([ego.x_m - d * math.cos(ego.heading_rad),
                         ego.y_m - d * math.sin(ego.heading_rad), ego.heading_rad,
                         ego.speed_mps, min(max(ego.road_wheel_angle_rad, -lock), lock),
                         min(max(prev.accel_mps2, -vp.max_brake_decel_mps2), a_hi)])

    def rollout(self, x0: FloatArray, inputs: FloatArray) -> FloatArray:
        """[N + 1, 6] states under ``inputs`` [N, 2] (numpy, for guesses)."""
        xs = np.empty((len(inputs) + 1, NX))
        xs[0] = x0
        for k, u in enumerate(inputs):
            xs[k + 1] = step_model(xs[k], u, self.config.dt_s, self.vehicle.wheelbase_m)
        return xs

    def solve(self, ego: EgoState, prev: AppliedControl, reference: FloatArray,
              users: UserForecast, corridor: Corridor | None = None) -> MpcSolution:
        """One MPC solve.

        Args:
            ego: the ego now.
            prev: the command applied last tick (for the steering-rate and jerk bounds).
            reference: [N, 2] the driver's (delta, a) per step to stay close to.
            users: road users forecast at t = dt, 2 dt, ..., N dt.
            corridor: the route's corridor (None: no road constraint).
        """
        cfg = self.config
        n = cfg.steps
        t0 = time.perf_counter()
        x0 = self.ego_state(ego, prev)
        ref = np.asarray(reference, dtype=np.float64).reshape(n, 2)
        ref = np.where(np.isfinite(ref), ref, 0.0)
        lbx, ubx = self._bounds(x0)
        warm = self.solver.warm_start and self._warm is not None
        out, ok, status, iters = self._attempt(x0, ref, self._guess(x0, ref), lbx, ubx, users,
                                               corridor, ego)
        if not ok and warm:
            # Linearised around last tick's shifted plan, the QP can come out infeasible
            # (PIQP: "primal infeasible") where the same problem around the driver's
            # input holds: one retry from the cold guess before the failure is counted.
            self._warm = None
            out, ok, status, more = self._attempt(x0, ref, self._guess(x0, ref), lbx, ubx,
                                                  users, corridor, ego)
            iters += more
            status = f"{status} (cold retry)"
        solve_s = time.perf_counter() - t0
        if out is None:
            return self._failed(status, iters, solve_s)
        wv = np.asarray(out["x"]).ravel()
        blocks = wv[: n * (NX + NU)].reshape(n, NX + NU)
        inputs, slack = blocks[:, NX:NX + 2], blocks[:, NX + 2:]
        plan_x = np.vstack([blocks[:, :NX], wv[-NX:]])
        finite = bool(np.all(np.isfinite(wv)))
        max_slack = float(np.max(slack)) if finite else math.inf
        cmd = inputs[0] if finite else np.zeros(2)
        ok = ok and finite and self._within_bounds(cmd, x0)
        if cfg.deadline_s is not None and solve_s > cfg.deadline_s:
            ok, status = False, f"deadline ({status})"
        if ok:
            self._warm = {"x": wv, "lam_x": np.asarray(out["lam_x"]).ravel(),
                          "lam_g": np.asarray(out["lam_g"]).ravel()}
        else:
            self._warm = None
        command = AppliedControl(float(cmd[0]), float(cmd[1])) if finite else AppliedControl(
            0.0, 0.0)
        return MpcSolution(ok, command, inputs, plan_x, max_slack, status, iters, solve_s)

    def _attempt(self, x0: FloatArray, ref: FloatArray, guess: dict[str, FloatArray],
                 lbx: FloatArray, ubx: FloatArray, users: UserForecast,
                 corridor: Corridor | None, ego: EgoState) -> tuple[Any, bool, str, int]:
        """One solve from ``guess``: (solver output or None, success, status, iterations)."""
        n, cfg = self.config.steps, self.config
        lin = self.solver.plugin == "qp"
        rounds = self.solver.max_iter if lin else 1
        out, ok, status, iters = None, False, "", 0
        for _ in range(rounds):
            blocks = guess["x"][: n * (NX + NU)].reshape(n, NX + NU)
            states = np.vstack([blocks[:, :NX], guess["x"][-NX:]])
            p = self._parameters(states, blocks[:, NX:NX + 2], ref, users, corridor, ego)
            args: dict[str, Any] = {"x0": guess["x"], "p": p, "lbx": lbx, "ubx": ubx,
                                    "lbg": self._lbg, "ubg": self._ubg}
            if self.solver.warm_start and "lam_g" in guess:
                args.update(lam_x0=guess["lam_x"], lam_g0=guess["lam_g"])
            try:
                out = self._fn(**args)
                stats = self._fn.stats()
                ok = bool(stats.get("success", False))
                status = str(stats.get("return_status", ""))
                iters += max(int(stats.get("iter_count", 1) or 1), 1) if not lin else 1
            except RuntimeError as exc:  # CasADi raises on evaluation errors
                out, ok, status = None, False, f"error: {exc}"[:80]
            if out is None or not ok or not lin:
                break
            # Real-time iteration: re-linearise around the new plan until it settles.
            new_x = np.asarray(out["x"]).ravel()
            new_in = new_x[: n * (NX + NU)].reshape(n, NX + NU)
            step = float(np.max(np.abs(new_in[:, NX:NX + 2] - blocks[:, NX:NX + 2])))
            settled = step < 1e-3 and float(np.max(new_in[:, NX + 2:])) <= cfg.slack_tol
            guess = {"x": new_x, "lam_x": np.asarray(out["lam_x"]).ravel(),
                     "lam_g": np.asarray(out["lam_g"]).ravel()}
            if settled:
                break
        return out, ok, status, iters

    def _failed(self, status: str, iters: int, solve_s: float) -> MpcSolution:
        self._warm = None
        n = self.config.steps
        return MpcSolution(False, AppliedControl(0.0, 0.0), np.zeros((n, 2)),
                           np.zeros((n + 1, NX)), math.inf, status, iters, solve_s)

    def _within_bounds(self, cmd: FloatArray, x0: FloatArray) -> bool:
        vp, cfg, tol = self.vehicle, self.config, 1e-5
        delta, a = float(cmd[0]), float(cmd[1])
        return (abs(delta) <= vp.max_road_wheel_angle_rad + tol
                and -vp.max_brake_decel_mps2 - tol <= a <= vp.max_accel_at(x0[3]) + tol
                and abs(delta - x0[4]) <= vp.max_road_wheel_rate_radps * cfg.dt_s + tol
                and abs(a - x0[5]) <= cfg.max_jerk_mps3 * cfg.dt_s + tol)

    def _guess(self, x0: FloatArray, ref: FloatArray) -> dict[str, FloatArray]:
        n, stage = self.config.steps, NX + NU
        if self.solver.warm_start and self._warm is not None:
            shifted = {k: v.copy() for k, v in self._warm.items()}
            for key, width in (("x", stage), ("lam_x", stage)):
                v = shifted[key]
                blocks = v[: n * width].reshape(n, width)
                last = v[n * width:].copy()
                new_last_block = np.concatenate([last, blocks[-1, NX:]])
                blocks[:-1] = blocks[1:].copy()
                blocks[-1] = new_last_block
                v[: n * width] = blocks.ravel()
            lg = shifted["lam_g"].reshape(n, self._ng_stage)
            lg[:-1] = lg[1:].copy()
            shifted["lam_g"] = lg.ravel()
            shifted["x"][:NX] = x0
            return shifted
        inputs = self._clip_plan(x0, ref)
        xs = self.rollout(x0, inputs)
        blocks = np.hstack([xs[:-1], inputs, np.zeros((n, NU - 2))])
        return {"x": np.concatenate([blocks.ravel(), xs[-1]])}

    def _clip_plan(self, x0: FloatArray, ref: FloatArray) -> FloatArray:
        # The reference made feasible for the rate and jerk bounds, step by step.
        vp, cfg = self.vehicle, self.config
        out = np.empty_like(ref)
        d_prev, a_prev = x0[4], x0[5]
        r_max, j_max = vp.max_road_wheel_rate_radps * cfg.dt_s, cfg.max_jerk_mps3 * cfg.dt_s
        a_hi, lock = vp.max_accel_at(x0[3]), vp.max_road_wheel_angle_rad
        for k in range(len(ref)):
            d = min(max(ref[k, 0], d_prev - r_max, -lock), d_prev + r_max, lock)
            a = min(max(ref[k, 1], a_prev - j_max, -vp.max_brake_decel_mps2), a_prev + j_max,
                    a_hi)
            out[k] = d_prev, a_prev = d, a
        return out

    def _bounds(self, x0: FloatArray) -> tuple[FloatArray, FloatArray]:
        vp, n = self.vehicle, self.config.steps
        lo = np.full(self._nw, -np.inf)
        hi = np.full(self._nw, np.inf)
        stage = NX + NU
        u_lo = np.array([-vp.max_road_wheel_angle_rad, -vp.max_brake_decel_mps2, 0, 0, 0])
        u_hi = np.array([vp.max_road_wheel_angle_rad, vp.max_accel_at(x0[3]), np.inf, np.inf,
                         np.inf])
        lo_b = lo[: n * stage].reshape(n, stage)
        hi_b = hi[: n * stage].reshape(n, stage)
        lo_b[:, NX:] = u_lo
        hi_b[:, NX:] = u_hi
        lo[:NX] = hi[:NX] = x0
        return lo, hi

    def _parameters(self, states: FloatArray, inputs: FloatArray, ref: FloatArray,
                    users: UserForecast,
                    corridor: Corridor | None, ego: EgoState) -> FloatArray:
        cfg, vp = self.config, self.vehicle
        n, m = cfg.steps, cfg.max_users
        d = vp.rear_axle_to_centre_m
        nxt = states[1:]  # [N, 6] the guess's state after each step
        centres = nxt[:, :2] + d * np.stack([np.cos(nxt[:, 2]), np.sin(nxt[:, 2])], axis=-1)
        p = np.zeros((n, self._np_stage))
        p[:, 0:2] = ref
        base = 2 + 3 * m + 4
        p[:, base:base + NX] = states[:-1]
        p[:, base + NX:base + NX + 2] = inputs
        planes = np.zeros((n, m, 3))
        planes[:, :, 2] = -1.0  # inactive slot: 0 >= -1
        if m > 0 and len(users) > 0:
            times = (np.arange(n) + 1) * cfg.dt_s
            margin = np.asarray(cfg.margin_m + cfg.margin_growth_mps * times, np.float64)
            x0 = states[0]
            c0 = x0[:2] + d * np.array([math.cos(x0[2]), math.sin(x0[2])])
            normal, rhs, gap = half_planes(
                centres, nxt[:, 2], np.broadcast_to(c0, centres.shape),
                np.full(n, x0[2]), ego.length_m, ego.width_m, users, margin)
            worst = gap.min(axis=1)  # [M]
            order = [j for j in np.argsort(worst).tolist() if worst[j] < cfg.ignore_gap_m][:m]
            for slot, j in enumerate(order):
                planes[:, slot, :2] = normal[j]
                planes[:, slot, 2] = rhs[j]
        p[:, 2:2 + 3 * m] = planes.reshape(n, 3 * m)
        if corridor is not None:
            cn, lo, hi = corridor.constraints(centres, 0.5 * ego.width_m)
            p[:, 2 + 3 * m:4 + 3 * m] = cn
            p[:, 4 + 3 * m], p[:, 5 + 3 * m] = lo, hi
        else:
            p[:, 4 + 3 * m], p[:, 5 + 3 * m] = -1.0, 1.0  # 0 in [-1, 1]: always met
        return np.concatenate([p.ravel(), [cfg.max_lat_accel_mps2]])


def _support_cs(nx: FloatArray, ny: FloatArray, c: FloatArray, s: FloatArray, length: Any,
                width: Any) -> FloatArray:
    """Half the extent of a box (heading cosine ``c``, sine ``s``) along direction n."""
    return 0.5 * length * np.abs(nx * c + ny * s) + 0.5 * width * np.abs(-nx * s + ny * c)


def half_planes(centres: FloatArray, headings: FloatArray, now_centres: FloatArray,
                now_headings: FloatArray, length: float, width: float, users: UserForecast,
                margin: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Separating half-planes between the ego's box and each user's box per step.

    For each step and user the candidates are the four box axes and the centre line; the
    one with the largest separation gap at the guess (``centres``, ``headings`` [N]) is
    taken; where the guess overlaps, the best axis of the ego's current box
    (``now_centres``, ``now_headings``) against the user's predicted box is taken instead,
    which keeps the ego on the side it is on now (braking rather than cutting across).

    Returns:
        normal [M, N, 2] (pointing from the user to the ego), rhs [M, N] with the
        constraint normal . ego_centre >= rhs, gap [M, N] at the guess.
    """
    o = users.xy_m  # [M, N, 2]
    th = users.heading_rad  # [M, N]
    lo, wo = users.length_m[:, None], users.width_m[:, None]
    ct, st = np.cos(th), np.sin(th)  # the users' boxes, shared by every candidate
    ce, se = np.cos(headings)[None, None], np.sin(headings)[None, None]  # the guess's box
    user_axes = (np.stack([ct, st], -1), np.stack([-st, ct], -1))

    def best(cx: FloatArray, hx: FloatArray) -> tuple[FloatArray, FloatArray]:
        rel = cx[None] - o  # [M, N, 2]
        dist = np.hypot(rel[..., 0], rel[..., 1])
        safe = np.maximum(dist, 1e-9)
        ch, sh = np.cos(hx), np.sin(hx)
        axes = np.stack([
            np.broadcast_to(np.stack([ch, sh], -1), rel.shape),
            np.broadcast_to(np.stack([-sh, ch], -1), rel.shape),
            *user_axes, rel / safe[..., None]], axis=0)  # [5, M, N, 2]
        proj = (axes * rel[None]).sum(-1)  # [5, M, N]
        sign = np.where(proj >= 0, 1.0, -1.0)
        ax, ay = axes[..., 0] * sign, axes[..., 1] * sign
        gap = np.abs(proj) - _support_cs(ax, ay, ce, se, length, width) - _support_cs(
            ax, ay, ct[None], st[None], lo[None], wo[None])
        k = np.argmax(gap, axis=0)  # [M, N]
        sel = np.take_along_axis(np.stack([ax, ay], -1), k[None, ..., None], 0)[0]
        return sel, np.take_along_axis(gap, k[None], 0)[0]

    n_guess, gap_guess = best(centres, headings)
    clear = gap_guess >= 0
    if clear.all():  # the usual case: the current box's axes are not needed
        normal = n_guess
    else:
        n_now, _ = best(now_centres, now_headings)
        normal = np.where(clear[..., None], n_guess, n_now)
    nx, ny = normal[..., 0], normal[..., 1]
    rhs = (nx * o[..., 0] + ny * o[..., 1] + _support_cs(nx, ny, ce[0], se[0], length, width)
           + _support_cs(nx, ny, ct, st, lo, wo) + margin[None])
    return normal, rhs, gap_guess
