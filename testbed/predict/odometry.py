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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from testbed.predict.basis import PolynomialBasis

FloatArray = npt.NDArray[np.float64]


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
