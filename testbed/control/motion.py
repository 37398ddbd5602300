"""Predicted motion for the control stack: the ego's odometry stand-in prediction and the
other road users' future footprints.

Everything here is numpy only. The CTRV formula is the odometry expert's
(``testbed.predict.odometry``), restated because ``testbed.predict`` imports torch and the
control stack must not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from testbed.datatypes import FloatArray, Prediction, RoadUsers, SensorFrame, WorldState

#: The arbiter's threshold on the chosen expert's estimated error (the paper's 2.54 m,
#: ``testbed.predict.arbiter.UNCERTAIN_THRESHOLD_M``).
UNCERTAIN_THRESHOLD_M = 2.54

#: Default horizons: 0.1 s to 3 s in 0.1 s steps.
DEFAULT_HORIZONS_S = np.round(np.arange(1, 31) * 0.1, 10)


def ctrv_xy(speed_mps: float, yaw_rate_radps: float, times_s: FloatArray) -> FloatArray:
    """[T, 2] ego-frame positions under constant speed and yaw rate (exact through w = 0)."""
    angle = yaw_rate_radps * times_s
    arc = speed_mps * times_s
    x = arc * np.sinc(angle / np.pi)
    y = arc * np.sin(0.5 * angle) * np.sinc(0.5 * angle / np.pi)
    return np.stack([x, y], axis=-1)


@dataclass(frozen=True, slots=True)
class OdometryPredictor:
    """A stand-in for the online predictor: the odometry (CTRV) expert alone, with an
    estimated error that grows with the horizon: e0 + e1 t + e2 t^2 min(1, v / v_ref)
    metres. The quadratic term is what the driver's changes of speed and yaw rate add
    over the horizon; it fades below ``error_speed_ref_mps`` because a car creeping in a
    queue or standing at a stop line moves little within 3 s (without the fade, the
    spread of a standing car reaches into the car queued ahead of it and the gate
    intervenes for as long as the queue stands).

    Speed and yaw rate come from the IMU when its frame is valid, else from the CAN wheel
    speed (yaw rate 0), else from the world's ego state; each step down the chain
    multiplies the error estimate by ``degraded_factor``, so sensor faults lower the
    confidence.

    Attributes:
        horizons_s: [H] prediction horizons.
        error_coeffs: (e0, e1, e2) of the error estimate.
        degraded_factor: error multiplier per missing sensor.
        uncertain_threshold_m: the arbiter's threshold for ``uncertain``.
        error_speed_ref_mps: speed at and above which the quadratic term is full.
    """

    horizons_s: tuple[float, ...] = tuple(DEFAULT_HORIZONS_S.tolist())
    error_coeffs: tuple[float, float, float] = (0.05, 0.15, 0.12)
    degraded_factor: float = 2.0
    uncertain_threshold_m: float = UNCERTAIN_THRESHOLD_M
    error_speed_ref_mps: float = 5.0

    def __post_init__(self) -> None:
        if not self.error_speed_ref_mps > 0:
            raise ValueError("OdometryPredictor.error_speed_ref_mps must be > 0")
        h = np.asarray(self.horizons_s)
        if h.ndim != 1 or len(h) == 0 or h[0] <= 0 or np.any(np.diff(h) <= 0):
            raise ValueError("OdometryPredictor.horizons_s must be > 0 and increasing")
        if min(self.error_coeffs) < 0 or self.degraded_factor < 1.0:
            raise ValueError("OdometryPredictor: error coefficients >= 0, factor >= 1")

    def predict(self, world: WorldState, frame: SensorFrame | None = None) -> Prediction:
        """The ego's predicted future positions (ego frame) and their estimated error."""
        speed, yaw_rate, degraded = world.ego.speed_mps, world.ego.yaw_rate_radps, 0
        if frame is not None:
            imu, can = frame.imu, frame.can
            if imu.valid and math.isfinite(imu.speed_mps) and math.isfinite(imu.yaw_rate_radps):
                speed, yaw_rate = max(imu.speed_mps, 0.0), imu.yaw_rate_radps
            elif can.valid and math.isfinite(can.wheel_speed_mps):
                speed, yaw_rate, degraded = max(can.wheel_speed_mps, 0.0), 0.0, 1
            else:
                degraded = 2
        t = np.asarray(self.horizons_s)
        e0, e1, e2 = self.error_coeffs
        fade = min(1.0, speed / self.error_speed_ref_mps) if math.isfinite(speed) else 1.0
        err = (e0 + e1 * t + e2 * t * t * fade) * self.degraded_factor ** degraded
        return Prediction(
            time_s=world.time_s, horizons_s=t, experts=("odometry",),
            mean_xy=ctrv_xy(speed, yaw_rate, t)[None], samples_xy=np.zeros((0, len(t), 2)),
            error_m=err[None], chosen=np.zeros(len(t), np.int64),
            uncertain=err >= self.uncertain_threshold_m)


