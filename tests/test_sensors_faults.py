"""Every sensor fault has its effect during [onset, onset + duration) and none outside."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from testbed.datatypes import DriverInput, EgoState, RoadUsers, SensorFrame, WorldState
from testbed.scenario import FaultConfig, FaultKind
from testbed.sensors.faults import FaultEffects, FaultSchedule
from testbed.sensors.suite import SensorSuite

STEP = 0.1
ONSET, DURATION = 1.0, 0.5
ACTIVE_TICKS = range(10, 15)  # t = 1.0 .. 1.4
N_TICKS = 25


def world(k: int) -> WorldState:
    t = k * STEP
    ego = EgoState(x_m=10.0 * t, y_m=0.0, heading_rad=0.0, speed_mps=10.0 + 0.3 * k,
                   road_wheel_angle_rad=0.002 * k, yaw_rate_radps=0.01 * k)
    return WorldState(time_s=t, ego=ego, others=RoadUsers.empty())


def driver(k: int) -> DriverInput:
    return DriverInput(steering_wheel_angle_rad=0.03 * k, gas=0.02 * k, brake=0.0)


def run(faults: tuple[FaultConfig, ...], seed: int = 4) -> list[SensorFrame]:
    suite = SensorSuite(np.random.default_rng(seed), faults=faults)
    return [suite.measure(world(k), driver(k)) for k in range(N_TICKS)]


def one(kind: FaultKind) -> tuple[FaultConfig, ...]:
    return (FaultConfig(kind=kind, onset_s=ONSET, duration_s=DURATION),)


BASE = run(())


def test_schedule_window_is_half_open_on_float_ticks() -> None:
    sched = FaultSchedule(one(FaultKind.CAN_DROPOUT) + one(FaultKind.CAN_DROPOUT))
    on = [k for k in range(N_TICKS) if sched.active(k * STEP)]
    assert on == list(ACTIVE_TICKS)
    assert sched.active(1.0) == (FaultKind.CAN_DROPOUT,)   # listed once
    assert sched.active(1.5) == ()


def check_outside(frames: list[SensorFrame]) -> None:
    for k in range(N_TICKS):
        if k not in ACTIVE_TICKS:
            assert frames[k].can == BASE[k].can
            assert frames[k].imu == BASE[k].imu
            assert frames[k].gnss == BASE[k].gnss
            assert frames[k].faults_active == ()


def test_can_dropout() -> None:
    frames = run(one(FaultKind.CAN_DROPOUT))
    check_outside(frames)
    for k in ACTIVE_TICKS:
        can = frames[k].can
        assert not can.valid
        assert all(math.isnan(v) for v in (can.steering_wheel_angle_rad, can.gas, can.brake,
                                           can.wheel_speed_mps))
        assert frames[k].faults_active == ("can_dropout",)
        assert frames[k].imu == BASE[k].imu


def test_can_stuck_freezes_the_value_at_onset() -> None:
    frames = run(one(FaultKind.CAN_STUCK))
    check_outside(frames)
    assert BASE[10].can != BASE[14].can   # the signals do move
    for k in ACTIVE_TICKS:
        assert frames[k].can == BASE[10].can
        assert frames[k].can.valid


def test_can_delay_adds_the_configured_latency() -> None:
    frames = run(one(FaultKind.CAN_DELAY))
    lag = round(FaultEffects().can_delay_s / STEP)
    assert lag == 5
    check_outside(frames)
    for k in ACTIVE_TICKS:
        assert frames[k].can == BASE[k - lag].can


def test_imu_bias_jump() -> None:
    frames = run(one(FaultKind.IMU_BIAS_JUMP))
    check_outside(frames)
    fx = FaultEffects()
    for k in ACTIVE_TICKS:
        imu, base = frames[k].imu, BASE[k].imu
        assert imu.yaw_rate_radps - base.yaw_rate_radps == pytest.approx(
            fx.imu_yaw_bias_step_radps)
        assert imu.accel_long_mps2 - base.accel_long_mps2 == pytest.approx(
            fx.imu_accel_bias_step_mps2)
        assert imu.accel_lat_mps2 - base.accel_lat_mps2 == pytest.approx(
            fx.imu_accel_bias_step_mps2)
        assert imu.speed_mps == base.speed_mps
        assert imu.valid


def test_gnss_jump_stays_valid() -> None:
    frames = run(one(FaultKind.GNSS_JUMP))
    check_outside(frames)
    for k in ACTIVE_TICKS:
        g, base = frames[k].gnss, BASE[k].gnss
        assert g.valid
        assert g.x_m - base.x_m == pytest.approx(10.0)
        assert g.y_m == base.y_m
        assert g.heading_rad == base.heading_rad


@pytest.mark.parametrize("kind", [FaultKind.CAMERA_BLACKOUT, FaultKind.FROZEN_FRAME,
                                  FaultKind.GARBAGE_FRAME])
def test_camera_faults_pass_through_untouched(kind: FaultKind) -> None:
    frames = run(one(kind))
    check_outside(frames)
    for k in ACTIVE_TICKS:
        assert frames[k].faults_active == (kind.value,)
        assert (frames[k].can, frames[k].imu, frames[k].gnss) == (
            BASE[k].can, BASE[k].imu, BASE[k].gnss)


def test_past_trajectory_is_untouched_by_faults() -> None:
    every = tuple(FaultConfig(kind=k, onset_s=ONSET, duration_s=DURATION) for k in FaultKind)
    for a, b in zip(run(every), BASE, strict=True):
        np.testing.assert_array_equal(a.past_xy_ego, b.past_xy_ego)


fault_st = st.builds(FaultConfig, kind=st.sampled_from(list(FaultKind)),
                     onset_s=st.floats(0.0, 2.0), duration_s=st.floats(0.01, 2.0))


@settings(max_examples=40, deadline=None)
@given(st.lists(fault_st, max_size=5), st.integers(0, 2**32 - 1))
def test_any_overlap_of_faults_never_raises_and_keeps_the_nan_rule(
        faults: list[FaultConfig], seed: int) -> None:
    sched = FaultSchedule(tuple(faults))
    for k, frame in enumerate(run(tuple(faults), seed)):
        active = sched.active(k * STEP)
        assert frame.faults_active == tuple(a.value for a in active)
        assert frame.can.valid == (FaultKind.CAN_DROPOUT not in active)
        if frame.can.valid:
            assert np.all(np.isfinite([frame.can.gas, frame.can.wheel_speed_mps,
                                       frame.can.steering_wheel_angle_rad, frame.can.brake]))
        assert frame.imu.valid
        assert math.isfinite(frame.imu.yaw_rate_radps)
        assert frame.gnss.valid
        assert math.isfinite(frame.gnss.x_m)


def test_fault_effects_are_validated() -> None:
    with pytest.raises(ValueError, match="can_delay_s"):
        FaultEffects(can_delay_s=-0.1)
    with pytest.raises(ValueError, match="gnss_jump_x_m"):
        FaultEffects(gnss_jump_x_m=math.nan)
