"""The drivable corridor of the ego's route: lateral bounds around the route's centreline.

Built once per episode: the centreline sampled every metre with, at each sample, the
distance to the drivable area's boundary (a symmetric, conservative half-width: on a
two-way road it is the distance to the nearer kerb or centre edge, at a junction it
widens with the junction's area). Per tick, each predicted ego position is matched to
its nearest sample, which gives one linear constraint lo <= n . p <= hi per step.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from testbed.datatypes import FloatArray


@dataclass(frozen=True, slots=True, eq=False)
class Corridor:
    """Centreline samples and half-widths.

    Attributes:
        points: [K, 2] centreline samples (map frame), K >= 2.
        heading_rad: [K] centreline heading at each sample.
        half_width_m: [K] distance from the centreline to the corridor's edge.
    """

    points: FloatArray
    heading_rad: FloatArray
    half_width_m: FloatArray
    _tree: Any = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        k = len(self.points)
        if (np.shape(self.points) != (k, 2) or k < 2 or np.shape(self.heading_rad) != (k,)
                or np.shape(self.half_width_m) != (k,)):
            raise ValueError("Corridor: points [K>=2, 2], heading_rad [K], half_width_m [K]")
        if not (np.all(np.isfinite(self.points)) and np.all(np.isfinite(self.half_width_m))
                and np.all(self.half_width_m > 0)):
            raise ValueError("Corridor: finite points and positive half-widths")
        # nearest-sample lookups per tick (a brute-force [N, K] search cost 0.5 ms)
        object.__setattr__(self, "_tree", cKDTree(self.points))

    @staticmethod
    def from_polyline(points: FloatArray, half_width_m: float | FloatArray,
                      spacing_m: float = 1.0) -> Corridor:
        """A corridor along a polyline [M, 2], resampled every ``spacing_m``."""
        pts = np.asarray(points, dtype=np.float64)
        seg = np.hypot(*np.diff(pts, axis=0).T)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        ss = np.arange(0.0, s[-1] + 1e-9, spacing_m)
        if len(ss) < 2:
            ss = np.array([0.0, s[-1]])
        xy = np.stack([np.interp(ss, s, pts[:, 0]), np.interp(ss, s, pts[:, 1])], axis=-1)
        d = np.gradient(xy, axis=0)
        heading = np.arctan2(d[:, 1], d[:, 0])
        hw = np.broadcast_to(np.asarray(half_width_m, dtype=np.float64), ss.shape)
        if hw.shape != ss.shape:
            hw = np.interp(ss, s, np.asarray(half_width_m, dtype=np.float64))
        return Corridor(xy, heading, np.array(hw, dtype=np.float64))

    @staticmethod
    def from_route(route: Any, spacing_m: float = 1.0, min_half_width_m: float = 1.5,
                   max_half_width_m: float = 12.0) -> Corridor:
        """From an ``EgoRoute`` (its ``path`` polyline and ``drivable`` shapely area)."""
        from shapely.geometry import Point

        base = Corridor.from_polyline(route.path.points, 1.0, spacing_m)
        area = getattr(route.drivable, "context", route.drivable)  # shapely prep() wraps it
        boundary = area.boundary
        hw = np.array([boundary.distance(Point(x, y)) for x, y in base.points.tolist()])
        return Corridor(base.points, base.heading_rad,
                        np.clip(hw, min_half_width_m, max_half_width_m))

    def constraints(self, centres: FloatArray, ego_half_width_m: float, margin_m: float = 0.1
                    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Linear lateral bounds for box centres [N, 2]: lo <= normal . centre <= hi.

        Returns:
            (normal [N, 2] (left of the centreline), lo [N], hi [N]).
        """
        _, k = self._tree.query(centres)
        h = self.heading_rad[k]
        normal = np.stack([-np.sin(h), np.cos(h)], axis=-1)
        mid = (normal * self.points[k]).sum(axis=-1)
        room = np.maximum(self.half_width_m[k] - ego_half_width_m - margin_m, 0.2)
        return normal, mid - room, mid + room
