"""Ego vehicle dynamics: a kinematic bicycle and the pedal-to-acceleration powertrain.

The bicycle is referenced at the rear axle (path curvature = tan(delta) / wheelbase) and
integrated exactly for constant steering and acceleration over a tick: the rear axle
moves on a circular arc whose length follows the speed profile. So 2 s at 20 m/s is
exactly 40 m and a constant steering angle gives exactly the circle of radius
L / tan(delta).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from testbed.datatypes import AppliedControl, DriverInput, EgoState


@dataclass(frozen=True, slots=True)
class VehicleParams:
    """A mid-size passenger car.

    Attributes:
        wheelbase_m: ~2.7 m, typical passenger car (DRIVERS.md).
        rear_overhang_m: rear bumper to rear axle.
        steering_ratio: hand wheel to road wheel, ~14-16:1 typical (DRIVERS.md).
        max_road_wheel_angle_rad: mechanical lock, about 35 degrees.
        max_road_wheel_rate_radps: road-wheel slew limit of the steering system.
        max_drive_accel_mps2: acceleration at full throttle, low speed.
        drive_power_w, mass_kg: cap full-throttle acceleration at P / (m v).
        max_brake_decel_mps2: deceleration at full brake pedal, dry asphalt
            (~7-8 m/s^2 emergency braking, DRIVERS.md; tyre limit ~9).
        rolling_resistance_mps2, drag_coeff_per_m: coasting losses: c_r g and
            0.5 rho Cd A / m.
    """

    length_m: float = 4.6
    width_m: float = 1.85
    wheelbase_m: float = 2.7
    rear_overhang_m: float = 0.95
    steering_ratio: float = 15.0
    max_road_wheel_angle_rad: float = 0.61
    max_road_wheel_rate_radps: float = 0.8
    max_drive_accel_mps2: float = 3.5
    drive_power_w: float = 90_000.0
    mass_kg: float = 1500.0
    max_brake_decel_mps2: float = 9.0
    rolling_resistance_mps2: float = 0.12
    drag_coeff_per_m: float = 0.0004

    @property
    def rear_axle_to_centre_m(self) -> float:
        return self.length_m / 2.0 - self.rear_overhang_m

    def max_accel_at(self, speed_mps: float) -> float:
        return min(self.max_drive_accel_mps2,
                   self.drive_power_w / (self.mass_kg * max(speed_mps, 1e-3)))

    def resistance_at(self, speed_mps: float) -> float:
        if speed_mps <= 0.0:
            return 0.0
        return self.rolling_resistance_mps2 + self.drag_coeff_per_m * speed_mps * speed_mps


DEFAULT_VEHICLE = VehicleParams()


def powertrain(inp: DriverInput, speed_mps: float, vp: VehicleParams = DEFAULT_VEHICLE
               ) -> AppliedControl:
    """What the car does with the driver's hands and feet (no co-pilot)."""
    accel = (inp.gas * vp.max_accel_at(speed_mps) - inp.brake * vp.max_brake_decel_mps2
             - vp.resistance_at(speed_mps))
    return AppliedControl(inp.steering_wheel_angle_rad / vp.steering_ratio, accel)


def pedals_for(accel_mps2: float, speed_mps: float, vp: VehicleParams = DEFAULT_VEHICLE
               ) -> tuple[float, float]:
    """The inverse of :func:`powertrain`: (gas, brake) that give this acceleration."""
    net = accel_mps2 + vp.resistance_at(speed_mps)
    if net >= 0.0:
        return min(net / vp.max_accel_at(speed_mps), 1.0), 0.0
    return 0.0, min(-net / vp.max_brake_decel_mps2, 1.0)


def _wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


def _advance(x: float, y: float, h0: float, delta: float, v0: float, delta_cmd: float,
             a: float, dt: float, vp: VehicleParams
             ) -> tuple[float, float, float, float, float, float]:
    """One bicycle step from the centre pose: (x, y, unwrapped heading, road-wheel angle,
    speed, heading change). ``delta_cmd`` is already lock-limited."""
    max_step = vp.max_road_wheel_rate_radps * dt
    delta = delta + min(max(delta_cmd - delta, -max_step), max_step)
    if a < 0.0 and v0 + a * dt < 0.0:
        t_move = v0 / -a
        arc = 0.5 * v0 * t_move
        v1 = 0.0
    else:
        arc = v0 * dt + 0.5 * a * dt * dt
        v1 = v0 + a * dt
    kappa = math.tan(delta) / vp.wheelbase_m
    # Integrate the rear-axle point, which is what the bicycle's curvature refers to.
    d = vp.rear_axle_to_centre_m
    xr = x - d * math.cos(h0)
    yr = y - d * math.sin(h0)
    dh = kappa * arc
    if abs(dh) < 1e-9:
        xr += arc * math.cos(h0 + 0.5 * dh)
        yr += arc * math.sin(h0 + 0.5 * dh)
    else:
        xr += (math.sin(h0 + dh) - math.sin(h0)) / kappa
        yr -= (math.cos(h0 + dh) - math.cos(h0)) / kappa
    h1 = h0 + dh
    return xr + d * math.cos(h1), yr + d * math.sin(h1), h1, delta, v1, dh


def _lock(control: AppliedControl, vp: VehicleParams) -> float:
    return min(max(control.road_wheel_angle_rad, -vp.max_road_wheel_angle_rad),
               vp.max_road_wheel_angle_rad)


def step_bicycle(state: EgoState, control: AppliedControl, dt: float,
                 vp: VehicleParams = DEFAULT_VEHICLE) -> EgoState:
    """Advance the ego by ``dt`` under ``control`` (held constant over the tick).

    Steering is slew-rate and lock limited; speed never goes below zero (a car braking
    to a stop stays stopped instead of reversing).
    """
    v0 = state.speed_mps
    x, y, h1, delta, v1, dh = _advance(state.x_m, state.y_m, state.heading_rad,
                                       state.road_wheel_angle_rad, v0, _lock(control, vp),
                                       control.accel_mps2, dt, vp)
    yaw_rate = dh / dt
    return replace(
        state,
        x_m=x,
        y_m=y,
        heading_rad=_wrap(h1),
        speed_mps=v1,
        yaw_rate_radps=yaw_rate,
        accel_long_mps2=(v1 - v0) / dt,
        accel_lat_mps2=v1 * yaw_rate,
        road_wheel_angle_rad=delta,
        length_m=vp.length_m,
        width_m=vp.width_m,
    )


def bicycle_positions(state: EgoState, control: AppliedControl, steps_s: list[float],
                      vp: VehicleParams = DEFAULT_VEHICLE) -> tuple[list[float], list[float],
                                                                     list[float]]:
    """x, y and heading after each of the consecutive ``steps_s`` under ``control`` held:
    repeated :func:`step_bicycle` (bit for bit) without building a state per step (the
    risk monitor's held-input rollout runs it every tick)."""
    delta_cmd, a = _lock(control, vp), control.accel_mps2
    x, y, h, delta, v = (state.x_m, state.y_m, state.heading_rad, state.road_wheel_angle_rad,
                         state.speed_mps)
    xs, ys, hs = [], [], []
    for dt in steps_s:
        x, y, h1, delta, v, _ = _advance(x, y, h, delta, v, delta_cmd, a, dt, vp)
        h = _wrap(h1)
        xs.append(x)
        ys.append(y)
        hs.append(h)
    return xs, ys, hs
