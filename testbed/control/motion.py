"""Predicted motion of the other road users for the control stack: their future
footprints (constant velocity, or constant turn rate and velocity along the CTRV arc of
``testbed.predict.odometry``). Numpy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from testbed.datatypes import FloatArray, RoadUsers, WorldState
from testbed.predict.odometry import ctrv_offsets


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
    """A motion model of the other road users (pluggable). A stateful one learns from
    each tick's users (``observe``, once per tick) and forgets at ``reset``."""

    def reset(self) -> None:
        """A new episode starts."""
        ...

    def observe(self, time_s: float, users: RoadUsers) -> None:
        """This tick's road users."""
        ...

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
    constant-velocity assumption, the same as the time-to-collision's). Stateless."""

    def reset(self) -> None:
        return None

    def observe(self, time_s: float, users: RoadUsers) -> None:
        return None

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
        fwd, left = ctrv_offsets(arc, angle)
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
