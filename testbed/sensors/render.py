"""The camera renderer: world state + map geometry -> one RGB image per camera (OpenCV).

Draw order per camera: sky and grass (a static layer), sidewalks, asphalt, paint (stop
lines, zebra stripes, give-way dashes), lane markings and curbs, at night the headlight
gain on all of these, low-sun shadows, then the 3-D boxes (road users, signal heads)
far to near (painter's algorithm; back faces culled, so the faces of one box never
overlap), each followed by its lamps; last rain streaks, lens drops and sun glare.

Speed: OpenCV's cost is per call, so the map is drawn with one ``fillPoly`` or
``polylines`` call per kind of shape and camera; every map vertex of every camera is
transformed and near-plane clipped in one batch of numpy operations (projection.py).
Boxes are drawn one convex face per call, only those within the draw distance and in
front of the camera.

The images are noise-free; sensor effects (noise, blur, JPEG, faults, frame rate) are
the camera rig's (rig.py).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt

from testbed.datatypes import FloatArray, WorldState
from testbed.sensors.camera import CameraConfig, Pinhole
from testbed.sensors.lighting import (
    Lighting,
    U8Image,
    background,
    glare_sprite,
    headlight_gain,
)
from testbed.sensors.objects import FACES, LAMP_COLOURS, Boxes, Scenery, concat, lamp_state
from testbed.sensors.projection import (
    SHIFT,
    clip_polygons,
    clip_segments,
    ring_successors,
    split_rings,
    to_pixels,
)
from testbed.sim.mapgeometry import MapGeometry, MarkingKind

NEAR_M = 0.3
DASH_M, GAP_M = 3.0, 6.0  # urban broken line (e.g. German RMS: 3 m line, 6 m gap)
_POLY_LAYERS = ("sidewalk", "asphalt", "paint")
_LINE_LAYERS = ("paint", "yellow", "curb")


def _dashes(xy: FloatArray) -> list[FloatArray]:
    seg = np.diff(xy, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
    starts = np.arange(GAP_M / 2, s[-1] - DASH_M / 2, DASH_M + GAP_M)
    a = np.stack([np.interp(starts, s, xy[:, i]) for i in (0, 1)], 1)
    b = np.stack([np.interp(np.minimum(starts + DASH_M, s[-1]), s, xy[:, i]) for i in (0, 1)],
                 1)
    return [np.stack([p, q]) for p, q in zip(a, b, strict=True)]


def _quad(seg: FloatArray, half: float) -> FloatArray:
    d = seg[1] - seg[0]
    n = np.array([-d[1], d[0]]) / max(float(np.hypot(*d)), 1e-9) * half
    return np.array([seg[0] + n, seg[1] + n, seg[1] - n, seg[0] - n])


def _zebra_stripes(q: FloatArray) -> list[FloatArray]:
    """Stripes 0.5 m wide, 0.5 m apart, along the traffic, across crossing quad ``q``."""
    width = float(np.hypot(*(q[3] - q[0])))
    out = []
    for k in range(int(width // 1.0)):
        s0, s1 = (k + 0.25) / width, (k + 0.75) / width
        out.append(np.array([q[0] + s0 * (q[3] - q[0]), q[1] + s0 * (q[2] - q[1]),
                             q[1] + s1 * (q[2] - q[1]), q[0] + s1 * (q[3] - q[0])]))
    return out


class _MapBatch:
    """Every map polygon and line segment as flat arrays, grouped by layer."""

    def __init__(self, geo: MapGeometry, n_cams: int) -> None:
        paint = [_quad(s, 0.2) for s in geo.stop_lines]
        for s in geo.give_way_lines:
            paint += [_quad(d, 0.15) for d in _dashes_fixed(s, 0.5, 0.5)]
        for q in geo.crosswalks:
            paint += _zebra_stripes(q)
        polys = [list(geo.sidewalks), list(geo.road), paint]
        self.poly_layer_start = np.cumsum([0] + [len(p) for p in polys])
        flat = [p for group in polys for p in group]
        self.n_polys = len(flat)
        lengths = np.array([len(p) for p in flat], dtype=np.int64)
        pts = np.concatenate(flat) if flat else np.zeros((0, 2))
        self.poly_pts = np.concatenate([pts, np.zeros((len(pts), 1))], 1)  # [P, 3]
        n = len(pts)
        ids = np.repeat(np.arange(self.n_polys), lengths)
        self.poly_ids = np.concatenate([ids + k * self.n_polys for k in range(n_cams)])
        nxt = ring_successors(lengths)
        self.poly_nxt = np.concatenate([nxt + k * n for k in range(n_cams)])
        white: list[FloatArray] = []
        yellow: list[FloatArray] = []
        for m in geo.markings:
            pieces = _dashes(m.xy_m) if m.kind == MarkingKind.DASHED else _pairs(m.xy_m)
            (yellow if m.yellow else white).extend(pieces)
        curbs = [p for c in geo.curbs for p in _pairs(c)]
        lines = [white, yellow, curbs]
        self.line_layer_start = np.cumsum([0] + [len(p) for p in lines])
        segs = np.array([s for group in lines for s in group]).reshape(-1, 2, 2)
        self.n_segs = len(segs)
        z = np.zeros((self.n_segs, 2, 1))
        self.seg = np.concatenate([segs, z], 2)  # [S, 2, 3]


def _pairs(xy: FloatArray) -> list[FloatArray]:
    return [xy[i:i + 2] for i in range(len(xy) - 1)]


def _dashes_fixed(seg: FloatArray, dash: float, gap: float) -> list[FloatArray]:
    length = float(np.hypot(*(seg[1] - seg[0])))
    d = (seg[1] - seg[0]) / max(length, 1e-9)
    return [np.stack([seg[0] + s * d, seg[0] + (s + dash) * d])
            for s in np.arange(0.0, length - dash + 1e-9, dash + gap)]


class Renderer:
    """Draws the images of all cameras of a rig.

    Args:
        geometry: the map.
        config: camera rig settings (sizes, mounts, draw distance).
        light: weather and lighting preset.
    """

    def __init__(self, geometry: MapGeometry, config: CameraConfig, light: Lighting) -> None:
        self.config = config
        self.light = light
        self.cams = tuple(Pinhole(m, config.width_px, config.height_px) for m in config.mounts)
        self._map = _MapBatch(geometry, len(self.cams))
        self._scenery = Scenery(geometry.signal_heads, light)
        self._bg = [background(c, light) for c in self.cams]
        self._gain = [headlight_gain(c, light) for c in self.cams] if light.night else []
        self._glare = glare_sprite(self.cams[0], light) if light.glare > 0 else None
        w = config.width_px
        self._line_px = max(1, round(w / 200))
        self._curb_px = max(1, round(w / 128))
        self._aa = cv2.LINE_AA if w >= 192 else cv2.LINE_8
        lt = light
        self._poly_colours = (lt.sidewalk, lt.asphalt, lt.paint)
        self._line_colours = (lt.paint, lt.yellow, lt.curb)
        drops = np.random.default_rng(7)  # lens drops: the same spots every frame
        self._drops: list[npt.NDArray[np.bool_]] = []
        if light.rain:
            for c in self.cams:
                m = np.zeros((c.height_px, c.width_px), np.uint8)
                for _ in range(7):
                    u, v = drops.uniform(0, c.width_px), drops.uniform(0, c.height_px)
                    r = drops.uniform(0.02, 0.05) * c.width_px
                    cv2.circle(m, (int(u), int(v)), max(1, int(r)), 255, -1)
                self._drops.append(m.astype(bool))

    def render(self, world: WorldState, rng: np.random.Generator | None = None
               ) -> dict[str, U8Image]:
        """The images of one tick: camera name -> [H, W, 3] uint8 RGB.

        Args:
            world: the world state (ego pose, road users, signal states).
            rng: for the rain streaks (their only randomness); None draws none.
        """
        e = world.ego
        poses = [c.pose(e.x_m, e.y_m, e.heading_rad) for c in self.cams]
        imgs = [bg.copy() for bg in self._bg]
        self._draw_map(imgs, poses)
        if self.light.night:
            for img, gain in zip(imgs, self._gain, strict=True):
                cv2.multiply(img, gain, dst=img, scale=1.0 / 128.0)
        self._draw_objects(imgs, poses, world)
        for k, img in enumerate(imgs):
            if self.light.rain:
                self._rain(img, k, rng)
            if self._glare is not None:
                self._add_glare(img, self.cams[k], poses[k][0])
        return {c.mount.name: img for c, img in zip(self.cams, imgs, strict=True)}

    # -- map -----------------------------------------------------------------------
    def _draw_map(self, imgs: list[U8Image], poses: list[tuple[FloatArray, FloatArray]]
                  ) -> None:
        mb = self._map
        rot = np.stack([p[0] for p in poses])  # [K, 3, 3]
        centre = np.stack([p[1] for p in poses])  # [K, 3]
        f = np.array([c.f_px for c in self.cams])
        cx, cy = self.cams[0].cx_px, self.cams[0].cy_px
        k_cams = len(self.cams)
        if mb.n_polys:
            cam = ((mb.poly_pts[None] - centre[:, None]) @ rot.transpose(0, 2, 1)).reshape(-1, 3)
            pts, ids = clip_polygons(cam, mb.poly_ids, mb.poly_nxt, NEAR_M)
            fk = f[ids // mb.n_polys]
            uv = _pixels(pts, fk, cx, cy)
            rings, rid = split_rings(uv, ids)
            for k in range(k_cams):
                bounds = np.searchsorted(rid, k * mb.n_polys + mb.poly_layer_start)
                for layer in range(len(_POLY_LAYERS)):
                    a, b = bounds[layer], bounds[layer + 1]
                    if b > a:
                        cv2.fillPoly(imgs[k], rings[a:b], self._poly_colours[layer], self._aa,
                                     SHIFT)
        if mb.n_segs:
            seg = (mb.seg.reshape(1, -1, 3) - centre[:, None]) @ rot.transpose(0, 2, 1)
            seg = seg.reshape(k_cams, mb.n_segs, 2, 3)
            a3, b3 = seg[:, :, 0].reshape(-1, 3), seg[:, :, 1].reshape(-1, 3)
            a3, b3, keep = clip_segments(a3, b3, NEAR_M)
            keep &= np.minimum(a3[:, 2], b3[:, 2]) < self.config.draw_distance_m
            sid = np.flatnonzero(keep)
            fk = f[sid // mb.n_segs]
            uv = np.stack([_pixels(a3[sid], fk, cx, cy), _pixels(b3[sid], fk, cx, cy)], 1)
            for k in range(k_cams):
                bounds = np.searchsorted(sid, k * mb.n_segs + mb.line_layer_start)
                for layer in range(len(_LINE_LAYERS)):
                    a, b = bounds[layer], bounds[layer + 1]
                    if b > a:
                        width = self._curb_px if layer == 2 else self._line_px
                        cv2.polylines(imgs[k], list(uv[a:b]), False,
                                      self._line_colours[layer], width, self._aa, SHIFT)

    # -- boxes ---------------------------------------------------------------------
    def _draw_objects(self, imgs: list[U8Image], poses: list[tuple[FloatArray, FloatArray]],
                      world: WorldState) -> None:
        e = world.ego
        sc = self._scenery
        ego_xy = np.array([e.x_m, e.y_m])
        o = world.others
        reach = self.config.draw_distance_m
        near = np.flatnonzero(np.hypot(*(o.xy_m - ego_xy).T) < reach) if len(o) else \
            np.zeros(0, np.int64)
        users = sc.user_boxes(world, near)
        n_users = len(near)
        heads = sc.head_boxes
        boxes = concat([users, Boxes(heads.xy_m, heads.heading_rad, heads.length_m,
                                     heads.width_m, heads.z0_m, heads.z1_m, heads.colour,
                                     heads.owner + n_users)])
        if len(boxes.owner) == 0:
            return
        colours = sc.shade(boxes, ego_xy, e.heading_rad)  # [B, 5, 3]
        corners = boxes.corners()  # [B, 8, 3]
        normals = boxes.normals()
        fcent = corners[:, FACES].mean(axis=2)  # [B, 5, 3]
        lamp_p, lamp_c, lamp_o, lamp_f = sc.user_lamps(world, near)
        states = {s.id: s.state for s in world.signals}
        head_lit = []
        for i, h in enumerate(sc.heads):
            st = states.get(h.tls_id, "")
            lit = lamp_state(st[h.link_index]) if h.link_index < len(st) else ""
            head_lit.append((i, lit))
        for k, (cam, (rot, centre)) in enumerate(zip(self.cams, poses, strict=True)):
            self._draw_boxes_one(imgs[k], cam, rot, centre, boxes, corners, normals, fcent,
                                 colours, (lamp_p, lamp_c, lamp_o, lamp_f), head_lit, n_users)

    def _draw_boxes_one(self, img: U8Image, cam: Pinhole, rot: FloatArray, centre: FloatArray,
                        boxes: Boxes, corners: FloatArray, normals: FloatArray,
                        fcent: FloatArray, colours: FloatArray,
                        lamps: tuple[FloatArray, FloatArray, npt.NDArray[np.int64],
                                     npt.NDArray[np.int64]],
                        head_lit: list[tuple[int, str]], n_users: int) -> None:
        cc = (corners - centre) @ rot.T  # [B, 8, 3]
        z = cc[..., 2]
        tan_half = math.tan(math.radians(cam.mount.hfov_deg) / 2) * 1.05
        in_front = z.max(1) > NEAR_M
        right_out = np.all(cc[..., 0] > tan_half * np.maximum(z, 0.0) + 1e-6, axis=1) & (
            z.min(1) > 0)
        left_out = np.all(cc[..., 0] < -tan_half * np.maximum(z, 0.0) - 1e-6, axis=1) & (
            z.min(1) > 0)
        far = z.min(1) > self.config.draw_distance_m
        shown = np.flatnonzero(in_front & ~right_out & ~left_out & ~far)
        if len(shown) == 0:
            return
        if self.light.shadows:
            self._shadows(img, cam, rot, centre, boxes, corners, shown[boxes.owner[shown]
                                                                     < n_users])
        facing = np.einsum("bfi,bfi->bf", centre - fcent, normals) > 0.0  # [B, 5]
        # painter's order: objects far to near (owner's distance), parts in order
        depth = np.hypot(*(boxes.xy_m[shown] - centre[:2]).T)
        obj_depth = np.zeros(int(boxes.owner.max()) + 1)
        np.maximum.at(obj_depth, boxes.owner[shown], depth)
        order = shown[np.lexsort((shown, -obj_depth[boxes.owner[shown]]))]
        bi, fi = np.nonzero(facing[order])
        bsel = order[bi]
        if len(bsel) == 0:
            return
        polys = cc[bsel[:, None], FACES[fi]].reshape(-1, 3)  # [F*4, 3]
        ids = np.repeat(np.arange(len(bsel)), 4)
        pts, pid = clip_polygons(polys, ids, ring_successors(np.full(len(bsel), 4)), NEAR_M)
        uv = to_pixels(pts, cam.f_px, cam.cx_px, cam.cy_px)
        rings, rid = split_rings(uv, pid)
        cols = colours[bsel, fi][rid].tolist()
        owners = boxes.owner[bsel[rid]].tolist()
        # lamps, keyed by owner: drawn after the owner's last face
        lamp_items = self._lamp_items(cam, rot, centre, lamps, head_lit, n_users, facing,
                                      boxes)
        last = {ow: i for i, ow in enumerate(owners)}
        after: dict[int, list[tuple[tuple[int, int], int, tuple[float, ...]]]] = {}
        for ow, item in lamp_items:
            if ow in last:
                after.setdefault(last[ow], []).append(item)
        aa = self._aa
        for i, (ring, col) in enumerate(zip(rings, cols, strict=True)):
            cv2.fillConvexPoly(img, ring, col, aa, SHIFT)
            for centre_px, radius, lcol in after.get(i, ()):
                cv2.circle(img, centre_px, radius, lcol, -1, aa, SHIFT)

    def _lamp_items(self, cam: Pinhole, rot: FloatArray, centre: FloatArray,
                    lamps: tuple[FloatArray, FloatArray, npt.NDArray[np.int64],
                                 npt.NDArray[np.int64]],
                    head_lit: list[tuple[int, str]], n_users: int,
                    facing: npt.NDArray[np.bool_], boxes: Boxes
                    ) -> list[tuple[int, tuple[tuple[int, int], int, tuple[float, ...]]]]:
        lamp_p, lamp_c, lamp_o, lamp_f = lamps
        sc = self._scenery
        pos, col, own, rad = [lamp_p], [lamp_c], [lamp_o], [np.full(len(lamp_p), 0.1)]
        vis = [facing[lamp_o, lamp_f]] if len(lamp_o) else [np.zeros(0, bool)]
        minr = [np.full(len(lamp_p), 0.5 if self.light.night else 0.35)]
        for i, lit in head_lit:
            if not (np.dot(centre[:2] - sc.head_lamp_xyz[i, 0, :2],
                           [math.cos(sc.heads[i].facing_rad),
                            math.sin(sc.heads[i].facing_rad)]) > 0):
                continue
            for j, name in enumerate("ryg"):
                on = name == lit
                pos.append(sc.head_lamp_xyz[i, j][None])
                col.append(np.array([LAMP_COLOURS[name] if on else (55, 52, 48)], float))
                own.append(np.array([i + n_users]))
                rad.append(np.array([0.13]))
                vis.append(np.array([True]))
                minr.append(np.array([0.8 if on else 0.0]))
        p, c, ow = np.concatenate(pos), np.concatenate(col), np.concatenate(own)
        r, v, mr = np.concatenate(rad), np.concatenate(vis), np.concatenate(minr)
        pc = (p - centre) @ rot.T
        v &= pc[:, 2] > NEAR_M
        idx = np.flatnonzero(v)
        if len(idx) == 0:
            return []
        uv = to_pixels(pc[idx], cam.f_px, cam.cx_px, cam.cy_px)
        r_px = np.maximum(cam.f_px * r[idx] / pc[idx, 2], mr[idx])
        keep = r_px >= 0.3
        rs = np.rint(r_px * (1 << SHIFT)).astype(int)
        return [(int(ow[i]), ((int(q[0]), int(q[1])), int(rr), tuple(cc)))
                for i, q, rr, cc, kp in zip(idx.tolist(), uv.tolist(), rs.tolist(),
                                            c[idx].tolist(), keep.tolist(), strict=True) if kp]

    def _shadows(self, img: U8Image, cam: Pinhole, rot: FloatArray, centre: FloatArray,
                 boxes: Boxes, corners: FloatArray, idx: npt.NDArray[np.int64]) -> None:
        if len(idx) == 0:
            return
        sun = self.light.sun_dir
        reach = (boxes.z1_m[idx] / math.tan(self.light.sun_elevation_rad))[:, None, None]
        foot = corners[idx, :4].copy()
        foot[..., 2] = 0.0
        tip = foot.copy()
        tip[..., :2] -= reach * sun[:2] / np.hypot(*sun[:2])
        pts = np.concatenate([foot, tip], 1)  # [n, 8, 3]
        mask = np.zeros(img.shape[:2], np.uint8)
        for p in pts:
            hull = cv2.convexHull(p[:, :2].astype(np.float32))[:, 0].astype(np.float64)
            ring = np.concatenate([hull, np.zeros((len(hull), 1))], 1)
            cc = (ring - centre) @ rot.T
            q, _ = clip_polygons(cc, np.zeros(len(cc), np.int64), ring_successors(
                np.array([len(cc)])), NEAR_M)
            if len(q) >= 3:
                cv2.fillConvexPoly(mask, to_pixels(q, cam.f_px, cam.cx_px, cam.cy_px), 255,
                                   cv2.LINE_8, SHIFT)
        m = mask.astype(bool)
        img[m] = (img[m] * 0.55).astype(np.uint8)

    # -- weather -------------------------------------------------------------------
    def _rain(self, img: U8Image, k: int, rng: np.random.Generator | None) -> None:
        h, w = img.shape[:2]
        blurred = cv2.blur(img, (max(3, w // 24) | 1, max(3, w // 24) | 1))
        drops = self._drops[k]
        img[drops] = np.minimum(blurred[drops].astype(np.int16) + 18, 255).astype(np.uint8)
        if rng is None:
            return
        n = 40
        p = rng.uniform([0.0, 0.0], [w, h], size=(n, 2))
        ln = rng.uniform(0.04, 0.09, size=(n, 1)) * h
        q = p + ln * np.array([0.25, 1.0])
        segs = np.rint(np.stack([p, q], 1) * (1 << SHIFT)).astype(np.int32)
        cv2.polylines(img, segs, False, (178, 182, 190), 1, cv2.LINE_AA, SHIFT)

    def _add_glare(self, img: U8Image, cam: Pinhole, rot: FloatArray) -> None:
        assert self._glare is not None
        d = rot @ self.light.sun_dir
        if d[2] <= 0.05:
            return
        u = cam.cx_px + cam.f_px * d[0] / d[2]
        v = cam.cy_px + cam.f_px * d[1] / d[2]
        h, w = img.shape[:2]
        sh, sw = self._glare.shape[:2]
        x0, y0 = round(sw / 2 - u), round(sh / 2 - v)  # sprite pixel at image (0, 0)
        if not (0 <= x0 <= sw - w and 0 <= y0 <= sh - h):
            return
        cv2.add(img, self._glare[y0:y0 + h, x0:x0 + w], dst=img)


def _pixels(pts: FloatArray, f: FloatArray, cx: float, cy: float) -> npt.NDArray[np.int32]:
    inv = f / pts[:, 2]
    uv = np.stack([pts[:, 0] * inv + cx, pts[:, 1] * inv + cy], axis=-1)
    return np.rint(np.clip(uv, -2e5, 2e5) * (1 << SHIFT)).astype(np.int32)
