"""Footprint geometry: oriented-box overlap and time-to-collision, vectorised over users.

Boxes are given by centre, heading, length and width (map frame). The overlap test is
the separating-axis theorem on the four box axes, exact for rectangles.
"""

from __future__ import annotations

import numpy as np

from testbed.datatypes import FloatArray

#: Time-to-collision search horizon and resolution.
TTC_HORIZON_S = 6.0
TTC_STEP_S = 0.1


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
                      horizon_s: float = TTC_HORIZON_S, step_s: float = TTC_STEP_S
                      ) -> float:
    """Earliest time at which the ego's box and any other box overlap when every road
    user keeps its current velocity (speed along its heading).

    Returns 0.0 when already overlapping and ``inf`` when no overlap happens within
    ``horizon_s``. Resolution is ``step_s``: a contact is reported at the first sampled
    time that shows overlap.
    """
    n = len(headings)
    if n == 0:
        return float("inf")
    vx0, vy0 = speed * np.cos(heading), speed * np.sin(heading)
    rvx = speeds * np.cos(headings) - vx0
    rvy = speeds * np.sin(headings) - vy0
    px = xy[:, 0] - cx
    py = xy[:, 1] - cy
    # Bounding circles give the earliest possible contact; users that cannot touch
    # within the horizon are dropped before the exact test.
    rsum = 0.5 * np.hypot(lengths, widths) + 0.5 * float(np.hypot(length, width))
    a = rvx * rvx + rvy * rvy
    b = px * rvx + py * rvy
    c = px * px + py * py - rsum * rsum
    disc = b * b - a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        t_in = np.where(c <= 0, 0.0, (-b - np.sqrt(np.maximum(disc, 0.0))) / a)
    possible = (c <= 0) | ((disc >= 0) & (b < 0) & (a > 0) & (t_in <= horizon_s))
    if not possible.any():
        return float("inf")
    idx = np.nonzero(possible)[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_out = np.where(a[idx] > 0, (-b[idx] + np.sqrt(np.maximum(disc[idx], 0.0))) / a[idx],
                         np.inf)
    t0 = float(np.floor(max(0.0, float(t_in[idx].min())) / step_s) * step_s)
    # Boxes can only touch while their bounding circles overlap: sample [t_in, t_out].
    t1 = min(horizon_s, float(t_out.max()))
    times = np.arange(t0, t1 + step_s + 1e-9, step_s)[:, None]  # [T, 1]
    times = times[times[:, 0] <= horizon_s + 1e-9]
    ego_x = cx + vx0 * times
    ego_y = cy + vy0 * times
    others = np.stack([xy[idx, 0] + (rvx[idx] + vx0) * times,
                       xy[idx, 1] + (rvy[idx] + vy0) * times], axis=-1)  # [T, M, 2]
    # Shift both into the ego's moving frame origin per sample time.
    rel = others - np.stack([ego_x, ego_y], axis=-1)
    hit = boxes_overlap(0.0, 0.0, heading, length, width, rel, headings[idx],
                        lengths[idx], widths[idx])  # [T, M]
    rows = np.nonzero(hit.any(axis=1))[0]
    if len(rows) == 0:
        return float("inf")
    return float(times[rows[0], 0])