@dataclass(frozen=True, slots=True, eq=False)
class UserForecast:
    """Predicted footprints of the road users at the forecast times.

    Attributes:
        ids: length M.
        xy_m: [M, T, 2] box centres (map frame).
        heading_rad: [M, T] headings.
        length_m, width_m: [M] footprint boxes.
    """

    ids: tuple[str, ...]
    xy_m: FloatArray
    heading_rad: FloatArray
    length_m: FloatArray
    width_m: FloatArray

    def __len__(self) -> int:
        return len(self.ids)


class UserMotion(Protocol):
    """A motion model of the other road users (pluggable)."""

    def forecast(self, users: RoadUsers, times_s: FloatArray) -> UserForecast:
        """Footprints of ``users`` at ``times_s`` [T] seconds from now."""
        ...


def sanitise_users(users: RoadUsers) -> tuple[np.ndarray, FloatArray, FloatArray, FloatArray,
                                              FloatArray, FloatArray]:
    """The usable users and their cleaned state.

    A user without a finite (plausible) position cannot be placed and is left out. A user with a
    non-finite heading or speed is taken as standing still with a square footprint of
    its diagonal (it covers the box at any heading); a non-finite size becomes a truck's.

    Returns:
        (index [M] into users, xy [M, 2], heading [M], speed [M], length [M], width [M]).
    """
    # Beyond 1000 km is no position on any map (and squares overflow).
    keep = np.nonzero((np.isfinite(users.xy_m) & (np.abs(users.xy_m) < 1e6)).all(axis=1))[0]
    xy = users.xy_m[keep]
    heading = users.heading_rad[keep].copy()
    speed = users.speed_mps[keep].copy()
    length = users.length_m[keep].copy()
    width = users.width_m[keep].copy()
    bad_size = ~(np.isfinite(length) & np.isfinite(width) & (length > 0) & (width > 0))
    length[bad_size], width[bad_size] = 12.0, 2.6
    unknown = ~(np.isfinite(heading) & np.isfinite(speed))
    diag = np.hypot(length, width)
    heading[unknown], speed[unknown] = 0.0, 0.0
    length[unknown], width[unknown] = diag[unknown], diag[unknown]
    return keep, xy, heading, np.clip(speed, 0.0, 80.0), length, width


@dataclass(frozen=True, slots=True)
class ConstantVelocity:
    """Every road user keeps its speed along its current heading (the standard
    constant-velocity assumption, the same as the time-to-collision's)."""

    def forecast(self, users: RoadUsers, times_s: FloatArray) -> UserForecast:
        keep, xy, heading, speed, length, width = sanitise_users(users)
        t = np.asarray(times_s, dtype=np.float64)
        direction = np.stack([np.cos(heading), np.sin(heading)], axis=-1)  # [M, 2]
        future = xy[:, None, :] + (speed[:, None] * t[None, :])[..., None] * direction[:, None]
        return UserForecast(tuple(users.ids[i] for i in keep.tolist()), future,
                            np.repeat(heading[:, None], len(t), axis=1), length, width)


