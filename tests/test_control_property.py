"""Property test: no NaN or out-of-bounds command ever leaves the co-pilot, whatever the
inputs (NaN and inf in road users and predictions, sensor faults, any ego state)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from testbed.control.copilot import DEFAULT_COPILOT, ParallelAutonomy
from testbed.control.fallback import within_bounds
from testbed.control.mpc import DEFAULT_MPC
from testbed.datatypes import (
    AppliedControl,
    CanFrame,
    DriverInput,
    EgoState,
    GnssFrame,
    ImuFrame,
    Prediction,
    RoadUsers,
    SensorFrame,
    WorldState,
)
from testbed.predict.odometry import OdometryPredictor
from testbed.sim.dynamics import DEFAULT_VEHICLE, powertrain

ANY = st.floats(allow_nan=True, allow_infinity=True, width=64)
COORD = st.one_of(st.floats(-40, 40), ANY)
CP = ParallelAutonomy(config=dataclasses.replace(
    DEFAULT_COPILOT, mpc=dataclasses.replace(DEFAULT_MPC, deadline_s=None)))


class Poisoned:
    """The odometry predictor whose output is replaced by NaN/inf where told."""

    def __init__(self, poison: float | None) -> None:
        self.poison = poison

    def predict(self, world: WorldState, frame: SensorFrame | None) -> Prediction:
        p = OdometryPredictor().predict(world, frame)
        if self.poison is None:
            return p
        mean = np.array(p.mean_xy)
        mean[0, len(p.horizons_s) // 2] = self.poison
        return dataclasses.replace(p, mean_xy=mean)


@st.composite
def scenes(draw: st.DrawFn) -> tuple[WorldState, DriverInput, AppliedControl, SensorFrame,
                                     float | None]:
    lock = DEFAULT_VEHICLE.max_road_wheel_angle_rad
    ego = EgoState(0.0, 0.0, draw(st.floats(-math.pi, math.pi)), draw(st.floats(0, 30)),
                   yaw_rate_radps=draw(st.floats(-1, 1)),
                   accel_long_mps2=draw(st.floats(-12, 6)),
                   road_wheel_angle_rad=draw(st.floats(-lock, lock)))
    n = draw(st.integers(0, 10))
    xy = [[draw(COORD), draw(COORD)] for _ in range(n)]
    z = np.zeros(n)
    others = RoadUsers(tuple(f"u{i}" for i in range(n)), np.array(xy, float).reshape(n, 2),
                       np.array([draw(st.one_of(st.floats(-4, 4), ANY)) for _ in range(n)]),
                       np.array([draw(st.one_of(st.floats(0, 20), ANY)) for _ in range(n)]), z,
                       np.array([draw(st.one_of(st.floats(0.5, 15), ANY)) for _ in range(n)]),
                       np.full(n, 1.9), np.zeros(n, np.int64), ("",) * n, z, ("car",) * n)
    driver = DriverInput(draw(st.floats(-12, 12)), draw(st.floats(0, 1)), draw(st.floats(0, 1)))
    control = powertrain(driver, ego.speed_mps)
    if draw(st.booleans()):  # a raw control out of the vehicle's range
        control = AppliedControl(draw(st.floats(-3, 3)), draw(st.floats(-50, 50)))
    nan = math.nan
    can_ok, imu_ok = draw(st.booleans()), draw(st.booleans())
    frame = SensorFrame(
        0.0, CanFrame(0.0, 0.0, 0.0, ego.speed_mps) if can_ok else CanFrame(
            nan, nan, nan, nan, valid=False),
        ImuFrame(draw(st.floats(-2, 2)), 0.0, 0.0, draw(st.floats(0, 40))) if imu_ok else
        ImuFrame(nan, nan, nan, nan, valid=False), GnssFrame(nan, nan, nan, valid=False),
        np.zeros((1, 2)), np.zeros(1))
    poison = draw(st.one_of(st.none(), st.sampled_from([math.nan, math.inf, -math.inf])))
    return WorldState(0.0, ego, others), driver, control, frame, poison


@settings(max_examples=220, deadline=None, suppress_health_check=[HealthCheck.too_slow],
          derandomize=True)
@given(scenes(), st.integers(1, 3))
def test_no_nan_or_out_of_bounds_command(scene: tuple[WorldState, DriverInput,
                                                      AppliedControl, SensorFrame,
                                                      float | None], ticks: int) -> None:
    world, driver, control, frame, poison = scene
    CP.reset()
    CP.predictor = Poisoned(poison)
    for _ in range(ticks):
        CP.observe(frame)
        cmd = CP.correct(world, driver, control)
        assert math.isfinite(cmd.road_wheel_angle_rad)
        assert math.isfinite(cmd.accel_mps2)
        assert within_bounds(cmd, world.ego.speed_mps), cmd
