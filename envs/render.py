"""``render_mode="rgb_array"``: a top-down view centred on the ego, north up.

The road surface is the route's drivable area, other road users are blue boxes, the ego
is orange (red after a collision) and its route ahead a dark line. OpenCV, one
``fillPoly`` per kind of shape (its cost is call overhead, not pixels).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt

from testbed.datatypes import WorldState
from testbed.sim.geometry import box_corners
from testbed.sim.route import EgoRoute

VIEW_PX = 256
METRES_PER_PX = 0.4


class TopDown:
    """Draws world states of one route (the road surface is prepared once)."""

    def __init__(self, route: EgoRoute, size_px: int = VIEW_PX,
                 metres_per_px: float = METRES_PER_PX) -> None:
        self.route, self.size_px, self.mpp = route, size_px, metres_per_px
        area = route.drivable.context if hasattr(route.drivable, "context") else route.drivable
        geoms = getattr(area, "geoms", [area])
        self._outer = [np.asarray(g.exterior.coords, np.float64) for g in geoms]
        self._holes = [np.asarray(h.coords, np.float64) for g in geoms for h in g.interiors]
        self._route = np.asarray(route.path.points, np.float64)

    def _px(self, xy: npt.NDArray[np.float64], cx: float, cy: float) -> npt.NDArray[np.int32]:
        half = self.size_px / 2.0
        u = half + (xy[..., 0] - cx) / self.mpp
        v = half - (xy[..., 1] - cy) / self.mpp
        return np.round(np.stack([u, v], axis=-1)).astype(np.int32)

    def render(self, world: WorldState, crashed: bool = False) -> npt.NDArray[np.uint8]:
        """[size, size, 3] uint8 RGB."""
        img = np.full((self.size_px, self.size_px, 3), (92, 140, 80), np.uint8)
        e = world.ego
        cx, cy = e.x_m, e.y_m
        cv2.fillPoly(img, [self._px(p, cx, cy) for p in self._outer], (170, 170, 170))
        if self._holes:
            cv2.fillPoly(img, [self._px(p, cx, cy) for p in self._holes], (92, 140, 80))
        cv2.polylines(img, [self._px(self._route, cx, cy)], False, (60, 60, 60), 1)
        o = world.others
        boxes = [self._px(box_corners(o.xy_m[j, 0], o.xy_m[j, 1], o.heading_rad[j],
                                      o.length_m[j], o.width_m[j]), cx, cy)
                 for j in range(len(o)) if math.isfinite(float(o.xy_m[j, 0]))]
        if boxes:
            cv2.fillPoly(img, boxes, (60, 100, 200))
        ego = self._px(box_corners(e.x_m, e.y_m, e.heading_rad, e.length_m, e.width_m), cx, cy)
        cv2.fillPoly(img, [ego], (220, 40, 40) if crashed else (240, 163, 10))
        return img
