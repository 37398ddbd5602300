"""What the co-pilot commands when the MPC gives no usable answer, and the last line of
defence that keeps every command finite and within the vehicle's bounds.

The fallback chain, in order (each step counted by the co-pilot):
1. the last good MPC plan, shifted by the ticks since it was made (at most
   ``max_plan_age_ticks`` old): the plan was collision-free for the situation a moment ago;
2. brake while holding the lane: decelerate at ``decel_mps2`` (reached at the jerk bound)
   and steer by pure pursuit onto the route's centreline ``lookahead_s`` ahead (hold the
   current road-wheel angle when there is no route).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from testbed.control.corridor import Corridor
from testbed.datatypes import AppliedControl, EgoState, FloatArray
from testbed.sim.dynamics import DEFAULT_VEHICLE, VehicleParams


@dataclass(frozen=True, slots=True)
class FallbackConfig:
    """Settings of the fallbacks.

    Attributes:
        decel_mps2: braking of the brake-in-lane fallback (below the tyre limit, so the
            car stays steerable).
        lookahead_s, min_lookahead_m: pure-pursuit look-ahead (time at the current speed,
            at least this distance).
        max_plan_age_ticks: oldest MPC plan that may be reused.
    """

    decel_mps2: float = 6.0
    lookahead_s: float = 1.0
    min_lookahead_m: float = 5.0
    max_plan_age_ticks: int = 5

    def __post_init__(self) -> None:
        if self.decel_mps2 <= 0 or self.lookahead_s <= 0 or self.min_lookahead_m <= 0:
            raise ValueError("FallbackConfig: decel, look-ahead must be > 0")
        if self.max_plan_age_ticks < 0:
            raise ValueError("FallbackConfig.max_plan_age_ticks must be >= 0")


DEFAULT_FALLBACK = FallbackConfig()


def accel_bounds(speed_mps: float, vp: VehicleParams = DEFAULT_VEHICLE) -> tuple[float, float]:
    """The accelerations the powertrain can produce at this speed (full brake to full
    throttle, coasting losses included)."""
    v = speed_mps if math.isfinite(speed_mps) else 0.0
    return (-vp.max_brake_decel_mps2 - vp.resistance_at(v), vp.max_accel_at(v))


def within_bounds(cmd: AppliedControl, speed_mps: float,
                  vp: VehicleParams = DEFAULT_VEHICLE) -> bool:
    """Whether a command is finite, within the steering lock and the powertrain's range."""
    lo, hi = accel_bounds(speed_mps, vp)
    return (math.isfinite(cmd.road_wheel_angle_rad) and math.isfinite(cmd.accel_mps2)
            and abs(cmd.road_wheel_angle_rad) <= vp.max_road_wheel_angle_rad
            and lo <= cmd.accel_mps2 <= hi)


def to_limits(control: AppliedControl, speed_mps: float,
              vp: VehicleParams = DEFAULT_VEHICLE) -> AppliedControl:
    """``control`` clipped to the steering lock and the powertrain's range at this speed
    (what the co-pilot passes on when it does not correct)."""
    lo, hi = accel_bounds(speed_mps, vp)
    lock = vp.max_road_wheel_angle_rad
    return AppliedControl(min(max(control.road_wheel_angle_rad, -lock), lock),
                          min(max(control.accel_mps2, lo), hi))


def clamp(delta: float, accel: float, ego: EgoState, prev: AppliedControl | None,
          vp: VehicleParams, dt_s: float, max_jerk_mps3: float | None) -> AppliedControl:
    """A finite command within the lock, the steering rate from the current road-wheel
    angle and the acceleration range (and the jerk bound from ``prev`` when given).
    Non-finite parts become: hold the current road-wheel angle; brake at the jerk bound."""
    lock = vp.max_road_wheel_angle_rad
    lo, hi = accel_bounds(ego.speed_mps, vp)
    prev_a = prev.accel_mps2 if prev is not None else ego.accel_long_mps2
    prev_a = min(max(prev_a, lo), hi)
    if not math.isfinite(delta):
        delta = ego.road_wheel_angle_rad
    if not math.isfinite(accel):
        accel = lo
    rate = vp.max_road_wheel_rate_radps * dt_s
    delta = min(max(delta, ego.road_wheel_angle_rad - rate), ego.road_wheel_angle_rad + rate)
    delta = min(max(delta, -lock), lock)
    if max_jerk_mps3 is not None:
        step = max_jerk_mps3 * dt_s
        accel = min(max(accel, prev_a - step), prev_a + step)
    return AppliedControl(float(delta), float(min(max(accel, lo), hi)))


def brake_in_lane(ego: EgoState, prev: AppliedControl | None, corridor: Corridor | None,
                  vp: VehicleParams, dt_s: float, max_jerk_mps3: float,
                  config: FallbackConfig = DEFAULT_FALLBACK) -> AppliedControl:
    """Brake at ``config.decel_mps2`` (jerk-limited) while steering onto the route."""
    delta = ego.road_wheel_angle_rad
    if corridor is not None:
        d = vp.rear_axle_to_centre_m
        rx = ego.x_m - d * math.cos(ego.heading_rad)
        ry = ego.y_m - d * math.sin(ego.heading_rad)
        pts: FloatArray = corridor.points
        k = int(np.argmin((pts[:, 0] - ego.x_m) ** 2 + (pts[:, 1] - ego.y_m) ** 2))
        look = max(config.min_lookahead_m, ego.speed_mps * config.lookahead_s)
        seg = np.hypot(*np.diff(pts[k:], axis=0).T)
        j = k + int(np.searchsorted(np.cumsum(seg), look)) if len(seg) else k
        tx, ty = pts[min(j, len(pts) - 1)]
        alpha = math.atan2(ty - ry, tx - rx) - ego.heading_rad
        alpha = math.atan2(math.sin(alpha), math.cos(alpha))
        dist = max(math.hypot(tx - rx, ty - ry), 1.0)
        delta = math.atan(2.0 * vp.wheelbase_m * math.sin(alpha) / dist)
    return clamp(delta, -config.decel_mps2, ego, prev, vp, dt_s, max_jerk_mps3)


def shifted_plan(plan: FloatArray | None, age_ticks: int, ego: EgoState,
                 prev: AppliedControl | None, vp: VehicleParams, dt_s: float,
                 max_jerk_mps3: float, config: FallbackConfig = DEFAULT_FALLBACK
                 ) -> AppliedControl | None:
    """The last good plan's input ``age_ticks`` steps on, clamped; None when too old."""
    if plan is None or age_ticks > config.max_plan_age_ticks or age_ticks >= len(plan):
        return None
    delta, accel = (float(v) for v in plan[age_ticks])
    return clamp(delta, accel, ego, prev, vp, dt_s, max_jerk_mps3)
