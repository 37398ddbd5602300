"""Known-answer tests of the co-pilot: risk monitor, gate, MPC and fallbacks."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from control_cases import left_turn_conflict, safe_cruise, users

from testbed.control.copilot import DEFAULT_COPILOT, ParallelAutonomy
from testbed.control.corridor import Corridor
from testbed.control.fallback import within_bounds
from testbed.control.gate import Gate, GateConfig
from testbed.control.mpc import DEFAULT_MPC, QP_PIQP_RTI, Mpc, SolverConfig, half_planes
from testbed.control.risk import RiskMonitor
from testbed.datatypes import (
    AppliedControl,
    CanFrame,
    GateAction,
    GnssFrame,
    ImuFrame,
    MpcStatus,
    Prediction,
    Risk,
    SensorFrame,
    WorldState,
)
from testbed.predict.odometry import OdometryPredictor
from testbed.sim.dynamics import powertrain
from testbed.sim.geometry import boxes_overlap

NO_DEADLINE = dataclasses.replace(DEFAULT_MPC, deadline_s=None)
TIMES = (np.arange(DEFAULT_MPC.steps) + 1) * DEFAULT_MPC.dt_s


def _copilot(**kw: object) -> ParallelAutonomy:
    cfg = dataclasses.replace(DEFAULT_COPILOT, mpc=NO_DEADLINE)
    return ParallelAutonomy(config=dataclasses.replace(cfg, **kw))  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def copilot() -> ParallelAutonomy:
    return _copilot()


def test_safe_driver_passes_unchanged(copilot: ParallelAutonomy) -> None:
    copilot.reset()
    world, driver = safe_cruise()
    control = powertrain(driver, world.ego.speed_mps)
    for _ in range(5):
        assert copilot.correct(world, driver, control) == control
    assert all(d.action is GateAction.PASS for d in copilot.decisions)
    assert copilot.decisions[-1].risk.p_collision == 0.0
    assert copilot.interventions == []
    s = copilot.summary()
    assert s["interventions"] == 0
    assert s["intervention_magnitude"] == 0.0


def test_risk_of_left_turn_across_oncoming_car_is_certain() -> None:
    world, driver = left_turn_conflict()
    control = powertrain(driver, world.ego.speed_mps)
    pred = OdometryPredictor().predict(world)
    risk = RiskMonitor().assess(world, pred, control)
    assert risk.p_collision > 0.9
    assert risk.p_collision_hold > 0.9
    assert 0.5 < risk.min_ttc_s < 2.0
    assert risk.worst_user == "u0"
    assert risk.confidence == 1.0


def test_conflict_with_oncoming_car_is_corrected_by_braking(copilot: ParallelAutonomy) -> None:
    copilot.reset()
    world, driver = left_turn_conflict()
    control = powertrain(driver, world.ego.speed_mps)
    cmd = copilot.correct(world, driver, control)
    assert copilot.decisions[-1].action is GateAction.INTERVENE
    iv = copilot.interventions[-1]
    assert iv.status in (MpcStatus.SOLVED, MpcStatus.SOFT)
    assert cmd.accel_mps2 < control.accel_mps2 - 2.0  # brakes
    assert within_bounds(cmd, world.ego.speed_mps)
    # The plan keeps the footprints apart over the whole horizon.
    mpc = copilot.mpc
    mpc.reset()
    ref = np.tile([control.road_wheel_angle_rad, control.accel_mps2], (DEFAULT_MPC.steps, 1))
    fc = copilot.monitor.forecast(world, TIMES)
    sol = mpc.solve(world.ego, control, ref, fc)
    sol = mpc.solve(world.ego, control, ref, fc)  # warm
    assert sol.ok
    assert sol.max_slack < 1e-3
    d = mpc.vehicle.rear_axle_to_centre_m
    for k, st in enumerate(sol.states[1:]):
        cx, cy = st[0] + d * math.cos(st[2]), st[1] + d * math.sin(st[2])
        assert not boxes_overlap(cx, cy, st[2], 4.6, 1.85, fc.xy_m[:, k], fc.heading_rad[:, k],
                                 fc.length_m, fc.width_m).any(), k
    assert sol.states[:, 3].min() < world.ego.speed_mps - 1.0  # it slows down to let it pass


def test_high_risk_low_confidence_warns_and_does_not_intervene() -> None:
    class Unsure:
        def predict(self, world: WorldState, frame: SensorFrame | None) -> Prediction:
            p = OdometryPredictor().predict(world, frame)
            return dataclasses.replace(p, error_m=p.error_m + 3.0,
                                       uncertain=np.ones_like(p.uncertain))

    cp = _copilot(gate=GateConfig(p_on=0.3))  # the wide spread lowers p below the default
    cp.predictor = Unsure()
    world, driver = left_turn_conflict()
    control = powertrain(driver, world.ego.speed_mps)
    for _ in range(3):
        assert cp.correct(world, driver, control) == control
    assert [d.action for d in cp.decisions] == [GateAction.WARN] * 3
    assert cp.decisions[0].risk_high
    assert not cp.decisions[0].confident
    assert cp.interventions == []
    assert cp.summary()["warnings"] == 1


def test_sensor_faults_inflate_the_error_estimate() -> None:
    cp = _copilot()
    world, driver = left_turn_conflict()
    control = powertrain(driver, world.ego.speed_mps)
    nan = math.nan
    frame = SensorFrame(world.time_s, CanFrame(nan, nan, nan, nan, valid=False),
                        ImuFrame(nan, nan, nan, nan, valid=False),
                        GnssFrame(nan, nan, nan, valid=False), np.zeros((1, 2)), np.zeros(1))
    pred = OdometryPredictor().predict(world, frame)
    np.testing.assert_allclose(pred.error_m, 4.0 * OdometryPredictor().predict(world).error_m)
    assert pred.uncertain.any()
    assert not pred.uncertain[0]
    cp.observe(frame)
    cmd = cp.correct(world, driver, control)
    # the conflict is 1.1 s away, where the degraded estimate is still trusted
    assert cp.decisions[-1].action is GateAction.INTERVENE
    assert within_bounds(cmd, world.ego.speed_mps)


def test_solver_failure_falls_back_to_braking_in_lane_without_exception() -> None:
    cp = _copilot(solver=SolverConfig("ipopt", max_iter=1, warm_start=False))
    cp.corridor = Corridor.from_polyline(np.array([[-50.0, 0.0], [100.0, 0.0]]), 1.75)
    world, driver = left_turn_conflict()
    control = powertrain(driver, world.ego.speed_mps)
    cmd = cp.correct(world, driver, control)
    iv = cp.interventions[-1]
    assert iv.status is MpcStatus.FALLBACK
    assert cmd.accel_mps2 < control.accel_mps2  # braking at the jerk bound
    assert cmd.road_wheel_angle_rad < world.ego.road_wheel_angle_rad  # back to the lane
    assert within_bounds(cmd, world.ego.speed_mps)
    assert cp.summary()["mpc"]["fallbacks"] == 1  # type: ignore[index]


def test_unavoidable_overlap_uses_slack_not_an_exception(copilot: ParallelAutonomy) -> None:
    copilot.reset()
    world, driver = left_turn_conflict()
    # a car already overlapping the ego's front: no plan keeps them apart
    world = dataclasses.replace(world, others=users([[2.0, 0.0]], [math.pi], [5.0]))
    control = powertrain(driver, world.ego.speed_mps)
    cmd = copilot.correct(world, driver, control)
    iv = copilot.interventions[-1]
    assert iv.status in (MpcStatus.SOFT, MpcStatus.SHIFTED, MpcStatus.FALLBACK)
    assert within_bounds(cmd, world.ego.speed_mps)


def test_gate_hysteresis_does_not_chatter() -> None:
    gate = Gate(GateConfig(p_on=0.3, p_off=0.1, min_on_ticks=2, release_ticks=2,
                           p_within_ttc_s=None))

    def risk(p: float, conf: float = 1.0) -> Risk:
        return Risk(0.0, p, p, math.inf, math.inf, conf)

    seq = [0.0, 0.35, 0.25, 0.32, 0.2, 0.15, 0.05, 0.05, 0.05, 0.2, 0.25, 0.35]
    actions = [gate.decide(risk(p)).action for p in seq]
    P, I = GateAction.PASS, GateAction.INTERVENE  # noqa: N806, E741
    assert actions == [P, I, I, I, I, I, I, P, P, P, P, I]
    gate.reset()
    assert gate.decide(risk(0.5, conf=0.2)).action is GateAction.WARN
    assert gate.decide(risk(0.5, conf=1.0)).action is GateAction.INTERVENE


def test_gate_acts_on_probability_only_for_a_near_conflict_the_driver_keeps_to() -> None:
    gate = Gate(GateConfig(p_on=0.9, p_within_ttc_s=1.5))

    def decide(p: float, p_hold: float, ttc: float) -> GateAction:
        gate.reset()
        return gate.decide(Risk(0.0, p, p_hold, ttc, ttc, 1.0)).action

    assert decide(1.0, 1.0, math.inf) is GateAction.PASS  # conflict beyond the horizon
    assert decide(1.0, 1.0, 2.5) is GateAction.PASS  # still time for the driver
    assert decide(1.0, 1.0, 1.4) is GateAction.INTERVENE
    assert decide(1.0, 0.2, 1.4) is GateAction.PASS  # the driver is already reacting
    assert decide(0.0, 0.0, 0.9) is GateAction.INTERVENE  # time-to-collision alone


def test_half_plane_separates_boxes_on_the_current_side() -> None:
    fc = RiskMonitor().forecast(WorldState(0.0, safe_cruise()[0].ego,
                                           users([[10.0, 0.0]], [math.pi], [0.0])), TIMES[:1])
    normal, rhs, gap = half_planes(np.array([[0.0, 0.0]]), np.zeros(1), np.array([[0.0, 0.0]]),
                                   np.zeros(1), 4.6, 1.85, fc, np.zeros(1))
    np.testing.assert_allclose(normal[0, 0], [-1.0, 0.0], atol=1e-12)  # stay behind it
    assert rhs[0, 0] == pytest.approx(-(10.0 - 4.6))
    assert gap[0, 0] == pytest.approx(5.4)


def test_mpc_without_conflict_keeps_the_driver_input() -> None:
    mpc = Mpc(NO_DEADLINE)
    world, driver = safe_cruise()
    control = powertrain(driver, world.ego.speed_mps)
    ref = np.tile([0.0, control.accel_mps2], (DEFAULT_MPC.steps, 1))
    sol = mpc.solve(world.ego, control, ref, RiskMonitor().forecast(world, TIMES))
    assert sol.ok
    assert sol.max_slack < 1e-6
    assert sol.command.road_wheel_angle_rad == pytest.approx(0.0, abs=1e-4)
    assert sol.command.accel_mps2 == pytest.approx(control.accel_mps2, abs=1e-3)


def test_failed_warm_solve_is_retried_from_the_cold_guess(monkeypatch: pytest.MonkeyPatch
                                                          ) -> None:
    mpc = Mpc(NO_DEADLINE, solver=QP_PIQP_RTI)
    world, driver = safe_cruise()
    control = powertrain(driver, world.ego.speed_mps)
    ref = np.tile([0.0, control.accel_mps2], (DEFAULT_MPC.steps, 1))
    forecast = RiskMonitor().forecast(world, TIMES)
    assert mpc.solve(world.ego, control, ref, forecast).ok  # now warm
    real = mpc._attempt
    guesses: list[bool] = []

    def infeasible_when_warm(x0, ref, guess, *args):  # type: ignore[no-untyped-def]
        guesses.append("lam_g" in guess)  # a warm guess carries the multipliers
        if guesses[-1]:
            return None, False, "primal infeasible", 1
        return real(x0, ref, guess, *args)

    monkeypatch.setattr(mpc, "_attempt", infeasible_when_warm)
    sol = mpc.solve(world.ego, control, ref, forecast)
    assert guesses == [True, False]
    assert sol.ok
    assert sol.solver_status.endswith("(cold retry)")
    assert sol.iterations == 2
    # A cold solve that fails is not retried.
    monkeypatch.setattr(mpc, "_attempt", lambda *a: (None, False, "primal infeasible", 1))
    mpc.reset()
    sol = mpc.solve(world.ego, control, ref, forecast)
    assert not sol.ok
    assert sol.iterations == 1


def test_fatrop_solves_from_the_first_call() -> None:
    from testbed.control.mpc import FATROP_WARM

    mpc = Mpc(NO_DEADLINE, solver=FATROP_WARM)  # fresh: no warm start yet
    world, driver = safe_cruise()
    control = powertrain(driver, world.ego.speed_mps)
    ref = np.tile([0.0, control.accel_mps2], (DEFAULT_MPC.steps, 1))
    sol = mpc.solve(world.ego, control, ref, RiskMonitor().forecast(world, TIMES))
    assert sol.ok, sol.solver_status
    assert sol.command.accel_mps2 == pytest.approx(control.accel_mps2, abs=1e-3)


def test_commands_stay_finite_for_a_stopped_ego(copilot: ParallelAutonomy) -> None:
    copilot.reset()
    world, driver = left_turn_conflict()
    world = dataclasses.replace(world, ego=dataclasses.replace(world.ego, speed_mps=0.0,
                                                               yaw_rate_radps=0.0))
    cmd = copilot.correct(world, driver, AppliedControl(0.0, -9.0))
    assert within_bounds(cmd, 0.0)


def test_bench_mpc_refuses_a_non_positive_tick_count(tmp_path: Path) -> None:
    from testbed.cli import main

    out = tmp_path / "mpc.json"
    assert main(["bench", "--mpc", "--max-ticks", "0", "--out", str(out)]) == 2
    assert not out.exists()
