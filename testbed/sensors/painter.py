"""Drawing boxes into the camera images: culling, painter's order, lamps and shadows.

Occlusion is the painter's algorithm: per camera, objects far to near (by their farthest
box centre), the boxes of one object in order, back faces culled (the visible faces of a
convex box never overlap, so their order does not matter). Boxes wholly behind the near
plane, beyond the draw distance or outside the horizontal field of view are dropped
first. (Culling boxes hidden behind nearer ones was tried and dropped: from a camera
1.4 m up, the roofs of queued cars show over the ones in front, so it removed none in
the 70-user bench scene and cost 0.1-0.2 ms per camera.)
Lamps (discs) are drawn right after the faces of the box they sit on, if their face is
visible.

Speed: everything up to the OpenCV calls is done for all boxes of all cameras in one
batch of numpy operations (the per-call overhead of numpy, not its arithmetic, is the
cost at these sizes); what is left per face is one ``fillConvexPoly`` call. The few faces
that cross the near plane (a car beside a side camera: about one a tick in the bench
scene) are clipped one by one in plain Python, with the arithmetic of ``clip_polygons``,
and skipped if wholly outside the image. Faces are not merged into ``fillPoly`` calls:
its rasteriser covers other pixels than ``fillConvexPoly``'s, so merging would change
the images.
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
    to_pixels,
)

IntArray = npt.NDArray[np.int64]
_all = np.logical_and.reduce
_SCALE = float(1 << SHIFT)
_LampDraw = tuple[tuple[int, int], int, tuple[float, ...]]


def paint_boxes(imgs: list[U8Image], cams: tuple[Pinhole, ...], rot: FloatArray,
                centre: FloatArray, boxes: Boxes, corners: FloatArray, normals: FloatArray,
                colours: FloatArray, lamps: Lamps, near_m: float, far_m: float,
                line_type: int) -> None:
    """Draw ``boxes`` (and their lamps) into ``imgs[k]`` as seen by ``cams[k]`` at pose
    (``rot[k]`` world-to-camera, ``centre[k]``).

    Args:
        rot: [K, 3, 3]; centre: [K, 3].
        corners: [B, 8, 3] map-frame corners; normals: [B, 5, 3]; colours: [B, 5, 3] lit.
    """
    n_box = len(corners)
    if n_box == 0:
        return
    k_cams = len(cams)
    cc = ((corners.reshape(-1, 3)[None] - centre[:, None]) @ rot.transpose(0, 2, 1)
          ).reshape(k_cams, n_box, 8, 3)
    x, z = cc[..., 0], cc[..., 2]
    zmin, zmax = np.minimum.reduce(z, 2), np.maximum.reduce(z, 2)  # [K, B]
    tan_half = np.array([math.tan(math.radians(c.mount.hfov_deg) / 2.0) * 1.02
                         for c in cams])[:, None, None]
    tz = tan_half * z
    out = (zmin > near_m) & (_all(x > tz, 2) | _all(x < -tz, 2))
    ks, bs = ((zmax > near_m) & (zmin < far_m) & ~out).nonzero()  # shown (camera, box)
    if len(ks) == 0:
        return
    fcent = np.add.reduce(corners[:, FACES], 2) / 4  # [B, 5, 3]: .mean(2), less overhead
    facing = np.einsum("kbfi,bfi->kbf", centre[:, None, None] - fcent, normals) > 0.0
    d = boxes.xy_m[None] - centre[:, None, :2]
    depth = np.hypot(d[..., 0], d[..., 1])  # [K, B]
    n_obj = int(boxes.owner.max()) + 1
    obj = ks * n_obj + boxes.owner[bs]
    obj_depth = np.zeros(len(cams) * n_obj)
    np.maximum.at(obj_depth, obj, depth[ks, bs])
    rank = np.lexsort((bs, -obj_depth[obj], ks))  # per camera: objects far to near
    ok, ob = ks[rank], bs[rank]
    si, fi = facing[ok, ob].nonzero()
    if len(si) == 0:
        return
    fk, fb = ok[si], ob[si]  # camera and box of each face to draw, in drawing order
    polys = cc[fk[:, None], fb[:, None], FACES[fi]]  # [F, 4, 3]
    f_face = np.array([c.f_px for c in cams])[fk]
    cx, cy = cams[0].cx_px, cams[0].cy_px
    # Faces reaching behind the near plane are few (a car beside a side camera): they are
    # clipped one by one, in plain Python, which is cheaper than numpy at that count.
    ci = (np.minimum.reduce(polys[..., 2], 1) < near_m).nonzero()[0].tolist()
    cut = polys[ci].tolist()
    behind = [i for i, p in zip(ci, cut, strict=True) if max(v[2] for v in p) < near_m]
    after = _lamps_after(cams, rot, centre, lamps, near_m, fk, fb, facing, n_box, behind)
    polys[ci, :, 2] = 1.0  # projected below, then replaced by their clipped rings
    rings = list(to_pixels(polys, f_face[:, None], cx, cy))
    if ci:
        nothing = np.zeros((0, 2), np.int32)  # fillConvexPoly draws nothing for it
        skip = set(behind)
        half_w, half_h = 0.5 * imgs[0].shape[1] + 2.0, 0.5 * imgs[0].shape[0] + 2.0
        for i, poly in zip(ci, cut, strict=True):
            f = float(f_face[i])
            # A face wholly outside the image (2 px margin) draws nothing: its vertices
            # all lie beyond one side plane of the frustum (the planes pass through the
            # camera centre, so this holds for its parts behind the near plane too).
            if i in skip or (i not in after and _outside(poly, f, half_w, half_h)):
                rings[i] = nothing
            else:
                rings[i] = _clipped_ring(poly, near_m, f, cx, cy)
    cols = colours[fb, fi].tolist()
    bounds = np.searchsorted(fk, np.arange(len(cams) + 1)).tolist()
    anchors = sorted(after)
    fill, circle = cv2.fillConvexPoly, cv2.circle
    j = 0
    for k, img in enumerate(imgs):
        a, b = bounds[k], bounds[k + 1]
        while a < b:  # the faces up to the next one with lamps after it, then its lamps
            lit = j < len(anchors) and anchors[j] < b
            stop = anchors[j] + 1 if lit else b
            for ring, col in zip(rings[a:stop], cols[a:stop], strict=True):
                fill(img, ring, col, line_type, SHIFT)
            if lit:
                for c_px, r_px, lcol in after[anchors[j]]:
                    circle(img, c_px, r_px, lcol, -1, line_type, SHIFT)
                j += 1
            a = stop


def _lamps_after(cams: tuple[Pinhole, ...], rot: FloatArray, centre: FloatArray, lamps: Lamps,
                 near_m: float, face_cam: IntArray, face_box: IntArray,
                 facing: npt.NDArray[np.bool_], n_box: int, behind: list[int]
                 ) -> dict[int, list[_LampDraw]]:
    """Lamps to draw after face i (the last drawn face of the lamp's box in its camera,
    not counting the faces ``behind`` the camera), keyed by i (an index into the faces of
    all cameras)."""
    if len(lamps.box) == 0 or len(face_box) == 0:
        return {}
    k_cams = len(cams)
    last = np.full(k_cams * n_box, -1)
    idx = np.arange(len(face_box))
    if behind:
        idx = np.delete(idx, behind)
    last[face_cam[idx] * n_box + face_box[idx]] = idx  # the last face of each box
    where = last.reshape(k_cams, n_box)[:, lamps.box]  # [K, L]
    vis = (where >= 0) & facing[:, lamps.box, lamps.face]
    pc = (lamps.xyz_m[None] - centre[:, None]) @ rot.transpose(0, 2, 1)  # [K, L, 3]
    vis &= pc[..., 2] > near_m
    lk, li = vis.nonzero()
    if len(lk) == 0:
        return {}
    f_px = np.array([c.f_px for c in cams])[lk]
    p = pc[lk, li]
    r_px = np.maximum(f_px * lamps.radius_m[li] / p[:, 2], lamps.min_radius_px[li])
    big = r_px >= 0.3
    lk, li, p, r_px, f_px = lk[big], li[big], p[big], r_px[big], f_px[big]
    uv = to_pixels(p, f_px, cams[0].cx_px, cams[0].cy_px).tolist()
    rs = np.rint(r_px * (1 << SHIFT)).astype(int).tolist()
    out: dict[int, list[_LampDraw]] = {}
    for w, q, rr, col in zip(where[lk, li].tolist(), uv, rs, lamps.colour[li].tolist(),
                             strict=True):
        out.setdefault(w, []).append(((q[0], q[1]), rr, tuple(col)))
    return out


def _outside(poly: list[list[float]], f_px: float, half_w: float, half_h: float) -> bool:
    """Whether camera-frame polygon ``poly`` lies beyond one side plane of the frustum of
    an image ``2 * half_w`` by ``2 * half_h`` pixels."""
    return (all(f_px * x > half_w * z for x, _, z in poly)
            or all(f_px * x < -half_w * z for x, _, z in poly)
            or all(f_px * y > half_h * z for _, y, z in poly)
            or all(f_px * y < -half_h * z for _, y, z in poly))


def _clipped_ring(poly: list[list[float]], near_m: float, f_px: float, cx_px: float,
                  cy_px: float) -> npt.NDArray[np.int32]:
    """One polygon clipped to z >= near and projected: the arithmetic of
    ``clip_polygons`` and ``to_pixels``, for a single polygon."""
    out = []
    n = len(poly)
    for j in range(n):
        p, q = poly[j], poly[(j + 1) % n]
        if p[2] >= near_m:
            out.append(p)
        if (p[2] >= near_m) != (q[2] >= near_m):
            t = (near_m - p[2]) / (q[2] - p[2])
            out.append([p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1]), near_m])
    ring = []
    for x, y, z in out:
        inv = 1.0 / z
        u = min(max(x * inv * f_px + cx_px, -2e5), 2e5)
        v = min(max(y * inv * f_px + cy_px, -2e5), 2e5)
        ring.append((round(u * _SCALE), round(v * _SCALE)))
    return np.array(ring, np.int32).reshape(-1, 2)


def paint_shadows(imgs: list[U8Image], cams: tuple[Pinhole, ...], rot: FloatArray,
                  centre: FloatArray, corners: FloatArray, height_m: FloatArray,
                  sun_dir: FloatArray, near_m: float, darken: float = 0.55) -> None:
    """Darken the ground under the shadows that boxes (``corners`` [n, 8, 3]) cast, in
    every camera (``rot`` [K, 3, 3], ``centre`` [K, 3])."""
    if len(corners) == 0:
        return
    reach = (height_m / max(sun_dir[2], 1e-3) * math.hypot(sun_dir[0], sun_dir[1]))
    d = -sun_dir[:2] / max(math.hypot(sun_dir[0], sun_dir[1]), 1e-9)
    foot = corners[:, :4].copy()
    foot[..., 2] = 0.0
    tip = foot.copy()
    tip[..., :2] += reach[:, None, None] * d
    ground = np.concatenate([foot, tip], 1)  # [n, 8, 3]
    pts = (ground[None] - centre[:, None, None]) @ rot.transpose(0, 2, 1)[:, None]  # [K,n,8,3]
    sk, si = (np.minimum.reduce(pts[..., 2], 2) > near_m).nonzero()
    if len(sk) == 0:
        return
    f_px = np.array([c.f_px for c in cams])[sk]
    uv = to_pixels(pts[sk, si], f_px[:, None], cams[0].cx_px, cams[0].cy_px)  # [S, 8, 2]
    bounds = np.searchsorted(sk, np.arange(len(cams) + 1)).tolist()
    hull, fill = cv2.convexHull, cv2.fillConvexPoly
    lut = (np.arange(256) * darken).astype(np.uint8)  # each count darkened, truncated
    for k, img in enumerate(imgs):
        a, b = bounds[k], bounds[k + 1]
        if a == b:
            continue
        mask = np.zeros(img.shape[:2], np.uint8)
        for p in uv[a:b]:
            fill(mask, hull(p), 255, cv2.LINE_8, SHIFT)
        cv2.copyTo(cv2.LUT(img, lut), mask, img)
