"""The co-pilot of parallel autonomy: predictor, risk monitor, gate and MPC behind the
loop's one verb, ``correct``.

Per tick: predict where the driver is taking the car (the sensor frame handed over with
``observe``), assess the risk of that and of the held input, let the gate decide, and on
INTERVENE solve the MPC for the smallest correction; on any solver failure fall back
(shifted last plan, then brake in lane). Every decision and every correction is kept
(``decisions``, ``interventions``) for the episode log, with counts in ``summary()``.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass, field

import numpy as np

from testbed.control.base import TOPIC_DECISION, TOPIC_INTERVENTION, CoPilot
from testbed.control.corridor import Corridor
from testbed.control.fallback import (
    DEFAULT_FALLBACK,
    FallbackConfig,
    brake_in_lane,
    clamp,
    shifted_plan,
    to_limits,
)
from testbed.control.gate import DEFAULT_GATE, Gate, GateConfig
from testbed.control.motion import ConstantTurnRate, UserMotion
from testbed.control.mpc import DEFAULT_MPC, QP_PIQP_RTI, Mpc, MpcConfig, SolverConfig
from testbed.control.risk import DEFAULT_RISK, RiskConfig, RiskMonitor
from testbed.control.track import PredictionTrack
from testbed.datatypes import (
    AppliedControl,
    Decision,
    DriverInput,
    FloatArray,
    GateAction,
    Intervention,
    MpcStatus,
    Prediction,
    SensorFrame,
    WorldState,
)
from testbed.predict.base import Predictor
from testbed.predict.odometry import OdometryPredictor
from testbed.sim.dynamics import DEFAULT_VEHICLE, VehicleParams


class Reference(enum.StrEnum):
    """What the MPC stays close to."""

    HOLD = "hold"  # the driver's current input, held over the horizon
    PREDICTED = "predicted"  # the inputs implied by the predicted trajectory


@dataclass(frozen=True, slots=True)
class CoPilotConfig:
    """Everything the co-pilot is configured by (variants with ``dataclasses.replace``)."""

    risk: RiskConfig = DEFAULT_RISK
    gate: GateConfig = DEFAULT_GATE
    mpc: MpcConfig = DEFAULT_MPC
    #: one PIQP QP per tick (real-time iteration): at N=30 with 8 road users p50 5.4 ms,
    #: p99 7.8 ms here, against 9.9 / 14.2 ms for up to three re-linearisations
    #: (``testbed bench``'s MPC grid), with the same success rate
    solver: SolverConfig = QP_PIQP_RTI
    fallback: FallbackConfig = DEFAULT_FALLBACK
    reference: Reference = Reference.HOLD
    tick_s: float = 0.1

    def __post_init__(self) -> None:
        if self.tick_s <= 0:
            raise ValueError("CoPilotConfig.tick_s must be > 0")


DEFAULT_COPILOT = CoPilotConfig()


def magnitude(a: AppliedControl, b: AppliedControl) -> float:
    """|delta_a - delta_b| + |accel_a - accel_b| / 10 (see ``Intervention.magnitude``)."""
    return (abs(a.road_wheel_angle_rad - b.road_wheel_angle_rad)
            + abs(a.accel_mps2 - b.accel_mps2) / 10.0)


@dataclass
class ParallelAutonomy(CoPilot):
    """The assisted-mode co-pilot of one episode.

    Attributes:
        config: settings.
        vehicle: the ego's dynamics and bounds.
        corridor: the route's corridor (``Corridor.from_route(setup.route)``), or None.
        predictor: the ego's trajectory predictor (odometry stand-in by default).
        motion: the other road users' motion model (constant turn rate and velocity by
            default; ``testbed.control.motion``).
        predictor_label: which predictor this is, for the episode summary.
        shadow: monitor only: predict, assess and decide every tick (``decisions``), but
            apply the driver's control unchanged and solve no MPC. The episode is then
            the driver-only episode of the same seed, with the gate's decisions along it
            (``testbed tune-gate`` replays other gate settings over them).
    """

    config: CoPilotConfig = DEFAULT_COPILOT
    vehicle: VehicleParams = DEFAULT_VEHICLE
    corridor: Corridor | None = None
    predictor: Predictor = field(default_factory=OdometryPredictor)
    motion: UserMotion = field(default_factory=ConstantTurnRate)
    predictor_label: str = "odometry-ctrv"
    shadow: bool = False
    decisions: list[Decision] = field(default_factory=list, init=False)
    interventions: list[Intervention] = field(default_factory=list, init=False)
    _frame: SensorFrame | None = field(default=None, init=False)
    _prev: AppliedControl | None = field(default=None, init=False)
    _plan: FloatArray | None = field(default=None, init=False)
    _plan_age: int = field(default=0, init=False)
    _driver: AppliedControl | None = field(default=None, init=False)
    track: PredictionTrack = field(default_factory=PredictionTrack, init=False)

    def __post_init__(self) -> None:
        self.monitor = RiskMonitor(self.config.risk, self.motion, self.vehicle)
        self.gate = Gate(self.config.gate)
        self.mpc = Mpc(self.config.mpc, self.vehicle, self.config.solver)

    def reset(self) -> None:
        """A new episode (the MPC stays built)."""
        self.gate.reset()
        self.mpc.reset()
        self.motion.reset()
        self.decisions.clear()
        self.interventions.clear()
        self._frame, self._prev, self._plan, self._plan_age = None, None, None, 0
        self._driver = None
        self.track.reset()

    def observe(self, frame: SensorFrame) -> None:
        """This tick's sensor frame, for the predictor (call before ``correct``)."""
        self._frame = frame

    def correct(self, world: WorldState, driver: DriverInput, control: AppliedControl
                ) -> AppliedControl:
        clock = time.perf_counter
        t0 = clock()
        try:
            prediction: Prediction | None = self.predictor.predict(world, self._frame)
        except ValueError:  # non-finite sensor values the predictor refuses
            prediction = None
        t1 = clock()
        self._frame = None
        self._driver = control
        ego = world.ego
        self.track.add(world.time_s, ego.x_m, ego.y_m, ego.heading_rad, prediction)
        risk = self.monitor.assess(world, prediction, control)
        t2 = clock()
        decision = self.gate.decide(risk)
        self.decisions.append(decision)
        t3 = clock()
        if self.shadow:
            cmd = control
        elif decision.action is GateAction.INTERVENE:
            cmd = self._intervene(world, control, prediction)
        else:
            self.mpc.reset()
            self._plan = None
            cmd = to_limits(control, world.ego.speed_mps, self.vehicle)
        self._prev = cmd
        # wall-clock seconds of this tick's stages (benchmarks only; never in a summary)
        self.last_stage_s = {"predictor": t1 - t0, "risk": t2 - t1, "gate": t3 - t2,
                             "mpc": clock() - t3}
        return cmd

    def _intervene(self, world: WorldState, control: AppliedControl,
                   prediction: Prediction | None) -> AppliedControl:
        cfg, vp = self.config, self.vehicle
        mc = cfg.mpc
        ego = world.ego
        prev = self._prev if self._prev is not None else control
        times = np.asarray((np.arange(mc.steps) + 1) * mc.dt_s, dtype=np.float64)
        users = self.monitor.forecast(world, times)
        ref = self._reference(world, control, prediction)
        sol = self.mpc.solve(ego, prev, ref, users, self.corridor)
        if sol.ok:
            status = MpcStatus.SOLVED if sol.max_slack <= mc.slack_tol else MpcStatus.SOFT
            cmd = clamp(sol.command.road_wheel_angle_rad, sol.command.accel_mps2, ego, prev,
                        vp, mc.dt_s, mc.max_jerk_mps3)
            self._plan, self._plan_age = sol.inputs.copy(), 0
        else:
            self._plan_age += 1
            shifted = shifted_plan(self._plan, self._plan_age, ego, prev, vp, mc.dt_s,
                                   mc.max_jerk_mps3, cfg.fallback)
            if shifted is not None:
                status, cmd = MpcStatus.SHIFTED, shifted
            else:
                status = MpcStatus.FALLBACK
                cmd = brake_in_lane(ego, prev, self.corridor, vp, mc.dt_s, mc.max_jerk_mps3,
                                    cfg.fallback)
        self.interventions.append(Intervention(
            world.time_s, status, control, cmd, magnitude(cmd, control), sol.solver_status,
            sol.iterations, sol.max_slack if math.isfinite(sol.max_slack) else -1.0,
            sol.solve_s))
        return cmd

    def _reference(self, world: WorldState, control: AppliedControl,
                   prediction: Prediction | None) -> FloatArray:
        n = self.config.mpc.steps
        hold = np.tile([control.road_wheel_angle_rad, control.accel_mps2], (n, 1))
        if self.config.reference is Reference.HOLD or prediction is None:
            return hold
        implied = inputs_from_path(prediction, world.ego.speed_mps, self.config.mpc.dt_s, n,
                                   self.vehicle)
        return implied if implied is not None else hold

    def summary(self) -> dict[str, object]:
        """Deterministic counts of the episode (no wall-clock figures: see ``timing``).

        interventions (onsets of INTERVENE), intervention_s, intervention_magnitude (the
        integral of the per-tick magnitude over time), warnings (onsets of WARN), predictor
        (``predictor_label``),
        first_intervention_s, first_warning_s (tick times, None when none), mpc
        {solves, iterations, failures, fallbacks, shifted, soft}. The loop adds
        prediction_errors, scored from :meth:`prediction_track`.
        """
        actions = [d.action for d in self.decisions]
        onsets = {a: sum(1 for i, x in enumerate(actions)
                         if x is a and (i == 0 or actions[i - 1] is not a)) for a in GateAction}
        first = {a: next((d.time_s for d in self.decisions if d.action is a), None)
                 for a in GateAction}
        by = {s: sum(1 for iv in self.interventions if iv.status is s) for s in MpcStatus}
        dt = self.config.tick_s
        return {
            "predictor": self.predictor_label,
            "interventions": onsets[GateAction.INTERVENE],
            "intervention_s": round(len(self.interventions) * dt, 6),
            "intervention_magnitude": round(
                float(sum(iv.magnitude for iv in self.interventions) * dt), 9),
            "warnings": onsets[GateAction.WARN],
            "first_intervention_s": first[GateAction.INTERVENE],
            "first_warning_s": first[GateAction.WARN],
            "mpc": {"solves": len(self.interventions),  # one solve per corrected tick
                    "iterations": sum(iv.iterations for iv in self.interventions),
                    "failures": by[MpcStatus.SHIFTED] + by[MpcStatus.FALLBACK],
                    "fallbacks": by[MpcStatus.FALLBACK], "shifted": by[MpcStatus.SHIFTED],
                    "soft": by[MpcStatus.SOFT]},
        }

    def last_decision(self) -> Decision | None:
        """The gate's decision of the last ``correct`` (None before the first)."""
        return self.decisions[-1] if self.decisions else None

    def prediction_track(self) -> PredictionTrack:
        """Every tick's pose and prediction (scored by ``testbed.metrics.prediction``)."""
        return self.track

    def timing(self) -> dict[str, object]:
        """Wall-clock figures of the episode's MPC solves (differ run to run): solves,
        p50_ms, p99_ms, max_ms, mean_ms (None without solves)."""
        ms = np.array([iv.solve_s * 1e3 for iv in self.interventions])
        if len(ms) == 0:
            return {"mpc": {"solves": 0, "p50_ms": None, "p99_ms": None, "max_ms": None,
                            "mean_ms": None, "solve_ms": []}}
        return {"mpc": {"solves": len(ms), "solve_ms": [round(float(v), 3) for v in ms],
                        "p50_ms": round(float(np.percentile(ms, 50)), 3),
                        "p99_ms": round(float(np.percentile(ms, 99)), 3),
                        "max_ms": round(float(ms.max()), 3),
                        "mean_ms": round(float(ms.mean()), 3)}}

    def log_records(self) -> list[tuple[str, dict[str, object]]]:
        """This tick's log messages: the decision (every tick) and, when the co-pilot
        corrected the driver, the intervention (driver vs applied control, magnitude).
        No wall-clock values (the log is byte-identical for the same seed)."""
        if not self.decisions:
            return []
        d = self.decisions[-1]
        rec: dict[str, object] = {k: _json_number(v) for k, v in d.as_record().items()}
        drv = self._driver
        rec["inputs"] = {"driver_road_wheel_angle_rad": drv.road_wheel_angle_rad,
                         "driver_accel_mps2": drv.accel_mps2} if drv is not None else None
        out: list[tuple[str, dict[str, object]]] = [(TOPIC_DECISION, rec)]
        if self.interventions and self.interventions[-1].time_s == d.time_s:
            iv = self.interventions[-1]
            out.append((TOPIC_INTERVENTION, {
                "time_s": iv.time_s, "status": str(iv.status),
                "driver": {"road_wheel_angle_rad": iv.driver.road_wheel_angle_rad,
                           "accel_mps2": iv.driver.accel_mps2},
                "applied": {"road_wheel_angle_rad": iv.command.road_wheel_angle_rad,
                            "accel_mps2": iv.command.accel_mps2},
                "magnitude": iv.magnitude, "solver_status": iv.solver_status,
                "iterations": iv.iterations, "max_slack": _json_number(iv.max_slack)}))
        return out


