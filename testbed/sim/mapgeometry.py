"""What a camera can see of the map, independent of the simulator that produced it.

Each backend (SUMO's net file, highway-env's road network) builds one
:class:`MapGeometry` when the world is created; the camera renderer draws it with the
world state of each tick. Everything is in the map frame (x east, y north, metres), on the
ground plane z = 0 unless stated.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from testbed.datatypes import FloatArray


class MarkingKind(enum.StrEnum):
    SOLID = "solid"
    DASHED = "dashed"


@dataclass(frozen=True, slots=True)
class LaneMarking:
    """A painted line along a lane border.

    Attributes:
        xy_m: [N, 2] polyline.
        kind: solid or dashed.
        yellow: True for a yellow line (centre line where the convention has one).
    """

    xy_m: FloatArray
    kind: MarkingKind = MarkingKind.SOLID
    yellow: bool = False


@dataclass(frozen=True, slots=True)
class SignalHead:
    """One traffic-light head at a stop line.

    Attributes:
        tls_id: the controller's id (``TrafficSignal.id``).
        link_index: which character of the controller's state string it shows.
        xy_m: ground point under the head (usually beside the stop line, right of the lane).
        facing_rad: direction the lights face (towards approaching traffic).
        height_m: height of the head's centre above the ground.
    """

    tls_id: str
    link_index: int
    xy_m: tuple[float, float]
    facing_rad: float
    height_m: float = 3.0


@dataclass(frozen=True, slots=True)
class MapGeometry:
    """The drawable map.

    Attributes:
        road: asphalt polygons ([N, 2] each): lanes, junction areas. Filled even-odd in
            one pass, so they must not overlap (a ring inside another is a hole).
        markings: lane borders and centre lines.
        stop_lines: [2, 2] segments across the lanes that end at a junction.
        crosswalks: [4, 2] quadrilaterals (zebra stripes are drawn across them).
        curbs: [N, 2] polylines of the road's outer edges.
        signal_heads: traffic-light heads.
        sidewalks: pavement polygons beside the road ([N, 2] rings, filled even-odd, so a
            ring inside another is a hole); drawn under the road.
        give_way_lines: [2, 2] segments across lanes that yield, drawn dashed.
        bounds: (xmin, ymin, xmax, ymax) of everything above.
    """

    road: tuple[FloatArray, ...]
    markings: tuple[LaneMarking, ...] = ()
    stop_lines: tuple[FloatArray, ...] = ()
    crosswalks: tuple[FloatArray, ...] = ()
    curbs: tuple[FloatArray, ...] = ()
    signal_heads: tuple[SignalHead, ...] = ()
    sidewalks: tuple[FloatArray, ...] = ()
    give_way_lines: tuple[FloatArray, ...] = ()
    bounds: tuple[float, float, float, float] = field(init=False)

    def __post_init__(self) -> None:
        pts = [p for group in (self.road, self.stop_lines, self.crosswalks, self.curbs,
                                      self.sidewalks, self.give_way_lines)
               for p in group] + [m.xy_m for m in self.markings]
        for p in pts:
            if p.ndim != 2 or p.shape[1] != 2 or not np.all(np.isfinite(p)):
                raise ValueError(f"MapGeometry: expected finite [N, 2] arrays, got {p.shape}")
        if not pts:
            raise ValueError("MapGeometry: no road at all")
        allp = np.concatenate(pts)
        object.__setattr__(self, "bounds", (float(allp[:, 0].min()), float(allp[:, 1].min()),
                                            float(allp[:, 0].max()), float(allp[:, 1].max())))
