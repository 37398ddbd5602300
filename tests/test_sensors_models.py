"""Known answers and noise statistics of the CAN, IMU and GNSS models."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from testbed.datatypes import CanFrame, DriverInput, EgoState, GnssFrame, ImuFrame, SensorFrame
from testbed.scenario.sensors import IDEAL_IMU, CanConfig, GnssConfig, ImuConfig, SteeringSource
from testbed.sensors.can import CanBus, quantise
from testbed.sensors.gnss import GnssReceiver, wrap_angle
from testbed.sensors.imu import Imu
from testbed.sensors.suite import DelayLine

DEG = math.pi / 180.0


def ego(**kw: float) -> EgoState:
    base = {"x_m": 0.0, "y_m": 0.0, "heading_rad": 0.0, "speed_mps": 0.0}
    base.update(kw)
    return EgoState(**base)


def test_quantise_known_answers() -> None:
    assert quantise(1.234 * DEG, 0.1 * DEG) == pytest.approx(1.2 * DEG, abs=1e-12)
    assert quantise(-0.26, 0.1) == pytest.approx(-0.3)
    assert math.isnan(quantise(math.nan, 0.1))


def test_can_known_answers_road_wheel_source() -> None:
    bus = CanBus(CanConfig(), steering_ratio=15.0, rng=np.random.default_rng(0))
    # road wheel 0.01 rad * 15 = 0.15 rad = 8.5944 deg -> 8.6 deg at 0.1 deg/bit
    frame = bus.measure(ego(road_wheel_angle_rad=0.01, speed_mps=12.3449),
                        DriverInput(steering_wheel_angle_rad=1.0, gas=0.5013, brake=0.999))
    assert frame.steering_wheel_angle_rad == pytest.approx(8.6 * DEG, abs=1e-12)
    assert frame.gas == pytest.approx(125 / 250)       # 0.5013 * 250 = 125.3 -> 125
    assert frame.brake == 1.0                          # 249.75 -> 250, clipped at 1
    assert frame.wheel_speed_mps == pytest.approx(12.34)
    assert frame.valid


def test_can_driver_source_and_wheel_speed_rounding() -> None:
    cfg = CanConfig(steering_source=SteeringSource.DRIVER)
    bus = CanBus(cfg, steering_ratio=15.0, rng=np.random.default_rng(0))
    frame = bus.measure(ego(road_wheel_angle_rad=0.2, speed_mps=12.3461),
                        DriverInput(steering_wheel_angle_rad=-30.04 * DEG, gas=0.0, brake=0.0))
    assert frame.steering_wheel_angle_rad == pytest.approx(-30.0 * DEG, abs=1e-12)
    assert frame.wheel_speed_mps == pytest.approx(12.35)


@given(st.floats(-10.0, 10.0), st.floats(0.0, 1.0), st.floats(0.0, 50.0))
def test_can_error_is_within_half_an_lsb(swa: float, pedal: float, speed: float) -> None:
    cfg = CanConfig(steering_source=SteeringSource.DRIVER)
    frame = CanBus(cfg, 15.0, np.random.default_rng(1)).measure(
        ego(speed_mps=speed), DriverInput(swa, pedal, pedal))
    assert abs(frame.steering_wheel_angle_rad - swa) <= cfg.steering_resolution_rad / 2 + 1e-12
    assert abs(frame.gas - pedal) <= cfg.pedal_resolution / 2 + 1e-12
    assert 0.0 <= frame.gas <= 1.0
    assert abs(frame.wheel_speed_mps - speed) <= cfg.wheel_speed_resolution_mps / 2 + 1e-12


@given(st.integers(0, 8), st.lists(st.integers(), min_size=1, max_size=30))
def test_delay_line_returns_value_from_k_ticks_ago(k: int, values: list[int]) -> None:
    line: DelayLine[int] = DelayLine(max_ticks=8)
    for i, v in enumerate(values):
        assert line.delay(v, k) == values[max(0, i - k)]


def test_delay_line_rejects_a_delay_beyond_its_length() -> None:
    with pytest.raises(ValueError, match="ticks"):
        DelayLine[int](2).delay(1, 3)


def test_imu_white_noise_matches_the_density() -> None:
    # Monte-Carlo, N = 4000: the sample std has a relative std of 1/sqrt(2N) = 1.1 %;
    # the 5 % tolerance is ~4.5 sigma.
    cfg = ImuConfig(gyro_bias_std_radps=0.0, accel_bias_std_mps2=0.0)
    imu = Imu(cfg, step_s=0.1, rng=np.random.default_rng(3))
    frames = [imu.measure(ego(speed_mps=10.0)) for _ in range(4000)]
    yaw = np.array([f.yaw_rate_radps for f in frames])
    acc = np.array([f.accel_lat_mps2 for f in frames])
    gyro_sigma = cfg.gyro_noise_density_radps_rthz / math.sqrt(0.1)
    accel_sigma = cfg.accel_noise_density_mps2_rthz / math.sqrt(0.1)
    assert gyro_sigma == pytest.approx(math.radians(0.0474), rel=1e-2)
    assert yaw.std() == pytest.approx(gyro_sigma, rel=0.05)
    assert acc.std() == pytest.approx(accel_sigma, rel=0.05)
    assert abs(yaw.mean()) < 5 * gyro_sigma / math.sqrt(4000)


def test_imu_bias_is_constant_per_instance_with_the_configured_spread() -> None:
    cfg = ImuConfig()
    biases = np.array([Imu(cfg, 0.1, np.random.default_rng(s)).bias for s in range(2000)])
    # N = 2000: relative std of the sample std ~1.6 %; tolerance 7 % (~4.4 sigma).
    assert biases[:, 0].std() == pytest.approx(cfg.gyro_bias_std_radps, rel=0.07)
    assert biases[:, 1].std() == pytest.approx(cfg.accel_bias_std_mps2, rel=0.07)
    imu = Imu(cfg, 0.1, np.random.default_rng(7))
    yaw = np.array([imu.measure(ego()).yaw_rate_radps for _ in range(2000)])
    tol = 5 * imu.gyro_noise_std_radps / math.sqrt(2000)  # 5 sigma of the mean
    assert yaw.mean() == pytest.approx(imu.bias[0], abs=tol)


def test_ideal_imu_is_exact() -> None:
    state = ego(speed_mps=5.0, yaw_rate_radps=0.1, accel_long_mps2=-2.0, accel_lat_mps2=0.5)
    f = Imu(IDEAL_IMU, 0.1, np.random.default_rng(0)).measure(state)
    assert (f.yaw_rate_radps, f.accel_long_mps2, f.accel_lat_mps2, f.speed_mps) == (
        0.1, -2.0, 0.5, 5.0)


def test_gnss_cep_holds_half_of_the_fixes() -> None:
    # N = 4000 Bernoulli(0.5): std of the fraction 0.8 %; tolerance 3 % (~3.8 sigma).
    rx = GnssReceiver(GnssConfig(cep_m=1.5), np.random.default_rng(11))
    fixes = [rx.measure(ego(x_m=100.0, y_m=-20.0)) for _ in range(4000)]
    r = np.hypot([f.x_m - 100.0 for f in fixes], [f.y_m + 20.0 for f in fixes])
    assert np.mean(r <= 1.5) == pytest.approx(0.5, abs=0.03)
    assert all(-math.pi < f.heading_rad <= math.pi and f.valid for f in fixes)


def test_gnss_heading_wraps_near_pi() -> None:
    rx = GnssReceiver(GnssConfig(heading_noise_std_rad=0.1), np.random.default_rng(2))
    headings = [rx.measure(ego(heading_rad=math.pi)).heading_rad for _ in range(200)]
    assert all(-math.pi < h <= math.pi for h in headings)
    assert min(headings) < -3.0 < 3.0 < max(headings)
    assert wrap_angle(-math.pi) == math.pi


@pytest.mark.parametrize(
    "make",
    [lambda: CanConfig(pedal_resolution=0.0), lambda: CanConfig(latency_s=-0.1),
     lambda: ImuConfig(rate_hz=0.0), lambda: ImuConfig(gyro_bias_std_radps=math.nan),
     lambda: GnssConfig(cep_m=-1.0)],
)
def test_configs_reject_impossible_values(make: Callable[[], object]) -> None:
    with pytest.raises(ValueError, match="Config"):
        make()


def test_frames_allow_nan_only_when_invalid() -> None:
    nan = math.nan
    assert not CanFrame(nan, nan, nan, nan, valid=False).valid
    with pytest.raises(ValueError, match=r"CanFrame\.gas"):
        CanFrame(0.0, nan, 0.0, 0.0)
    with pytest.raises(ValueError, match="ImuFrame"):
        ImuFrame(nan, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="GnssFrame"):
        GnssFrame(math.inf, 0.0, 0.0, valid=False)


def test_sensor_frame_checks_the_past_trajectory() -> None:
    can, imu, gnss = CanFrame(0, 0, 0, 0), ImuFrame(0, 0, 0, 0), GnssFrame(0, 0, 0)
    ok = SensorFrame(0.0, can, imu, gnss, np.zeros((2, 2)), np.array([-0.1, 0.0]))
    assert ok.past_xy_ego.shape == (2, 2)
    assert not ok.past_xy_ego.flags.writeable
    with pytest.raises(ValueError, match="shape"):
        SensorFrame(0.0, can, imu, gnss, np.zeros((2, 3)), np.array([-0.1, 0.0]))
    with pytest.raises(ValueError, match="past_times_s"):
        SensorFrame(0.0, can, imu, gnss, np.zeros((2, 2)), np.array([0.0, -0.1]))
    with pytest.raises(ValueError, match="past_times_s"):
        SensorFrame(0.0, can, imu, gnss, np.zeros((0, 2)), np.zeros(0))
