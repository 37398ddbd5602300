"""Drawing boxes into one camera image: culling, painter's order, lamps and shadows.

Occlusion is the painter's algorithm: objects far to near (by their farthest box
centre), the boxes of one object in order, back faces culled (the visible faces of a
convex box never overlap, so their order does not matter). Boxes wholly behind the near
plane, beyond the draw distance or outside the horizontal field of view are dropped
first. (Culling boxes hidden behind nearer ones was tried and dropped: from a camera
1.4 m up, the roofs of queued cars show over the ones in front, so it removed none in
the 70-user bench scene and cost 0.1-0.2 ms per camera.)
Lamps (discs) are drawn right after the faces of the box they sit on, if their face is
visible.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt

from testbed.datatypes import FloatArray
from testbed.sensors.camera import Pinhole
from testbed.sensors.lighting import U8Image
from testbed.sensors.objects import FACES, Boxes, Lamps
from testbed.sensors.projection import (
    SHIFT,
    clip_polygons,
    ring_successors,
    split_rings,
    to_pixels,
)


def paint_boxes(img: U8Image, cam: Pinhole, rot: FloatArray, centre: FloatArray,
                boxes: Boxes, corners: FloatArray, normals: FloatArray, colours: FloatArray,
                lamps: Lamps, near_m: float, far_m: float, line_type: int) -> None:
    """Draw ``boxes`` (and their lamps) into ``img`` as seen by ``cam`` at pose
    (``rot`` [3, 3] world-to-camera, ``centre`` [3]).

    Args:
        corners: [B, 8, 3] map-frame corners; normals: [B, 5, 3]; colours: [B, 5, 3] lit.
    """
    cc = (corners - centre) @ rot.T  # [B, 8, 3] camera frame
    x, z = cc[..., 0], cc[..., 2]
    zmin, zmax = z.min(1), z.max(1)
    tan_half = math.tan(math.radians(cam.mount.hfov_deg) / 2.0) * 1.02
    ahead = zmin > near_m
    out = ahead & (np.all(x > tan_half * z, axis=1) | np.all(x < -tan_half * z, axis=1))
    shown = np.flatnonzero((zmax > near_m) & (zmin < far_m) & ~out)
    if len(shown) == 0:
        return
    fcent = corners[shown][:, FACES].mean(axis=2)  # [n, 5, 3]
    facing = np.einsum("bfi,bfi->bf", centre - fcent, normals[shown]) > 0.0  # [n, 5]
    depth = np.hypot(*(boxes.xy_m[shown] - centre[:2]).T)
    obj_depth = np.zeros(int(boxes.owner.max()) + 1)
    np.maximum.at(obj_depth, boxes.owner[shown], depth)
    rank = np.lexsort((shown, -obj_depth[boxes.owner[shown]]))
    order, facing = shown[rank], facing[rank]
    bi, fi = np.nonzero(facing)
    bsel = order[bi]
    if len(bsel) == 0:
        return
    polys = cc[bsel[:, None], FACES[fi]].reshape(-1, 3)  # [F * 4, 3]
    ids = np.repeat(np.arange(len(bsel)), 4)
    pts, pid = clip_polygons(polys, ids, ring_successors(np.full(len(bsel), 4)), near_m)
    rings, rid = split_rings(to_pixels(pts, cam.f_px, cam.cx_px, cam.cy_px), pid)
    cols = colours[bsel[rid], fi[rid]].tolist()
    after = _lamps_after(cam, rot, centre, lamps, near_m, bsel[rid], shown, facing, order)
    if not after:
        for ring, col in zip(rings, cols, strict=True):
            cv2.fillConvexPoly(img, ring, col, line_type, SHIFT)
        return
    for i, (ring, col) in enumerate(zip(rings, cols, strict=True)):
        cv2.fillConvexPoly(img, ring, col, line_type, SHIFT)
        for c_px, r_px, lcol in after.get(i, ()):
            cv2.circle(img, c_px, r_px, lcol, -1, line_type, SHIFT)


def _lamps_after(cam: Pinhole, rot: FloatArray, centre: FloatArray, lamps: Lamps,
                 near_m: float, face_box: npt.NDArray[np.int64], shown: npt.NDArray[np.int64],
                 facing: npt.NDArray[np.bool_], order: npt.NDArray[np.int64]
                 ) -> dict[int, list[tuple[tuple[int, int], int, tuple[float, ...]]]]:
    """Lamps to draw after face i (the last drawn face of the lamp's box), keyed by i."""
    if len(lamps.box) == 0:
        return {}
    slot = np.full(int(max(order.max(), lamps.box.max())) + 1, -1)
    slot[order] = np.arange(len(order))
    s = slot[lamps.box]
    vis = s >= 0
    vis[vis] = facing[s[vis], lamps.face[vis]]
    pc = (lamps.xyz_m - centre) @ rot.T
    vis &= pc[:, 2] > near_m
    idx = np.flatnonzero(vis)
    if len(idx) == 0:
        return {}
    r_px = np.maximum(cam.f_px * lamps.radius_m[idx] / pc[idx, 2], lamps.min_radius_px[idx])
    idx, r_px = idx[r_px >= 0.3], r_px[r_px >= 0.3]
    last = np.full(len(slot), -1)
    last[face_box] = np.arange(len(face_box))  # the last face drawn of each box
    where = last[lamps.box[idx]]
    idx, r_px, where = idx[where >= 0], r_px[where >= 0], where[where >= 0]
    uv = to_pixels(pc[idx], cam.f_px, cam.cx_px, cam.cy_px).tolist()
    rs = np.rint(r_px * (1 << SHIFT)).astype(int).tolist()
    out: dict[int, list[tuple[tuple[int, int], int, tuple[float, ...]]]] = {}
    for w, q, rr, col in zip(where.tolist(), uv, rs, lamps.colour[idx].tolist(), strict=True):
        out.setdefault(w, []).append(((q[0], q[1]), rr, tuple(col)))
    return out


def paint_shadows(img: U8Image, cam: Pinhole, rot: FloatArray, centre: FloatArray,
                  corners: FloatArray, height_m: FloatArray, sun_dir: FloatArray,
                  near_m: float, darken: float = 0.55) -> None:
    """Darken the ground under the shadows that boxes (``corners`` [n, 8, 3]) cast."""
    if len(corners) == 0:
        return
    reach = (height_m / max(sun_dir[2], 1e-3) * math.hypot(sun_dir[0], sun_dir[1]))
    d = -sun_dir[:2] / max(math.hypot(sun_dir[0], sun_dir[1]), 1e-9)
    foot = corners[:, :4].copy()
    foot[..., 2] = 0.0
    tip = foot.copy()
    tip[..., :2] += reach[:, None, None] * d
    pts = (np.concatenate([foot, tip], 1) - centre) @ rot.T  # [n, 8, 3]
    ok = pts[..., 2].min(1) > near_m
    if not ok.any():
        return
    uv = to_pixels(pts[ok].reshape(-1, 3), cam.f_px, cam.cx_px, cam.cy_px).reshape(-1, 8, 2)
    mask = np.zeros(img.shape[:2], np.uint8)
    for p in uv:
        cv2.fillConvexPoly(mask, cv2.convexHull(p), 255, cv2.LINE_8, SHIFT)
    m = mask.astype(bool)
    img[m] = (img[m] * darken).astype(np.uint8)
