"""Shared scenes for the control tests."""

from __future__ import annotations

import math

import numpy as np

from testbed.datatypes import DriverInput, EgoState, RoadUsers, WorldState


def users(xy: list[list[float]], heading: list[float], speed: list[float]) -> RoadUsers:
    n = len(xy)
    z = np.zeros(n)
    return RoadUsers(tuple(f"u{i}" for i in range(n)), np.array(xy, float).reshape(n, 2),
                     np.array(heading, float), np.array(speed, float), z, np.full(n, 4.6),
                     np.full(n, 1.85), np.zeros(n, np.int64), ("",) * n, z,
                     ("passenger",) * n)


def left_turn_conflict() -> tuple[WorldState, DriverInput]:
    """The ego turns left (radius 15 m at 8 m/s) across an oncoming car 24 m ahead in the
    opposite lane at 10 m/s: held, the paths meet after about 1.1 s."""
    radius, v = 15.0, 8.0
    delta = math.atan(2.7 / radius)
    ego = EgoState(0.0, 0.0, 0.0, v, yaw_rate_radps=v / radius, road_wheel_angle_rad=delta)
    world = WorldState(10.0, ego, users([[24.0, 3.5]], [math.pi], [10.0]))
    return world, DriverInput(delta * 15.0, 0.1, 0.0)


def safe_cruise() -> tuple[WorldState, DriverInput]:
    """The ego cruises straight at 10 m/s; the only other car is in the opposite lane
    going away, and another drives ahead in the same lane at the same speed, 30 m ahead."""
    ego = EgoState(0.0, 0.0, 0.0, 10.0)
    world = WorldState(5.0, ego, users([[-20.0, 3.5], [30.0, 0.0]], [math.pi, 0.0],
                                       [10.0, 10.0]))
    return world, DriverInput(0.0, 0.05, 0.0)
