"""Polynomial basis for trajectories: projection of sampled paths onto Legendre coefficients.

A trajectory xy(t), t in [start_s, start_s + horizon_s], is written as
xy(t) = sum_k c_k P_k(u) with u = 2 (t - start_s) / horizon_s - 1 in [-1, 1] and P_k the
Legendre polynomials. Legendre rather than monomials because the basis matrix stays well
conditioned (see tests), so least squares is accurate at any degree we use.

Units: times in seconds, positions in metres, coefficients in metres. Past windows are
expressed by the caller with ``start_s = -past_s`` (times up to 0) or by shifting times.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from numpy.polynomial import legendre

FloatArray = npt.NDArray[np.float64]


def _finite(arr: FloatArray, name: str) -> None:
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (got NaN or inf)")


@dataclass(frozen=True, slots=True)
class PolynomialBasis:
    """Legendre basis of a given degree over a time window.

    Attributes:
        degree: highest polynomial degree (the basis has degree + 1 functions).
        horizon_s: window length in seconds.
        start_s: time of the window's start (u = -1); 0 for a future window.
    """

    degree: int
    horizon_s: float
    start_s: float = 0.0

    def __post_init__(self) -> None:
        if self.degree < 0:
            raise ValueError(f"PolynomialBasis.degree must be >= 0, got {self.degree}")
        if not (np.isfinite(self.horizon_s) and self.horizon_s > 0.0):
            raise ValueError(f"PolynomialBasis.horizon_s must be > 0, got {self.horizon_s}")
        if not np.isfinite(self.start_s):
            raise ValueError(f"PolynomialBasis.start_s must be finite, got {self.start_s}")

    @property
    def size(self) -> int:
        """Number of basis functions (degree + 1)."""
        return self.degree + 1

    def normalised_time(self, times: npt.ArrayLike) -> FloatArray:
        """Maps times [s] to u = 2 (t - start) / horizon - 1."""
        t = np.asarray(times, dtype=np.float64)
        return 2.0 * (t - self.start_s) / self.horizon_s - 1.0

    def matrix(self, times: npt.ArrayLike) -> FloatArray:
        """Basis matrix B with B[i, k] = P_k(u_i).

        Args:
            times: [T] sample times in seconds.

        Returns:
            [T, degree + 1] matrix.
        """
        t = np.asarray(times, dtype=np.float64)
        if t.ndim != 1:
            raise ValueError(f"times: expected shape [T], got {t.shape}")
        _finite(t, "times")
        return np.asarray(legendre.legvander(self.normalised_time(t), self.degree),
                          dtype=np.float64)  # [T, D]

    def project(self, times: npt.ArrayLike, xy: npt.ArrayLike) -> FloatArray:
        """Least-squares coefficients of a sampled trajectory.

        Args:
            times: [T] sample times in seconds, any spacing, T >= degree + 1 distinct values.
            xy: [T, 2] positions in metres.

        Returns:
            [degree + 1, 2] coefficients.
        """
        pts = np.asarray(xy, dtype=np.float64)
        basis = self.matrix(times)  # [T, D]
        if pts.shape != (basis.shape[0], 2):
            raise ValueError(f"xy: expected shape [{basis.shape[0]}, 2], got {pts.shape}")
        _finite(pts, "xy")
        return self._solve(basis, pts)

    def reconstruct(self, coeffs: npt.ArrayLike, times: npt.ArrayLike) -> FloatArray:
        """Positions [T, 2] of the trajectory with coefficients [degree + 1, 2] at times [T]."""
        c = self._check_coeffs(coeffs, batched=False)
        return self.matrix(times) @ c  # [T, 2]

    def derivative(self, coeffs: npt.ArrayLike, times: npt.ArrayLike,
                   order: int = 1) -> FloatArray:
        """Time derivative of the given order, [T, 2], in m/s^order."""
        if order < 0:
            raise ValueError(f"derivative order must be >= 0, got {order}")
        c = self._check_coeffs(coeffs, batched=False)
        # d/dt = (2 / horizon) d/du, once per order.
        dc = legendre.legder(c, m=order, axis=0) * (2.0 / self.horizon_s) ** order
        t = np.asarray(times, dtype=np.float64)
        _finite(t, "times")
        return np.asarray(legendre.legval(self.normalised_time(t), dc), dtype=np.float64).T

    def project_batch(self, times: npt.ArrayLike, xy: npt.ArrayLike) -> FloatArray:
        """Batched projection.

        Args:
            times: [T] shared sample times, or [B, T] per-sample times.
            xy: [B, T, 2] positions.

        Returns:
            [B, degree + 1, 2] coefficients.
        """
        pts = np.asarray(xy, dtype=np.float64)
        t = np.asarray(times, dtype=np.float64)
        if pts.ndim != 3 or pts.shape[2] != 2:
            raise ValueError(f"xy: expected shape [B, T, 2], got {pts.shape}")
        _finite(pts, "xy")
        n_batch, n_time = pts.shape[:2]
        if t.ndim == 1:
            basis = self.matrix(t)  # [T, D]
            if basis.shape[0] != n_time:
                raise ValueError(f"times has {basis.shape[0]} samples, xy has {n_time}")
            # One solve for all samples: the right-hand sides are the B*2 columns.
            rhs = pts.transpose(1, 0, 2).reshape(n_time, n_batch * 2)  # [T, B*2]
            sol = self._solve(basis, rhs)  # [D, B*2]
            return sol.reshape(self.size, n_batch, 2).transpose(1, 0, 2)
        if t.shape != (n_batch, n_time):
            raise ValueError(f"times: expected shape [{n_time}] or [{n_batch}, {n_time}],"
                             f" got {t.shape}")
        return np.stack([self._solve(self.matrix(t[b]), pts[b]) for b in range(n_batch)])

    def reconstruct_batch(self, coeffs: npt.ArrayLike, times: npt.ArrayLike) -> FloatArray:
        """Positions [B, T, 2] from coefficients [B, degree + 1, 2] at shared times [T]."""
        c = self._check_coeffs(coeffs, batched=True)
        return np.einsum("tk,bkj->btj", self.matrix(times), c)

    def _check_coeffs(self, coeffs: npt.ArrayLike, *, batched: bool) -> FloatArray:
        c = np.asarray(coeffs, dtype=np.float64)
        expected = (self.size, 2)
        if (c.shape[1:] if batched else c.shape) != expected or c.ndim != 2 + batched:
            lead = "B, " if batched else ""
            raise ValueError(f"coeffs: expected shape [{lead}{self.size}, 2], got {c.shape}")
        _finite(c, "coeffs")
        return c

    def _solve(self, basis: FloatArray, rhs: FloatArray) -> FloatArray:
        if basis.shape[0] < self.size:
            raise ValueError(f"need at least degree + 1 = {self.size} samples to project,"
                             f" got {basis.shape[0]}")
        sol, _, rank, _ = np.linalg.lstsq(basis, rhs, rcond=None)
        if rank < self.size:
            raise ValueError(f"sample times are degenerate: basis matrix has rank {rank} < "
                             f"{self.size} (too few distinct times)")
        return np.asarray(sol, dtype=np.float64)
