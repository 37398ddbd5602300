"""Known answers for the kinematic bicycle and the pedal/powertrain mapping."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from testbed.datatypes import AppliedControl, DriverInput, EgoState
from testbed.sim.dynamics import (
    DEFAULT_VEHICLE,
    VehicleParams,
    pedals_for,
    powertrain,
    step_bicycle,
)

VP = DEFAULT_VEHICLE
D = VP.rear_axle_to_centre_m


def _rear_axle(s: EgoState) -> tuple[float, float]:
    return s.x_m - D * math.cos(s.heading_rad), s.y_m - D * math.sin(s.heading_rad)


def _run(state: EgoState, control: AppliedControl, dt: float, n: int) -> list[EgoState]:
    out = [state]
    for _ in range(n):
        out.append(step_bicycle(out[-1], control, dt))
    return out


# -- VehicleParams ---------------------------------------------------------------------

def test_vehicle_params_known_answers() -> None:
    # rear axle to box centre: 4.6 / 2 - 0.95
    assert VP.rear_axle_to_centre_m == pytest.approx(1.35, abs=1e-12)
    # traction-limited below P / (m a_max) = 90 kW / (1500 kg * 3.5) = 17.14 m/s
    assert VP.max_accel_at(0.0) == pytest.approx(3.5, abs=1e-12)
    assert VP.max_accel_at(10.0) == pytest.approx(3.5, abs=1e-12)
    # power-limited above: 90 kW / (1500 kg * 30 m/s) = 2.0 m/s^2
    assert VP.max_accel_at(30.0) == pytest.approx(2.0, abs=1e-12)
    # coasting losses: c_r g + k v^2 = 0.12 + 0.0004 * 100
    assert VP.resistance_at(0.0) == 0.0
    assert VP.resistance_at(10.0) == pytest.approx(0.16, abs=1e-12)


# -- straight line ---------------------------------------------------------------------

@pytest.mark.parametrize(("dt", "n"), [(0.1, 20), (0.05, 40), (2.0, 1)])
def test_straight_two_seconds_at_20_mps_is_40_m(dt: float, n: int) -> None:
    s0 = EgoState(0.0, 0.0, 0.0, 20.0)
    s = _run(s0, AppliedControl(0.0, 0.0), dt, n)[-1]
    assert s.x_m == pytest.approx(40.0, abs=1e-9)
    assert s.y_m == pytest.approx(0.0, abs=1e-9)
    assert s.heading_rad == pytest.approx(0.0, abs=1e-12)
    assert s.speed_mps == pytest.approx(20.0, abs=1e-12)
    assert s.yaw_rate_radps == pytest.approx(0.0, abs=1e-12)


def test_straight_along_arbitrary_heading() -> None:
    h = math.radians(137.0)
    s0 = EgoState(5.0, -3.0, h, 20.0)
    s = _run(s0, AppliedControl(0.0, 0.0), 0.1, 20)[-1]
    assert math.hypot(s.x_m - 5.0, s.y_m + 3.0) == pytest.approx(40.0, abs=1e-9)
    assert math.atan2(s.y_m + 3.0, s.x_m - 5.0) == pytest.approx(h, abs=1e-12)


def test_constant_acceleration_distance() -> None:
    # s = v0 t + a t^2 / 2 = 10 * 3 + 0.5 * 2 * 9 = 39 m; v = 16 m/s
    s = _run(EgoState(0.0, 0.0, 0.0, 10.0), AppliedControl(0.0, 2.0), 0.1, 30)[-1]
    assert s.x_m == pytest.approx(39.0, abs=1e-9)
    assert s.speed_mps == pytest.approx(16.0, abs=1e-9)
    assert s.accel_long_mps2 == pytest.approx(2.0, abs=1e-9)


def test_parked_car_stays_parked() -> None:
    s0 = EgoState(1.0, 2.0, 0.3, 0.0)
    for a in (0.0, -3.0):
        s = _run(s0, AppliedControl(0.2, a), 0.1, 10)[-1]
        assert (s.x_m, s.y_m, s.heading_rad) == pytest.approx((1.0, 2.0, 0.3), abs=1e-12)
        assert s.speed_mps == 0.0


# -- circle ----------------------------------------------------------------------------

def _fit_circle(pts: np.ndarray) -> tuple[float, float, float]:
    """Algebraic least-squares circle: x^2 + y^2 = 2 a x + 2 b y + c."""
    x, y = pts[:, 0], pts[:, 1]
    m = np.column_stack([2 * x, 2 * y, np.ones_like(x)])
    (a, b, c), *_ = np.linalg.lstsq(m, x * x + y * y, rcond=None)
    return float(a), float(b), float(math.sqrt(c + a * a + b * b))


@pytest.mark.parametrize("delta", [0.3, -0.2, 0.05, VP.max_road_wheel_angle_rad])
@pytest.mark.parametrize("speed", [3.0, 12.0])
def test_constant_steer_traces_circle_of_radius_l_over_tan_delta(delta: float,
                                                                 speed: float) -> None:
    dt = 0.1
    radius = VP.wheelbase_m / math.tan(delta)  # signed: negative turns right
    h0 = 0.4
    s0 = EgoState(10.0, -4.0, h0, speed, road_wheel_angle_rad=delta)
    n = math.ceil(2 * math.pi * abs(radius) / (speed * dt)) + 1  # a full lap and a bit
    states = _run(s0, AppliedControl(delta, 0.0), dt, n)
    rear = np.array([_rear_axle(s) for s in states])
    a, b, r_fit = _fit_circle(rear)
    dist = np.hypot(rear[:, 0] - a, rear[:, 1] - b)
    assert np.max(np.abs(dist - abs(radius))) < 1e-6
    assert r_fit == pytest.approx(abs(radius), abs=1e-6)
    # the centre lies |R| to the left (R > 0) or right (R < 0) of the start rear axle
    xr0, yr0 = rear[0]
    assert (a, b) == pytest.approx((xr0 - radius * math.sin(h0), yr0 + radius * math.cos(h0)),
                                   abs=1e-6)
    # yaw rate v tan(delta) / L, lateral accel v * yaw rate, steering held
    for s in states[1:]:
        assert s.yaw_rate_radps == pytest.approx(speed / radius, abs=1e-9)
        assert s.accel_lat_mps2 == pytest.approx(speed * speed / radius, abs=1e-9)
        assert s.road_wheel_angle_rad == delta
        assert -math.pi < s.heading_rad <= math.pi


def test_circle_full_lap_returns_to_start() -> None:
    delta, speed = 0.25, 5.0
    radius = VP.wheelbase_m / math.tan(delta)
    lap_s = 2 * math.pi * radius / speed
    s0 = EgoState(0.0, 0.0, 0.0, speed, road_wheel_angle_rad=delta)
    # one tick whose length is exactly the lap time (exact arc integration)
    s = step_bicycle(s0, AppliedControl(delta, 0.0), lap_s)
    assert (s.x_m, s.y_m) == pytest.approx((0.0, 0.0), abs=1e-9)
    assert math.sin(s.heading_rad) == pytest.approx(0.0, abs=1e-9)
    assert math.cos(s.heading_rad) == pytest.approx(1.0, abs=1e-9)


# -- braking ---------------------------------------------------------------------------

@pytest.mark.parametrize(("v0", "decel"), [(15.0, 6.0), (20.0, 9.0), (13.9, 3.4), (1.0, 7.5)])
def test_braking_stops_at_v2_over_2a(v0: float, decel: float) -> None:
    dt = 0.1
    n = math.ceil(v0 / decel / dt) + 20  # past the stop
    states = _run(EgoState(0.0, 0.0, 0.0, v0), AppliedControl(0.0, -decel), dt, n)
    speeds = [s.speed_mps for s in states]
    assert min(speeds) >= 0.0
    assert all(b <= a for a, b in itertools.pairwise(speeds))
    assert speeds[-1] == 0.0
    assert states[-1].x_m == pytest.approx(v0 * v0 / (2 * decel), abs=1e-9)
    assert states[-1].y_m == pytest.approx(0.0, abs=1e-12)


@settings(deadline=None, max_examples=200)
@given(v0=st.floats(0.0, 40.0), decel=st.floats(0.5, 12.0), dt=st.floats(0.01, 0.5))
def test_braking_never_reverses(v0: float, decel: float, dt: float) -> None:
    s = EgoState(0.0, 0.0, 0.0, v0)
    n = math.ceil(v0 / decel / dt) + 3
    for _ in range(n):
        nxt = step_bicycle(s, AppliedControl(0.0, -decel), dt)
        assert nxt.speed_mps >= 0.0
        assert nxt.x_m >= s.x_m - 1e-12  # never rolls backwards
        s = nxt
    assert s.speed_mps == 0.0
    assert s.x_m == pytest.approx(v0 * v0 / (2 * decel), rel=1e-9, abs=1e-9)


# -- steering limits ---------------------------------------------------------------------

def test_steering_slew_rate_known_answer() -> None:
    dt = 0.1
    rate = VP.max_road_wheel_rate_radps
    s = EgoState(0.0, 0.0, 0.0, 5.0)
    for k in range(1, 12):
        s = step_bicycle(s, AppliedControl(0.5, 0.0), dt)
        assert s.road_wheel_angle_rad == pytest.approx(min(k * rate * dt, 0.5), abs=1e-12)


def test_steering_lock_limit() -> None:
    lock = VP.max_road_wheel_angle_rad
    for cmd in (1.0, -1.0, 50.0):
        s = EgoState(0.0, 0.0, 0.0, 5.0)
        for _ in range(40):  # 4 s: far longer than lock / rate = 0.76 s
            s = step_bicycle(s, AppliedControl(cmd, 0.0), 0.1)
            assert abs(s.road_wheel_angle_rad) <= lock + 1e-12
        assert s.road_wheel_angle_rad == pytest.approx(math.copysign(lock, cmd), abs=1e-12)


@settings(deadline=None, max_examples=300)
@given(delta0=st.floats(-VP.max_road_wheel_angle_rad, VP.max_road_wheel_angle_rad),
       cmd=st.floats(-3.0, 3.0), dt=st.floats(0.01, 0.5), speed=st.floats(0.0, 30.0))
def test_steering_slew_and_lock_respected(delta0: float, cmd: float, dt: float,
                                          speed: float) -> None:
    lock, rate = VP.max_road_wheel_angle_rad, VP.max_road_wheel_rate_radps
    s = step_bicycle(EgoState(0.0, 0.0, 0.0, speed, road_wheel_angle_rad=delta0),
                     AppliedControl(cmd, 0.0), dt)
    d1 = s.road_wheel_angle_rad
    assert abs(d1 - delta0) <= rate * dt + 1e-12
    assert abs(d1) <= lock + 1e-12
    target = min(max(cmd, -lock), lock)
    if abs(target - delta0) <= rate * dt:
        assert d1 == pytest.approx(target, abs=1e-12)
    else:  # moved the full step toward the target
        assert abs(d1 - delta0) == pytest.approx(rate * dt, abs=1e-12)
        assert (d1 - delta0) * (target - delta0) > 0


# -- powertrain and pedals -----------------------------------------------------------------

def test_steering_ratio_mapping() -> None:
    ctrl = powertrain(DriverInput(1.5, 0.0, 0.0), 10.0)
    assert ctrl.road_wheel_angle_rad == pytest.approx(1.5 / 15.0, abs=1e-15)
    ctrl = powertrain(DriverInput(-3.2, 0.0, 0.0), 10.0, VehicleParams(steering_ratio=16.0))
    assert ctrl.road_wheel_angle_rad == pytest.approx(-0.2, abs=1e-15)
    # the hand wheel at ratio * lock puts the road wheels on the lock (~524 deg)
    lock_sw = VP.steering_ratio * VP.max_road_wheel_angle_rad
    ctrl = powertrain(DriverInput(lock_sw, 0.0, 0.0), 10.0)
    assert ctrl.road_wheel_angle_rad == pytest.approx(VP.max_road_wheel_angle_rad, abs=1e-15)


@settings(deadline=None)
@given(sw=st.floats(-10.0, 10.0), ratio=st.floats(5.0, 25.0))
def test_steering_ratio_linear(sw: float, ratio: float) -> None:
    vp = VehicleParams(steering_ratio=ratio)
    rwa = powertrain(DriverInput(sw, 0.0, 0.0), 5.0, vp).road_wheel_angle_rad
    assert rwa * ratio == pytest.approx(sw, abs=1e-12)


def test_powertrain_known_answers() -> None:
    # full throttle at 10 m/s: 3.5 - (0.12 + 0.04)
    assert powertrain(DriverInput(0.0, 1.0, 0.0), 10.0).accel_mps2 == pytest.approx(3.34)
    # full brake at 10 m/s: -9 - 0.16
    assert powertrain(DriverInput(0.0, 0.0, 1.0), 10.0).accel_mps2 == pytest.approx(-9.16)
    # coasting at standstill: no force, no motion
    assert powertrain(DriverInput(0.0, 0.0, 0.0), 0.0).accel_mps2 == 0.0
    # half throttle at 30 m/s: 0.5 * 2.0 - (0.12 + 0.36)
    assert powertrain(DriverInput(0.0, 0.5, 0.0), 30.0).accel_mps2 == pytest.approx(0.52)


@settings(deadline=None, max_examples=300)
@given(speed=st.floats(0.0, 50.0), u=st.floats(0.0, 1.0))
def test_pedals_for_inverts_powertrain(speed: float, u: float) -> None:
    lo = -VP.max_brake_decel_mps2 - VP.resistance_at(speed)
    hi = VP.max_accel_at(speed) - VP.resistance_at(speed)
    accel = lo + u * (hi - lo)
    gas, brake = pedals_for(accel, speed)
    assert 0.0 <= gas <= 1.0
    assert 0.0 <= brake <= 1.0
    assert gas == 0.0 or brake == 0.0  # never both feet
    got = powertrain(DriverInput(0.0, gas, brake), speed).accel_mps2
    assert got == pytest.approx(accel, abs=1e-9)


@settings(deadline=None)
@given(speed=st.floats(0.0, 50.0), excess=st.floats(1e-3, 20.0))
def test_pedals_for_saturates_outside_limits(speed: float, excess: float) -> None:
    hi = VP.max_accel_at(speed) - VP.resistance_at(speed)
    lo = -VP.max_brake_decel_mps2 - VP.resistance_at(speed)
    assert pedals_for(hi + excess, speed) == (1.0, 0.0)
    assert pedals_for(lo - excess, speed) == (0.0, 1.0)


@settings(max_examples=200, deadline=None)
@given(st.floats(-50, 50), st.floats(-50, 50), st.floats(-4, 4), st.floats(0, 25),
       st.floats(-0.6, 0.6), st.floats(-1, 1), st.floats(-9, 4),
       st.lists(st.sampled_from([0.05, 0.1, 0.2]), min_size=1, max_size=30))
def test_bicycle_positions_equal_repeated_steps_bit_for_bit(
        x: float, y: float, h: float, v: float, delta0: float, delta: float, a: float,
        steps: list[float]) -> None:
    from testbed.sim.dynamics import bicycle_positions

    state = EgoState(x, y, h, v, road_wheel_angle_rad=delta0)
    control = AppliedControl(delta, a)
    xs, ys, hs = bicycle_positions(state, control, steps)
    for k, dt in enumerate(steps):
        state = step_bicycle(state, control, dt)
        assert (xs[k], ys[k], hs[k]) == (state.x_m, state.y_m, state.heading_rad)
