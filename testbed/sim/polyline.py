"""Arc-length parameterised polylines: the centreline a driver follows."""

from __future__ import annotations

import math

import numpy as np

from testbed.datatypes import FloatArray


class Polyline:
    """A 2-D polyline with cumulative arc length.

    Args:
        points: [M, 2] vertices (consecutive duplicates are dropped).
    """

    def __init__(self, points: FloatArray) -> None:
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
            raise ValueError(f"a polyline needs [M>=2, 2] points, got {pts.shape}")
        keep = np.ones(len(pts), dtype=bool)
        keep[1:] = np.hypot(*(pts[1:] - pts[:-1]).T) > 1e-6
        pts = pts[keep]
        if len(pts) < 2:
            raise ValueError("a polyline needs two distinct points")
        seg = pts[1:] - pts[:-1]
        self.points = pts  # [M, 2]
        self.seg_len = np.hypot(seg[:, 0], seg[:, 1])  # [M-1]
        self.seg_dir = seg / self.seg_len[:, None]  # [M-1, 2]
        self.s = np.concatenate([[0.0], np.cumsum(self.seg_len)])  # [M]
        self.length = float(self.s[-1])

    def point_at(self, s: float) -> tuple[float, float]:
        s = min(max(s, 0.0), self.length)
        return (float(np.interp(s, self.s, self.points[:, 0])),
                float(np.interp(s, self.s, self.points[:, 1])))

    def heading_at(self, s: float) -> float:
        i = int(np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.seg_len) - 1))
        d = self.seg_dir[i]
        return math.atan2(d[1], d[0])

    def project(self, x: float, y: float, lo: int = 0, hi: int | None = None
                ) -> tuple[float, float, int]:
        """Nearest point on segments [lo, hi): (arc length s, signed lateral offset
        (left positive), segment index)."""
        hi = len(self.seg_len) if hi is None else min(hi, len(self.seg_len))
        lo = max(0, min(lo, hi - 1))
        a = self.points[lo:hi]
        d = self.seg_dir[lo:hi]
        rel_x = x - a[:, 0]
        rel_y = y - a[:, 1]
        t = np.clip(rel_x * d[:, 0] + rel_y * d[:, 1], 0.0, self.seg_len[lo:hi])
        ex = rel_x - t * d[:, 0]
        ey = rel_y - t * d[:, 1]
        dist2 = ex * ex + ey * ey
        k = int(np.argmin(dist2))
        lateral = float(d[k, 0] * ey[k] - d[k, 1] * ex[k])
        return float(self.s[lo + k] + t[k]), lateral, lo + k

    def curvature(self, spacing_m: float = 1.0) -> tuple[FloatArray, FloatArray]:
        """Unsigned curvature sampled every ``spacing_m``: (s [K], kappa [K])."""
        ss = np.arange(0.0, self.length + 1e-9, spacing_m)
        if len(ss) < 3:
            return ss, np.zeros_like(ss)
        xs = np.interp(ss, self.s, self.points[:, 0])
        ys = np.interp(ss, self.s, self.points[:, 1])
        heading = np.unwrap(np.arctan2(np.gradient(ys), np.gradient(xs)))
        kappa = np.abs(np.gradient(heading, ss))
        # Vertices of a lane shape turn sharply at a point; smooth over a car length so a
        # polyline corner reads as the arc it stands for.
        win = max(1, int(round(5.0 / spacing_m)))
        kernel = np.ones(win) / win
        return ss, np.convolve(kappa, kernel, mode="same")

    def project_many(self, xy: FloatArray, lo: int = 0, hi: int | None = None
                     ) -> tuple[FloatArray, FloatArray]:
        """Vectorised :meth:`project` of [P, 2] points onto segments [lo, hi):
        (s [P], signed lateral [P])."""
        hi = len(self.seg_len) if hi is None else min(hi, len(self.seg_len))
        lo = max(0, min(lo, hi - 1))
        a = self.points[lo:hi]  # [S, 2]
        d = self.seg_dir[lo:hi]
        rel_x = xy[:, None, 0] - a[None, :, 0]  # [P, S]
        rel_y = xy[:, None, 1] - a[None, :, 1]
        t = np.clip(rel_x * d[None, :, 0] + rel_y * d[None, :, 1], 0.0, self.seg_len[None, lo:hi])
        ex = rel_x - t * d[None, :, 0]
        ey = rel_y - t * d[None, :, 1]
        k = np.argmin(ex * ex + ey * ey, axis=1)  # [P]
        rows = np.arange(len(xy))
        lateral = d[k, 0] * ey[rows, k] - d[k, 1] * ex[rows, k]
        return self.s[lo + k] + t[rows, k], lateral
