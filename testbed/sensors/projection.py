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
    z2 = z[nxt]
    cross = inside != inside[nxt]
    denom = np.where(cross, z2 - z, 1.0)
    t = np.where(cross, (near - z) / denom, 0.0)
    hit = pts + t[:, None] * (pts[nxt] - pts)
    hit[:, 2] = np.where(cross, near, hit[:, 2])
    cand = np.stack([pts, hit], axis=1)  # [N, 2, 3]: the vertex, then the crossing
    keep = np.stack([inside, cross], axis=1)  # [N, 2]
    return cand[keep], np.repeat(ids, 2)[keep.ravel()]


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


def to_pixels(pts_cam: FloatArray, f_px: float, cx_px: float, cy_px: float
              ) -> npt.NDArray[np.int32]:
    """Fixed-point pixel coordinates (``SHIFT`` fraction bits) of points with z > 0.

    Args:
        pts_cam: [..., 3] camera-frame points.

    Returns:
        [..., 2] int32, for OpenCV calls made with ``shift=SHIFT``.
    """
    inv = 1.0 / pts_cam[..., 2]
    uv = np.stack([pts_cam[..., 0] * inv * f_px + cx_px, pts_cam[..., 1] * inv * f_px + cy_px],
                  axis=-1)
    # OpenCV's fixed-point maths overflows far out; a clipped polygon only needs to reach
    # well past the image border.
    return np.rint(np.clip(uv, -2e5, 2e5) * _SCALE).astype(np.int32)


def split_rings(uv: npt.NDArray[np.int32], ids: IntArray, min_len: int = 3
                ) -> tuple[list[npt.NDArray[np.int32]], IntArray]:
    """Cut concatenated clipped vertices back into one array per polygon.

    Returns:
        (the polygons with at least ``min_len`` vertices, [P] their ids).
    """
    if len(ids) == 0:
        return [], np.zeros(0, np.int64)
    starts = np.flatnonzero(np.concatenate([[True], ids[1:] != ids[:-1]]))
    lengths = np.diff(np.append(starts, len(ids)))
    good = np.flatnonzero(lengths >= min_len)
    rings = [uv[starts[i]:starts[i] + lengths[i]] for i in good.tolist()]
    return rings, ids[starts[good]]
