"""Vectorised near-plane clipping and projection of many polygons and segments at once.

A polygon that crosses the plane behind a pinhole camera projects to nonsense (its far
vertices flip sides and blow up), so every polygon is clipped against the near plane
z = ``near`` in camera coordinates before it is projected. The clipping is
Sutherland-Hodgman against that one plane, done for all polygons (of all cameras) in a
few numpy operations: each edge (v_i, v_i+1) emits v_i if it is in front, and the
crossing point if the edge crosses the plane; boolean indexing keeps the emitted points
in order.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from testbed.datatypes import FloatArray

IntArray = npt.NDArray[np.int64]
#: Fixed-point fraction bits handed to OpenCV's drawing functions (sub-pixel accuracy).
SHIFT = 3
_SCALE = float(1 << SHIFT)


def ring_successors(lengths: IntArray) -> IntArray:
    """Index of each vertex's successor when rings of ``lengths`` are concatenated.

    >>> ring_successors(np.array([3, 2])).tolist()
    [1, 2, 0, 4, 3]
    """
    n = int(lengths.sum())
    nxt = np.arange(1, n + 1)
    ends = np.cumsum(lengths) - 1
    nxt[ends] = ends - lengths + 1
    return nxt


def clip_polygons(pts: FloatArray, ids: IntArray, nxt: IntArray, near: float
                  ) -> tuple[FloatArray, IntArray]:
    """Clip concatenated polygons to the half-space z >= near.

    Args:
        pts: [N, 3] camera-frame vertices of all polygons, polygon after polygon.
        ids: [N] polygon id of each vertex (non-decreasing).
        nxt: [N] index of each vertex's successor in its ring.
        near: the near plane's distance.

    Returns:
        ([M, 3] clipped vertices, [M] their polygon ids), polygon after polygon; a polygon
        wholly behind the plane has no vertices left.
    """
    z = pts[:, 2]
    inside = z >= near
    cross = inside != inside[nxt]
    ce = cross.nonzero()[0]
    p, q = pts[ce], pts[nxt[ce]]
    t = (near - p[:, 2]) / (q[:, 2] - p[:, 2])
    hit = p + t[:, None] * (q - p)
    hit[:, 2] = near
    cand = np.empty((len(pts), 2, 3))  # [N, 2, 3]: the vertex, then the crossing
    cand[:, 0] = pts
    cand[ce, 1] = hit
    keep = np.stack([inside, cross], axis=1).ravel()  # [N * 2]
    return cand.reshape(-1, 3)[keep], np.repeat(ids, 2)[keep]


def clip_segments(a: FloatArray, b: FloatArray, near: float
                  ) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_]]:
    """Clip segments a->b ([S, 3] each, camera frame) to z >= near.

    Returns:
        (clipped a, clipped b, [S] mask of the segments with anything left in front).
    """
    za, zb = a[:, 2], b[:, 2]
    keep = (za >= near) | (zb >= near)
    denom = np.where(za == zb, 1.0, zb - za)
    t = np.clip((near - za) / denom, 0.0, 1.0)[:, None]
    cut = a + t * (b - a)
    a2 = np.where((za < near)[:, None], cut, a)
    b2 = np.where((zb < near)[:, None], cut, b)
    return a2, b2, keep


def to_pixels(pts_cam: FloatArray, f_px: float | FloatArray, cx_px: float, cy_px: float
              ) -> npt.NDArray[np.int32]:
    """Fixed-point pixel coordinates (``SHIFT`` fraction bits) of points with z > 0.

    Args:
        pts_cam: [..., 3] camera-frame points.
        f_px: focal length, a number or one per point ([...]).

    Returns:
        [..., 2] int32, for OpenCV calls made with ``shift=SHIFT``.
    """
    inv = 1.0 / pts_cam[..., 2:3]
    uv = pts_cam[..., :2] * inv
    uv *= np.asarray(f_px)[..., None] if np.ndim(f_px) else f_px
    uv += (cx_px, cy_px)
    # OpenCV's fixed-point maths overflows far out; a clipped polygon only needs to reach
    # well past the image border.
    np.clip(uv, -2e5, 2e5, out=uv)
    uv *= _SCALE
    return np.rint(uv, out=uv).astype(np.int32)


def split_rings(uv: npt.NDArray[np.int32], ids: IntArray, min_len: int = 3
                ) -> tuple[list[npt.NDArray[np.int32]], IntArray]:
    """Cut concatenated clipped vertices back into one array per polygon.

    Returns:
        (the polygons with at least ``min_len`` vertices, [P] their ids).
    """
    if len(ids) == 0:
        return [], np.zeros(0, np.int64)
    change = np.empty(len(ids), bool)
    change[0] = True
    np.not_equal(ids[1:], ids[:-1], out=change[1:])
    starts = change.nonzero()[0]
    ends = np.append(starts[1:], len(ids))
    good = ends - starts >= min_len
    rings = [uv[a:b] for a, b in zip(starts[good].tolist(), ends[good].tolist(), strict=True)]
    return rings, ids[starts[good]]
