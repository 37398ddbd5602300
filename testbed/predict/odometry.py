"""Odometry expert: constant turn rate and velocity (CTRV) extrapolation of the ego.

Everything is in the ego frame at prediction time (x forward, y left), SI units: speed in
m/s, yaw rate in rad/s (positive turns left), times in seconds after prediction time.

Closed form for a circle of radius v / w through the origin, tangent to +x:
    x(t) = v / w sin(w t),   y(t) = v / w (1 - cos(w t)),   heading(t) = w t.
It is evaluated as x = v t sinc(w t), y = v t sin(w t / 2) sinc(w t / 2) (sinc(a) = sin a / a),
which is the same function, exact and smooth through w = 0 (the straight line x = v t),
so there is no small-|w| branch to switch at and no division by w.

Non-finite inputs raise ValueError: a NaN speed from the sensors must not turn into a
silently NaN prediction downstream.

:class:`OdometryPredictor` is this expert alone as a whole predictor (with an estimated
error), the co-pilot's stand-in when no trained model is given. Numpy only: the control
stack imports this module without torch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from testbed.datatypes import FloatArray, Prediction, SensorFrame, WorldState
from testbed.predict.arbiter import UNCERTAIN_THRESHOLD_M
from testbed.predict.basis import PolynomialBasis


def _sinc(a: FloatArray) -> FloatArray:
    # numpy's sinc is the normalised sin(pi x) / (pi x); ours is sin(a) / a.
    return np.asarray(np.sinc(a / np.pi), dtype=np.float64)


def finite_1d(values: npt.ArrayLike, name: str) -> FloatArray:
    arr = np.array(values, dtype=np.float64, ndmin=1, copy=None)
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a scalar or shape [N], got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite (got NaN or inf)")
    return arr


def ctrv_positions(speed_mps: npt.ArrayLike, yaw_rate_radps: npt.ArrayLike,
                   times_s: npt.ArrayLike) -> FloatArray:
    """Ego-frame positions under constant speed and yaw rate.

    Args:
        speed_mps: scalar or [B] current speed (negative values reverse along the arc).
        yaw_rate_radps: scalar or [B] current yaw rate; broadcast against speed_mps.
        times_s: [T] times after prediction time.

    Returns:
        [B, T, 2] positions (x forward, y left) in metres; B = 1 for scalar inputs.

    Raises:
        ValueError: on non-finite inputs or shapes that do not broadcast.
    """
    v = finite_1d(speed_mps, "speed_mps")  # [B]
    w = finite_1d(yaw_rate_radps, "yaw_rate_radps")  # [B]
    t = finite_1d(times_s, "times_s")  # [T]
    if v.shape != w.shape:
        try:
            v, w = np.broadcast_arrays(v, w)
        except ValueError as exc:
            raise ValueError(f"speed_mps {v.shape} and yaw_rate_radps {w.shape} do not"
                             " broadcast") from exc
    return ctrv_arc(v, w, t)


def ctrv_offsets(arc: FloatArray, angle: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(forward, left) displacement in the start's frame after ``arc`` metres along a
    circle turning through ``angle`` radians (any equal shapes; exact through 0)."""
    half = 0.5 * angle
    return arc * _sinc(angle), arc * np.sin(half) * _sinc(half)


def ctrv_arc(v: FloatArray, w: FloatArray, t: FloatArray) -> FloatArray:
    """:func:`ctrv_positions` of checked inputs: finite float64 speeds ``v`` [B] and yaw
    rates ``w`` [B] of one shape, times ``t`` [T] (the online predictor calls it every
    tick with its horizons checked once)."""
    angle = np.multiply.outer(w, t)  # [B, T]
    arc = np.multiply.outer(v, t)  # [B, T] distance travelled along the arc
    half = 0.5 * angle
    out = np.empty((*angle.shape, 2))
    np.multiply(arc, _sinc(angle), out=out[..., 0])
    np.multiply(arc * np.sin(half), _sinc(half), out=out[..., 1])
    return out  # [B, T, 2]


def ctrv_headings(yaw_rate_radps: npt.ArrayLike, times_s: npt.ArrayLike) -> FloatArray:
    """Ego-frame headings [B, T] in radians (not wrapped) under a constant yaw rate."""
    w = finite_1d(yaw_rate_radps, "yaw_rate_radps")
    t = finite_1d(times_s, "times_s")
    return w[:, None] * t[None, :]


@dataclass(frozen=True, slots=True)
class OdometryExpert:
    """CTRV predictor expressed in the same coefficient space as the learned predictor.

    Attributes:
        basis: future-trajectory basis; its window is [0, horizon_s] after prediction time.
        samples: number of uniform samples used to project the CTRV path onto the basis.
    """

    basis: PolynomialBasis
    samples: int = 31

    def __post_init__(self) -> None:
        if self.samples < self.basis.size:
            raise ValueError(f"OdometryExpert.samples must be >= {self.basis.size},"
                             f" got {self.samples}")

    def predict(self, speed_mps: npt.ArrayLike,
                yaw_rate_radps: npt.ArrayLike) -> FloatArray:
        """Future-trajectory coefficients [B, degree + 1, 2] of the CTRV path."""
        times = self.basis.start_s + np.linspace(0.0, self.basis.horizon_s, self.samples)
        xy = ctrv_positions(speed_mps, yaw_rate_radps, times)  # [B, S, 2]
        return self.basis.project_batch(times, xy)


#: Default horizons: 0.1 s to 3 s in 0.1 s steps.
DEFAULT_HORIZONS_S = np.round(np.arange(1, 31) * 0.1, 10)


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
            mean_xy=ctrv_arc(np.array([float(speed)]), np.array([float(yaw_rate)]), t),
            samples_xy=np.zeros((0, len(t), 2)),
            error_m=err[None], chosen=np.zeros(len(t), np.int64),
            uncertain=err >= self.uncertain_threshold_m)
