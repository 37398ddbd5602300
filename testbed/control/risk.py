"""Risk monitor: how likely the driver's predicted trajectory, and the driver's current
input held, run into another road user's predicted footprint within the horizon."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from testbed.control.motion import (
    ConstantTurnRate,
    UserForecast,
    UserMotion,
    ego_path_map,
    sanitise_users,
)
from testbed.datatypes import AppliedControl, FloatArray, Prediction, Risk, WorldState
from testbed.predict.odometry import DEFAULT_HORIZONS_S
from testbed.sim.dynamics import DEFAULT_VEHICLE, VehicleParams, bicycle_positions
from testbed.sim.geometry import boxes_overlap, time_to_collision

#: boxes_overlap broadcasts over its first box too (typed for scalars).
_overlap: Any = boxes_overlap

#: E||e|| of a 2-D isotropic Gaussian is sigma * sqrt(pi / 2): the per-axis spread that
#: matches an expected L2 error.
_L2_TO_SIGMA = 1.0 / math.sqrt(math.pi / 2.0)


@dataclass(frozen=True, slots=True)
class RiskConfig:
    """Settings of the risk monitor.

    Attributes:
        spread_samples: trajectories drawn around the chosen expert's mean when the
            prediction has no samples (fixed draws: the monitor is deterministic).
        range_m: road users farther than this from the ego are ignored.
        margin_m: added to each footprint's length and width.
        ttc_horizon_s: horizon of the constant-velocity time-to-collision.
        ignore_followers: leave out road users behind the ego going its way.
        standstill_mps, standstill_accel_mps2: below this speed, with the driver's
            acceleration at most this, the ego is standing and carries no risk of its own.
    """

    spread_samples: int = 64
    range_m: float = 80.0
    margin_m: float = 0.2
    ttc_horizon_s: float = 3.0
    ignore_followers: bool = True
    standstill_mps: float = 0.3
    standstill_accel_mps2: float = 0.05

    def __post_init__(self) -> None:
        if self.spread_samples < 1 or self.range_m <= 0 or self.margin_m < 0:
            raise ValueError("RiskConfig: spread_samples >= 1, range_m > 0, margin_m >= 0")
        if self.ttc_horizon_s <= 0:
            raise ValueError("RiskConfig.ttc_horizon_s must be > 0")


DEFAULT_RISK = RiskConfig()


def _finite_prediction(p: Prediction | None) -> bool:
    return p is not None and bool(np.isfinite(p.mean_xy).all() and np.isfinite(
        p.samples_xy).all() and np.isfinite(p.error_m).all() and (p.error_m >= 0).all())


def hold_rollout(world: WorldState, control: AppliedControl, horizons_s: FloatArray,
                 vp: VehicleParams = DEFAULT_VEHICLE) -> tuple[FloatArray, FloatArray]:
    """Map-frame ego box centres [H, 2] and headings [H] with ``control`` held."""
    times = horizons_s.tolist()
    steps = [t - t_prev for t, t_prev in zip(times, [0.0, *times[:-1]], strict=True)]
    xs, ys, hs = bicycle_positions(world.ego, control, steps, vp)
    return np.stack([np.array(xs), np.array(ys)], axis=-1), np.array(hs)


@dataclass
class RiskMonitor:
    """Estimates the collision probability and time-to-collision every tick (``assess``).

    Attributes:
        config: settings.
        motion: the road users' motion model (constant turn rate and velocity by default).
        vehicle: the ego's dynamics, for the held-input rollout.
    """

    config: RiskConfig = DEFAULT_RISK
    motion: UserMotion = field(default_factory=ConstantTurnRate)
    vehicle: VehicleParams = DEFAULT_VEHICLE
    _z: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        # Fixed standard-normal draws (one offset per trajectory, scaled per horizon by the
        # estimated error): the monitor gives the same answer for the same inputs.
        self._z = np.random.default_rng(0).standard_normal((self.config.spread_samples, 2))

    def forecast(self, world: WorldState, times_s: FloatArray) -> UserForecast:
        """The road users within range, forecast at ``times_s``."""
        others = world.others
        fc = self.motion.forecast(others, times_s)
        if len(fc) == 0:
            return fc
        e = world.ego
        d = np.hypot(fc.xy_m[:, 0, 0] - e.x_m, fc.xy_m[:, 0, 1] - e.y_m)
        keep = d <= self.config.range_m
        if self.config.ignore_followers:
            keep &= ~_followers(world, fc.xy_m[:, 0], fc.heading_rad[:, 0])
        near = np.nonzero(keep)[0]
        return UserForecast(tuple(fc.ids[i] for i in near.tolist()), fc.xy_m[near],
                            fc.heading_rad[near], fc.length_m[near], fc.width_m[near])

    def _overlaps(self, world: WorldState, fc: UserForecast, xy: FloatArray,
                  heading: FloatArray) -> np.ndarray:
        """[K, H, M] overlap of K ego trajectories ([K, H, 2], [K, H]) with the users."""
        m = self.config.margin_m
        e = world.ego
        return overlaps(xy, heading, e.length_m + m, e.width_m + m, fc.xy_m, fc.heading_rad,
                        fc.length_m + m, fc.width_m + m)

    def assess(self, world: WorldState, prediction: Prediction | None,
               control: AppliedControl) -> Risk:
        """The risk of the driver's predicted trajectory and of the held input.

        Args:
            world: this tick's world.
            prediction: the predictor's output at this tick (ego frame); None or non-finite
                means no usable prediction (confidence 0, the held input's risk stands in).
            control: what the driver's current input applies.
        """
        self.motion.observe(world.time_s, world.others)  # a stateful model sees every tick
        valid = _finite_prediction(prediction)
        e = world.ego
        if (e.speed_mps < self.config.standstill_mps
                and control.accel_mps2 <= self.config.standstill_accel_mps2):
            # A standing car held by its driver: whatever runs into it is not the driver's
            # doing, and no correction of the driver's input would avoid it.
            conf = _confidence(prediction, len(DEFAULT_HORIZONS_S)) if valid else 0.0
            return Risk(world.time_s, 0.0, 0.0, math.inf, math.inf, conf, "", 0, valid)
        horizons = (np.asarray(prediction.horizons_s) if prediction is not None
                    else DEFAULT_HORIZONS_S)
        fc = self.forecast(world, horizons)
        hold_xy, hold_heading = hold_rollout(world, control, horizons, self.vehicle)
        if len(fc) == 0:
            conf = _confidence(prediction, len(horizons)) if valid else 0.0
            return Risk(world.time_s, 0.0, 0.0, math.inf, math.inf, conf, "", 0, valid)
        hold_hits = self._overlaps(world, fc, hold_xy[None], hold_heading[None])[0]  # [H, M]
        hold_any = hold_hits.any(axis=1)
        hold_ttc = float(horizons[np.argmax(hold_any)]) if hold_any.any() else math.inf
        cv_ttc = self._cv_ttc(world)
        if not valid:
            p_hold = self._spread_probability(world, fc, hold_xy, hold_heading, horizons,
                                              None)[0]
            return Risk(world.time_s, p_hold, p_hold, min(cv_ttc, hold_ttc), hold_ttc, 0.0,
                        _worst(fc, hold_hits[None]), len(fc), False)
        assert prediction is not None
        sigma = prediction.best_error_m * _L2_TO_SIGMA  # [H]
        p_hold, _ = self._spread_probability(world, fc, hold_xy, hold_heading, horizons, sigma)
        best_xy, best_heading = ego_path_map(world, prediction.best_xy)
        mean_hits = self._overlaps(world, fc, best_xy[None], best_heading[None])[0]
        mean_any = mean_hits.any(axis=1)
        first = int(np.argmax(mean_any)) if mean_any.any() else len(horizons) - 1
        path_ttc = float(horizons[first]) if mean_any.any() else math.inf
        if len(prediction.samples_xy) > 0:
            xy, heading = ego_path_map(world, prediction.samples_xy)
            hits = self._overlaps(world, fc, xy, heading)
            p = float(hits.any(axis=(1, 2)).mean())
        else:
            p, hits = self._spread_probability(world, fc, best_xy, best_heading, horizons, sigma)
        trusted = ~np.asarray(prediction.uncertain[: first + 1])
        # A predicted conflict counts from when both the predicted path and the held
        # input have run into it (the later of the two first overlaps).
        return Risk(world.time_s, p, p_hold, min(cv_ttc, max(path_ttc, hold_ttc)), hold_ttc,
                    float(trusted.mean()), _worst(fc, hits), len(fc), True)

    def _spread_probability(self, world: WorldState, fc: UserForecast, xy: FloatArray,
                            heading: FloatArray, horizons: FloatArray,
                            sigma: FloatArray | None) -> tuple[float, np.ndarray]:
        if sigma is None:
            hits = self._overlaps(world, fc, xy[None], heading[None])
        else:
            spread = xy[None] + self._z[:, None, :] * sigma[None, :, None]  # [K, H, 2]
            hits = self._overlaps(world, fc, spread,
                                  np.broadcast_to(heading, spread.shape[:2]))
        return float(hits.any(axis=(1, 2)).mean()), hits

    def _cv_ttc(self, world: WorldState) -> float:
        _, xy, heading, speed, length, width = sanitise_users(world.others)
        if self.config.ignore_followers and len(xy):
            lead = ~_followers(world, xy, heading)
            xy, heading, speed = xy[lead], heading[lead], speed[lead]
            length, width = length[lead], width[lead]
        if len(xy) == 0:
            return math.inf
        e = world.ego
        return time_to_collision(e.x_m, e.y_m, e.heading_rad, e.speed_mps, e.length_m,
                                 e.width_m, xy, heading, speed, length, width,
                                 self.config.ttc_horizon_s)


def overlaps(xy: FloatArray, heading: FloatArray, length: float, width: float,
             users_xy: FloatArray, users_heading: FloatArray, users_length: FloatArray,
             users_width: FloatArray) -> np.ndarray:
    """[K, H, M]: whether the ego's box on each of K trajectories ([K, H, 2] centres,
    [K, H] headings) overlaps each of M road users' boxes ([M, H, 2], [M, H], [M], [M])
    at each of H horizons.

    Exactly the separating-axis test of every (k, h, m), computed only where it can be
    true: a (horizon, user) pair whose bounding circle stays clear of the box around all K
    ego positions at that horizon (widened by the ego's bounding circle) cannot overlap.
    """
    k, h = xy.shape[:2]
    out = np.zeros((k, h, len(users_xy)), dtype=bool)
    if len(users_xy) == 0:
        return out
    # half diagonals, a hair wider so that rounding never drops a touching pair
    r = 0.5 * math.hypot(length, width) + 1e-6
    r_users = 0.5 * np.hypot(users_length, users_width) + 1e-6  # [M]
    lo = xy.min(axis=0) - r  # [H, 2]
    hi = xy.max(axis=0) + r
    u = users_xy[:, :h]  # [M, H, 2]
    ru = r_users[:, None, None]
    near = ((u + ru >= lo[None]) & (u - ru <= hi[None])).all(axis=-1)  # [M, H]
    mi, hi_idx = np.nonzero(near)
    if len(mi) == 0:
        return out
    out[:, hi_idx, mi] = _overlap(xy[:, hi_idx, 0], xy[:, hi_idx, 1], heading[:, hi_idx],
                                  length, width, u[mi, hi_idx], users_heading[mi, hi_idx],
                                  users_length[mi], users_width[mi])
    return out


def _followers(world: WorldState, xy: FloatArray, heading: FloatArray) -> np.ndarray:
    """[M] road users behind the ego's rear going its way (within 45 degrees).

    Such a follower is the follower's to avoid: its constant-velocity forecast runs it
    into a braking ego that it will not hit, and nothing the ego's driver can be
    corrected into would help against it."""
    e = world.ego
    behind = ((xy[:, 0] - e.x_m) * math.cos(e.heading_rad)
              + (xy[:, 1] - e.y_m) * math.sin(e.heading_rad)) < -0.5 * e.length_m
    dh = np.angle(np.exp(1j * (heading - e.heading_rad)))
    return np.asarray(behind & (np.abs(dh) < math.pi / 4))


def _confidence(prediction: Prediction | None, n: int) -> float:
    if prediction is None:
        return 0.0
    return float((~np.asarray(prediction.uncertain[:n])).mean())


def _worst(fc: UserForecast, hits: np.ndarray) -> str:
    counts = hits.any(axis=1).sum(axis=0)  # [M]
    return fc.ids[int(np.argmax(counts))] if counts.max(initial=0) > 0 else ""
