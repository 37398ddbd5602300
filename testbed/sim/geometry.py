"""Footprint geometry: oriented-box overlap and time-to-collision, vectorised over users.

Boxes are given by centre, heading, length and width (map frame). The overlap test is
the separating-axis theorem on the four box axes, exact for rectangles.
"""

from __future__ import annotations

import math

import numpy as np

from testbed.datatypes import FloatArray, WorldState

#: Time-to-collision search horizon.
TTC_HORIZON_S = 6.0


def boxes_overlap(cx: float, cy: float, heading: float, length: float, width: float,
                  xy: FloatArray, headings: FloatArray, lengths: FloatArray,
                  widths: FloatArray) -> np.ndarray:
    """Whether one box overlaps each of N boxes (separating-axis test).

    Args:
        cx, cy, heading, length, width: the first box.
        xy: [N, 2] centres; headings, lengths, widths: [N].  Leading dimensions of
            these arrays may be any shape [..., N] as long as they broadcast.

    Returns:
        bool array of the broadcast shape.
    """
    dx = xy[..., 0] - cx
    dy = xy[..., 1] - cy
    c0, s0 = np.cos(heading), np.sin(heading)
    c1, s1 = np.cos(headings), np.sin(headings)
    hl0, hw0 = 0.5 * length, 0.5 * width
    hl1, hw1 = 0.5 * lengths, 0.5 * widths
    # cos/sin of the relative heading give every projection of one box's axes on the other's
    cr = np.abs(c0 * c1 + s0 * s1)
    sr = np.abs(s0 * c1 - c0 * s1)
    # axes of box 0
    d_u0 = np.abs(dx * c0 + dy * s0)
    d_v0 = np.abs(-dx * s0 + dy * c0)
    sep = d_u0 > hl0 + hl1 * cr + hw1 * sr
    sep |= d_v0 > hw0 + hl1 * sr + hw1 * cr
    # axes of box 1
    d_u1 = np.abs(dx * c1 + dy * s1)
    d_v1 = np.abs(-dx * s1 + dy * c1)
    sep |= d_u1 > hl1 + hl0 * cr + hw0 * sr
    sep |= d_v1 > hw1 + hl0 * sr + hw0 * cr
    return ~sep


def box_corners(cx: float, cy: float, heading: float, length: float, width: float
                ) -> FloatArray:
    """[4, 2] corners, counter-clockwise from front-left."""
    c, s = np.cos(heading), np.sin(heading)
    hl, hw = 0.5 * length, 0.5 * width
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    rot = np.array([[c, -s], [s, c]])
    return np.asarray(local @ rot.T + np.array([cx, cy]), dtype=np.float64)


def time_to_collision(cx: float, cy: float, heading: float, speed: float, length: float,
                      width: float, xy: FloatArray, headings: FloatArray, speeds: FloatArray,
                      lengths: FloatArray, widths: FloatArray,
                      horizon_s: float = TTC_HORIZON_S) -> float:
    """Earliest time at which the ego's box and any other box overlap when every road
    user keeps its current velocity (speed along its heading).

    Exact, not sampled: with constant velocities and headings the other box moves
    relative to the ego by pure translation, so along each of the four separating axes
    the boxes overlap during one time interval; they collide during the intersection of
    the four (the separating-axis test for moving boxes).

    Returns 0.0 when already overlapping and ``inf`` when no overlap happens within
    ``horizon_s``.
    """
    if len(headings) == 0:
        return float("inf")
    c0, s0 = math.cos(heading), math.sin(heading)
    evx, evy = speed * c0, speed * s0
    # Bounding circles first (vectorised): only users whose circles can meet within the
    # horizon go on to the exact test, which is cheaper per user in plain Python.
    px = xy[:, 0] - cx
    py = xy[:, 1] - cy
    vx = speeds * np.cos(headings) - evx
    vy = speeds * np.sin(headings) - evy
    rsum = 0.5 * np.hypot(lengths, widths) + 0.5 * math.hypot(length, width)
    # A user so far away (or so fast) that these squares overflow float64 (|x| > 1e154 m,
    # a corrupt position) gets inf or NaN here and is no candidate: no warning for it.
    with np.errstate(over="ignore", invalid="ignore"):
        a = vx * vx + vy * vy
        b = px * vx + py * vy
        c = px * px + py * py - rsum * rsum
        disc = b * b - a * c
        reach_in_time = (b < 0) & (disc >= 0) & (-b - np.sqrt(np.maximum(disc, 0))
                                                 <= horizon_s * a)
    candidates = np.nonzero((c <= 0) | reach_in_time)[0]
    best = math.inf
    hl0, hw0 = 0.5 * length, 0.5 * width
    for j in candidates.tolist():
        c1, s1 = math.cos(headings[j]), math.sin(headings[j])
        hl1, hw1 = 0.5 * float(lengths[j]), 0.5 * float(widths[j])
        cr = abs(c0 * c1 + s0 * s1)
        sr = abs(s0 * c1 - c0 * s1)
        pxj, pyj, vxj, vyj = float(px[j]), float(py[j]), float(vx[j]), float(vy[j])
        t_in, t_out = 0.0, min(horizon_s, best)
        for ax, ay, reach in ((c0, s0, hl0 + hl1 * cr + hw1 * sr),
                              (-s0, c0, hw0 + hl1 * sr + hw1 * cr),
                              (c1, s1, hl1 + hl0 * cr + hw0 * sr),
                              (-s1, c1, hw1 + hl0 * sr + hw0 * cr)):
            d = pxj * ax + pyj * ay  # centre distance along the axis
            rate = vxj * ax + vyj * ay
            if abs(rate) < 1e-12:
                if abs(d) > reach:
                    t_in = math.inf  # separated along this axis for good
                    break
                continue
            t1, t2 = (-reach - d) / rate, (reach - d) / rate
            t_in = max(t_in, min(t1, t2))
            t_out = min(t_out, max(t1, t2))
            if t_in > t_out:
                break
        if t_in <= t_out:
            best = t_in
    return best


def world_ttc(world: WorldState) -> float:
    """The ego's time-to-collision with the nearest-in-time road user (``inf``: none
    within :data:`TTC_HORIZON_S`)."""
    e, o = world.ego, world.others
    return time_to_collision(e.x_m, e.y_m, e.heading_rad, e.speed_mps, e.length_m, e.width_m,
                             o.xy_m, o.heading_rad, o.speed_mps, o.length_m, o.width_m)


def collision_with(world: WorldState) -> str | None:
    """The id of a road user whose box overlaps the ego's, or None."""
    e, o = world.ego, world.others
    if len(o) == 0:
        return None
    # Only boxes whose bounding circles touch can overlap.
    reach = 0.5 * (np.hypot(o.length_m, o.width_m) + math.hypot(e.length_m, e.width_m))
    near = np.nonzero(np.hypot(o.xy_m[:, 0] - e.x_m, o.xy_m[:, 1] - e.y_m) <= reach)[0]
    if len(near) == 0:
        return None
    hit = boxes_overlap(e.x_m, e.y_m, e.heading_rad, e.length_m, e.width_m, o.xy_m[near],
                        o.heading_rad[near], o.length_m[near], o.width_m[near])
    idx = np.nonzero(hit)[0]
    return o.ids[int(near[idx[0]])] if len(idx) else None