@dataclass
class ConstantTurnRate:
    """Every road user keeps its speed and its turn rate (constant turn rate and velocity,
    CTRV): the turn rate is its heading change over the last tick, so a car circulating
    in a roundabout or half-way through a turn is forecast along its curve, where the
    constant-velocity model sends it straight along the tangent into lanes it never
    takes. The total heading change over the forecast is capped at ``max_turn_rad``
    (a turn ends), the turn rate at ``max_yaw_rate_radps``; a user seen for the first
    time, or after a gap longer than ``max_gap_s``, gets turn rate 0.

    Stateful: :meth:`observe` takes each tick's road users (once per tick; further calls
    at the same time are ignored), :meth:`reset` starts a new episode.
    """

    max_yaw_rate_radps: float = 0.8
    max_turn_rad: float = math.pi / 2
    max_gap_s: float = 0.5
    _time: float | None = None
    _heading: dict[str, tuple[float, float]] = field(default_factory=dict)
    _yaw: dict[str, float] = field(default_factory=dict)

    def reset(self) -> None:
        self._time = None
        self._heading.clear()
        self._yaw.clear()

    def observe(self, time_s: float, users: RoadUsers) -> None:
        """Update the turn rates from this tick's headings."""
        if self._time is not None and time_s == self._time:
            return
        self._time = time_s
        yaw: dict[str, float] = {}
        seen: dict[str, tuple[float, float]] = {}
        for uid, h in zip(users.ids, users.heading_rad.tolist(), strict=True):
            if not math.isfinite(h):
                continue
            prev = self._heading.get(uid)
            if prev is not None and 0.0 < time_s - prev[0] <= self.max_gap_s:
                dh = math.remainder(h - prev[1], 2.0 * math.pi)
                w = dh / (time_s - prev[0])
                yaw[uid] = min(max(w, -self.max_yaw_rate_radps), self.max_yaw_rate_radps)
            seen[uid] = (time_s, h)
        self._heading, self._yaw = seen, yaw

    def forecast(self, users: RoadUsers, times_s: FloatArray) -> UserForecast:
        keep, xy, heading, speed, length, width = sanitise_users(users)
        t = np.asarray(times_s, dtype=np.float64)
        w = np.array([self._yaw.get(users.ids[i], 0.0) for i in keep.tolist()], np.float64)
        # Turn until the cap, then straight on: the turned angle saturates.
        angle = np.clip(w[:, None] * t[None, :], -self.max_turn_rad, self.max_turn_rad)
        t_turn = np.where(np.abs(w[:, None]) > 1e-9,
                          angle / np.where(np.abs(w) > 1e-9, w, 1.0)[:, None], t[None, :])
        arc = speed[:, None] * t_turn
        fwd = arc * np.sinc(angle / np.pi)
        left = arc * np.sin(0.5 * angle) * np.sinc(0.5 * angle / np.pi)
        rest = speed[:, None] * (t[None, :] - t_turn)  # straight on after the cap
        fwd = fwd + rest * np.cos(angle)
        left = left + rest * np.sin(angle)
        c, s = np.cos(heading)[:, None], np.sin(heading)[:, None]
        future = np.stack([xy[:, None, 0] + c * fwd - s * left,
                           xy[:, None, 1] + s * fwd + c * left], axis=-1)
        return UserForecast(tuple(users.ids[i] for i in keep.tolist()), future,
                            heading[:, None] + angle, length, width)


def ego_path_map(world: WorldState, xy_ego: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Ego-frame positions [..., H, 2] in the map frame, with headings from the path.

    Returns:
        (xy [..., H, 2], heading [..., H]); the heading of a step shorter than 1 cm is the
        previous step's (the ego's own at the first).
    """
    e = world.ego
    c, s = math.cos(e.heading_rad), math.sin(e.heading_rad)
    x = e.x_m + c * xy_ego[..., 0] - s * xy_ego[..., 1]
    y = e.y_m + s * xy_ego[..., 0] + c * xy_ego[..., 1]
    pts = np.stack([x, y], axis=-1)
    prev = np.concatenate([np.broadcast_to([e.x_m, e.y_m], pts[..., :1, :].shape),
                           pts[..., :-1, :]], axis=-2)
    d = pts - prev
    step = np.hypot(d[..., 0], d[..., 1])
    heading = np.arctan2(d[..., 1], d[..., 0])
    moving = step > 0.01
    # carry the last moving heading forward (ego's own heading before any movement)
    idx = np.where(moving, np.arange(step.shape[-1]), -1)
    idx = np.maximum.accumulate(idx, axis=-1)
    ext = np.concatenate([np.full((*heading.shape[:-1], 1), e.heading_rad), heading], axis=-1)
    heading = np.take_along_axis(ext, idx + 1, axis=-1)
    return pts, heading
