"""The road users' motion models: constant velocity and constant turn rate."""

from __future__ import annotations

import math

import numpy as np

from testbed.control.motion import ConstantTurnRate, ConstantVelocity
from testbed.datatypes import RoadUsers

T = np.round(np.arange(1, 31) * 0.1, 10)


def _users(heading: float, xy: tuple[float, float] = (5.0, -3.0), speed: float = 8.0,
           uid: str = "a") -> RoadUsers:
    return RoadUsers(ids=(uid,), xy_m=np.array([xy]), heading_rad=np.array([heading]),
                     speed_mps=np.array([speed]), accel_mps2=np.zeros(1),
                     length_m=np.array([4.5]), width_m=np.array([1.8]),
                     signals=np.zeros(1, np.int64), lane_ids=("",), lane_pos_m=np.zeros(1),
                     kinds=("passenger",))


def test_a_user_turning_steadily_is_forecast_on_its_circle() -> None:
    m = ConstantTurnRate()
    w, v, h0 = 0.4, 8.0, 0.3
    m.observe(0.0, _users(h0 - 0.1 * w))
    m.observe(0.1, _users(h0))
    m.observe(0.1, _users(h0 + 1.0))  # a second call in the same tick changes nothing
    f = m.forecast(_users(h0), T)
    r = v / w  # centre to the left of the heading
    cx, cy = 5.0 - r * math.sin(h0), -3.0 + r * math.cos(h0)
    ang = h0 + w * T
    expect = np.stack([cx + r * np.sin(ang), cy - r * np.cos(ang)], axis=-1)
    np.testing.assert_allclose(f.xy_m[0], expect, atol=1e-9)
    np.testing.assert_allclose(f.heading_rad[0], ang, atol=1e-12)


def test_the_turn_ends_at_the_cap_and_goes_straight_on() -> None:
    m = ConstantTurnRate(max_turn_rad=0.5)
    m.observe(0.0, _users(0.0))
    m.observe(0.1, _users(0.08))  # 0.8 rad/s: capped after 0.625 s
    f = m.forecast(_users(0.08), T)
    assert np.all(f.heading_rad[0] <= 0.08 + 0.5 + 1e-12)
    late = f.xy_m[0, -5:]
    steps = np.diff(late, axis=0)
    np.testing.assert_allclose(np.arctan2(steps[:, 1], steps[:, 0]), 0.58, atol=1e-9)
    np.testing.assert_allclose(np.hypot(*steps.T), 0.8, atol=1e-9)  # speed kept


def test_without_history_it_is_constant_velocity() -> None:
    u = _users(1.2)
    m = ConstantTurnRate()
    m.observe(0.0, u)
    np.testing.assert_allclose(m.forecast(u, T).xy_m, ConstantVelocity().forecast(u, T).xy_m,
                               atol=1e-12)
    m.observe(0.1, u)
    m.reset()
    np.testing.assert_allclose(m.forecast(_users(2.0), T).xy_m,
                               ConstantVelocity().forecast(_users(2.0), T).xy_m, atol=1e-12)


def test_gaps_and_bad_values_give_no_turn_and_no_nan() -> None:
    m = ConstantTurnRate()
    m.observe(0.0, _users(0.0))
    m.observe(2.0, _users(1.0))  # seen again after 2 s: no turn rate from that
    assert m.forecast(_users(1.0), T).heading_rad[0, -1] == 1.0
    m.observe(2.1, _users(float("nan")))
    f = m.forecast(_users(float("nan")), T)
    assert np.all(np.isfinite(f.xy_m))
    m.observe(2.2, _users(math.pi - 0.01))
    m.observe(2.3, _users(-math.pi + 0.01))  # across the wrap: +0.2 rad/s, not -62
    f = m.forecast(_users(-math.pi + 0.01), T)
    assert abs(f.heading_rad[0, 9] - (-math.pi + 0.01 + 0.2)) < 1e-9
