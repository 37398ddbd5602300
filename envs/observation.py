"""The environments' observations: the sensor suite as a Dict space, or one flat vector.

Dict keys (float32 unless said):
- ``image_<camera>``: [H, W, 3] uint8 RGB of each camera (only with cameras on);
- ``can``: [5] steering-wheel angle (rad), gas, brake (0..1), wheel speed (m/s), valid;
- ``imu``: [5] yaw rate (rad/s), longitudinal and lateral acceleration (m/s^2), speed
  (m/s), valid;
- ``past_xy``: [N, 2] the ego's past positions in its own frame (x forward, y left, m),
  oldest first, ending at (0, 0); N covers the sensor suite's 3 s window, and the first
  ticks of an episode repeat their oldest position to fill it;
- ``route_ahead``: [K, 2] points of the ego's route every ``ROUTE_SPACING_M`` ahead of it,
  in the ego frame (the navigation's "where to go").

A lost frame (``valid`` 0) has its values set to 0 rather than NaN, and every value is
clipped into its bounds, so an observation is always inside its space. The flat variant
is ``can``, ``imu``, ``past_xy`` and ``route_ahead`` concatenated (no images).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from gymnasium import spaces

from testbed.datatypes import SensorFrame, WorldState
from testbed.scenario.sensors import CameraConfig
from testbed.sensors.suite import PAST_WINDOW_S
from testbed.sim.route import EgoRoute

ROUTE_POINTS = 10
ROUTE_SPACING_M = 5.0
_XY_M = 250.0
_CAN_LOW = np.array([-20.0, 0.0, 0.0, 0.0, 0.0], np.float32)
_CAN_HIGH = np.array([20.0, 1.0, 1.0, 60.0, 1.0], np.float32)
_IMU_LOW = np.array([-5.0, -30.0, -30.0, 0.0, 0.0], np.float32)
_IMU_HIGH = np.array([5.0, 30.0, 30.0, 60.0, 1.0], np.float32)
VECTOR_KEYS = ("can", "imu", "past_xy", "route_ahead")

Obs = dict[str, npt.NDArray[np.generic]]


def past_points(step_s: float) -> int:
    """Rows of ``past_xy``: the sensor suite's past window at this tick length."""
    return int(round(PAST_WINDOW_S / step_s)) + 1


def dict_space(step_s: float, camera: CameraConfig | None) -> spaces.Dict:
    """The Dict observation space (images only when ``camera`` is given)."""
    n = past_points(step_s)
    out: dict[str, spaces.Space[npt.NDArray[np.generic]]] = {}
    if camera is not None:
        for m in camera.mounts:
            out[f"image_{m.name}"] = spaces.Box(0, 255, (camera.height_px, camera.width_px, 3),
                                                np.uint8)
    out["can"] = spaces.Box(_CAN_LOW, _CAN_HIGH, dtype=np.float32)
    out["imu"] = spaces.Box(_IMU_LOW, _IMU_HIGH, dtype=np.float32)
    out["past_xy"] = spaces.Box(-_XY_M, _XY_M, (n, 2), np.float32)
    out["route_ahead"] = spaces.Box(-_XY_M, _XY_M, (ROUTE_POINTS, 2), np.float32)
    return spaces.Dict(out)


def flat_space(step_s: float) -> spaces.Box:
    """The flat vector space: the Dict's non-image parts, concatenated."""
    d = dict_space(step_s, None)
    lows = [np.asarray(d[k].low, np.float32).ravel() for k in VECTOR_KEYS]  # type: ignore[attr-defined]
    highs = [np.asarray(d[k].high, np.float32).ravel() for k in VECTOR_KEYS]  # type: ignore[attr-defined]
    return spaces.Box(np.concatenate(lows), np.concatenate(highs), dtype=np.float32)


def _vec(values: tuple[float, ...], valid: bool, low: npt.NDArray[np.float32],
         high: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    v = np.array([x if valid and math.isfinite(x) else 0.0 for x in values] + [float(valid)],
                 np.float32)
    return np.clip(v, low, high)


def observe(frame: SensorFrame, world: WorldState, route: EgoRoute, s_m: float,
            step_s: float, camera: CameraConfig | None) -> Obs:
    """The Dict observation of one sensor frame (``s_m``: the ego's arc length)."""
    obs: Obs = {}
    if camera is not None:
        images = frame.images or {}
        for m in camera.mounts:
            img = images.get(m.name)
            obs[f"image_{m.name}"] = (np.ascontiguousarray(img, np.uint8) if img is not None
                                      else np.zeros((camera.height_px, camera.width_px, 3),
                                                    np.uint8))
    c, i = frame.can, frame.imu
    obs["can"] = _vec((c.steering_wheel_angle_rad, c.gas, c.brake, c.wheel_speed_mps),
                      c.valid, _CAN_LOW, _CAN_HIGH)
    obs["imu"] = _vec((i.yaw_rate_radps, i.accel_long_mps2, i.accel_lat_mps2, i.speed_mps),
                      i.valid, _IMU_LOW, _IMU_HIGH)
    obs["past_xy"] = fit_past(frame.past_xy_ego, past_points(step_s))
    obs["route_ahead"] = route_ahead(world, route, s_m)
    return obs


def fit_past(past_xy: npt.NDArray[np.float64], rows: int) -> npt.NDArray[np.float32]:
    """[rows, 2] of the past positions: the oldest repeated to fill, or the newest kept."""
    xy = np.asarray(past_xy, np.float64)[-rows:]
    if len(xy) < rows:
        xy = np.concatenate([np.repeat(xy[:1], rows - len(xy), axis=0), xy])
    return np.clip(xy, -_XY_M, _XY_M).astype(np.float32)


def route_ahead(world: WorldState, route: EgoRoute, s_m: float) -> npt.NDArray[np.float32]:
    """[K, 2] route points ahead of ``s_m`` in the ego frame."""
    ego = world.ego
    pts = np.array([route.path.point_at(min(s_m + k * ROUTE_SPACING_M, route.path.length))
                    for k in range(1, ROUTE_POINTS + 1)], np.float64)
    dx, dy = pts[:, 0] - ego.x_m, pts[:, 1] - ego.y_m
    ch, sh = math.cos(ego.heading_rad), math.sin(ego.heading_rad)
    xy = np.stack([ch * dx + sh * dy, -sh * dx + ch * dy], axis=1)
    return np.clip(xy, -_XY_M, _XY_M).astype(np.float32)


def flatten(obs: Obs) -> npt.NDArray[np.float32]:
    """The flat vector of a Dict observation."""
    return np.concatenate([np.asarray(obs[k], np.float32).ravel() for k in VECTOR_KEYS])
