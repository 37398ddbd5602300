"""SensorSuite: past trajectory in the ego frame, timing, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from testbed.datatypes import DriverInput, EgoState, RoadUsers, SensorFrame, WorldState
from testbed.scenario.sensors import IDEAL_IMU, GnssConfig
from testbed.sensors.suite import SensorSuite

STEP = 0.1
DRIVER = DriverInput(0.0, 0.2, 0.0)


def world(t: float, x: float, y: float, heading: float, speed: float = 10.0,
          yaw_rate: float = 0.0) -> WorldState:
    ego = EgoState(x_m=x, y_m=y, heading_rad=heading, speed_mps=speed, yaw_rate_radps=yaw_rate)
    return WorldState(time_s=t, ego=ego, others=RoadUsers.empty())


def straight(k: int, heading: float = 0.6) -> WorldState:
    t = k * STEP
    return world(t, 100.0 + 10.0 * t * math.cos(heading), -50.0 + 10.0 * t * math.sin(heading),
                 heading)


def test_straight_drive_past_is_minus_10t_zero() -> None:
    suite = SensorSuite(np.random.default_rng(0))
    frames = [suite.measure(straight(k), DRIVER) for k in range(40)]
    first, last = frames[0], frames[-1]
    assert first.past_xy_ego.shape == (1, 2)
    assert first.past_times_s.tolist() == [0.0]
    assert frames[5].past_times_s.shape == (6,)
    # 3 s window at 0.1 s: ages 3.0, 2.9, ..., 0.0 -> 31 samples.
    assert last.past_times_s.shape == (31,)
    np.testing.assert_allclose(last.past_times_s, np.linspace(-3.0, 0.0, 31), atol=1e-9)
    np.testing.assert_allclose(last.past_xy_ego[:, 0], 10.0 * last.past_times_s, atol=1e-9)
    np.testing.assert_allclose(last.past_xy_ego[:, 1], 0.0, atol=1e-9)
    assert last.past_xy_ego[-1].tolist() == [0.0, 0.0]


def test_left_turn_past_lies_on_the_known_circle() -> None:
    v, w, h0 = 10.0, 0.2, -2.0  # radius 50 m, counter-clockwise
    r = v / w
    centre = np.array([30.0, 40.0])
    suite = SensorSuite(np.random.default_rng(0))
    for k in range(35):
        t = k * STEP
        h = h0 + w * t
        x, y = centre + r * np.array([math.sin(h), -math.cos(h)])
        frame = suite.measure(world(t, float(x), float(y), h, v, w), DRIVER)
    tau = frame.past_times_s
    expected = np.stack([r * np.sin(w * tau), r * (1.0 - np.cos(w * tau))], axis=1)
    np.testing.assert_allclose(frame.past_xy_ego, expected, atol=1e-9)
    assert np.all(frame.past_xy_ego[:-1, 0] < 0.0)   # behind
    assert np.all(frame.past_xy_ego[:-1, 1] > 0.0)   # and to the left (centre is left)


def frames_equal(a: SensorFrame, b: SensorFrame) -> bool:
    def vals(f: SensorFrame) -> np.ndarray:
        return np.array([f.time_s, *[getattr(f.can, n) for n in f.can.__slots__],
                         *[getattr(f.imu, n) for n in f.imu.__slots__],
                         *[getattr(f.gnss, n) for n in f.gnss.__slots__]], dtype=float)
    return (np.array_equal(vals(a), vals(b), equal_nan=True)
            and np.array_equal(a.past_xy_ego, b.past_xy_ego)
            and a.faults_active == b.faults_active)


def run(seed: int, n: int = 30) -> list[SensorFrame]:
    suite = SensorSuite(np.random.default_rng(seed))
    return [suite.measure(straight(k), DRIVER) for k in range(n)]


def test_same_seed_same_frames_different_seed_different_noise() -> None:
    a, b, c = run(5), run(5), run(6)
    assert all(frames_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not frames_equal(a[3], c[3])


def test_reset_forgets_history_and_reproduces_a_fresh_suite() -> None:
    suite = SensorSuite(np.random.default_rng(9))
    for k in range(20):
        suite.measure(straight(k), DRIVER)
    with pytest.raises(ValueError, match="reset"):
        suite.measure(straight(0), DRIVER)
    suite.reset(np.random.default_rng(5))
    again = [suite.measure(straight(k), DRIVER) for k in range(30)]
    assert all(frames_equal(x, y) for x, y in zip(again, run(5), strict=True))


def test_gnss_latency_and_slow_rate_hold() -> None:
    ideal = GnssConfig(cep_m=0.0, heading_noise_std_rad=0.0, rate_hz=5.0, latency_s=0.1)
    suite = SensorSuite(np.random.default_rng(0), gnss=ideal, imu=IDEAL_IMU)
    xs = [suite.measure(straight(k, heading=0.0), DRIVER).gnss.x_m for k in range(6)]
    # Fixes at ticks 0, 2, 4 (5 Hz), delivered one tick late (the first is held at start).
    assert xs == pytest.approx([100.0, 100.0, 100.0, 102.0, 102.0, 104.0])