def _json_number(v: object) -> object:
    """inf/NaN as None (JSON and Foxglove refuse them)."""
    return None if isinstance(v, float) and not math.isfinite(v) else v


def inputs_from_path(prediction: Prediction, speed_mps: float, dt_s: float, steps: int,
                     vp: VehicleParams) -> FloatArray | None:
    """[steps, 2] (delta, a) that the predicted mean path implies, or None when it is not
    finite. Curvature from the heading change per arc length, acceleration from the
    speed change per step; both resampled at the MPC's steps."""
    xy = np.vstack([[0.0, 0.0], prediction.best_xy])
    t = np.concatenate([[0.0], prediction.horizons_s])
    if not np.all(np.isfinite(xy)):
        return None
    d = np.diff(xy, axis=0)
    ds = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-6)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    speed = ds / np.diff(t)
    tm = 0.5 * (t[1:] + t[:-1])
    kappa = np.gradient(heading) / ds
    accel = np.gradient(speed, tm)
    ts = (np.arange(steps) + 0.5) * dt_s
    delta = np.arctan(vp.wheelbase_m * np.interp(ts, tm, kappa))
    a = np.interp(ts, tm, accel)
    out = np.stack([delta, a], axis=-1)
    moving = speed_mps > 0.5
    return out if np.all(np.isfinite(out)) and moving else None
