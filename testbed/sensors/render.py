"""The camera renderer: world state + map geometry -> one RGB image per camera (OpenCV).

Draw order per camera: sky and grass (a static layer), sidewalks, asphalt, paint (stop
lines, zebra stripes, give-way dashes), lane markings and curbs, at night the headlight
gain on all of these, low-sun shadows, then the 3-D boxes (road users, signal heads)
far to near (painter's algorithm; back faces culled, so the faces of one box never
overlap), each followed by its lamps; last rain streaks, lens drops and sun glare.

Speed: at these sizes the cost is per call (of OpenCV and of numpy), not per pixel, so
the map is drawn with one ``fillPoly`` or ``polylines`` call per kind of shape and
camera, every map vertex of every camera transformed and near-plane clipped in one batch
of numpy operations (projection.py); the boxes of all cameras likewise go through one
batch up to their ``fillConvexPoly`` calls, one per visible face (painter.py). Masked
pixel updates (rain drops, shadows) use OpenCV's masked copy, not numpy's boolean
indexing (ten times slower here).

The images are noise-free; sensor effects (noise, blur, JPEG, faults, frame rate) are
the camera rig's (rig.py).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt

from testbed.datatypes import FloatArray, WorldState
from testbed.scenario.sensors import CameraConfig
from testbed.sensors.camera import Pinhole
from testbed.sensors.lighting import (
    Lighting,
    U8Image,
    background,
    glare_sprite,
    headlight_gain,
)
from testbed.sensors.objects import Scenery
from testbed.sensors.painter import paint_boxes, paint_shadows
from testbed.sensors.projection import (
    SHIFT,
    clip_polygons,
    clip_segments,
    ring_successors,
    split_rings,
)
from testbed.sim.mapgeometry import MapGeometry, MarkingKind

NEAR_M = 0.3
#: Road users farther than this are not drawn (about 2 px wide at the default size).
OBJECT_DISTANCE_M = 120.0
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
        # [K * (layers + 1)]: where each camera's layers start among the ids of all
        # cameras' polygons (segments)
        self.poly_queries = np.concatenate([k * self.n_polys + self.poly_layer_start
                                            for k in range(n_cams)])
        self.line_queries = np.concatenate([k * self.n_segs + self.line_layer_start
                                            for k in range(n_cams)])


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
        self._f = np.array([c.f_px for c in self.cams])
        self._rot_mount = np.stack([c.rot_mount for c in self.cams])  # [K, 3, 3]
        self._mount_xyz = np.array([[c.mount.x_m, c.mount.y_m, c.mount.z_m]
                                    for c in self.cams])  # [K, 3]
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
        self._drops: list[U8Image] = []  # 255 on the drops
        if light.rain:
            for c in self.cams:
                m = np.zeros((c.height_px, c.width_px), np.uint8)
                for _ in range(7):
                    u, v = drops.uniform(0, c.width_px), drops.uniform(0, c.height_px)
                    r = drops.uniform(0.01, 0.025) * c.width_px
                    cv2.circle(m, (int(u), int(v)), max(1, int(r)), 255, -1)
                self._drops.append(m)

    def render(self, world: WorldState, rng: np.random.Generator | None = None
               ) -> dict[str, U8Image]:
        """The images of one tick: camera name -> [H, W, 3] uint8 RGB.

        Args:
            world: the world state (ego pose, road users, signal states).
            rng: for the rain streaks (their only randomness); None draws none.
        """
        e = world.ego
        # Pinhole.pose for all cameras at once (the same arithmetic)
        c, s = math.cos(e.heading_rad), math.sin(e.heading_rad)
        ego_rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # mount -> map
        rot = self._rot_mount @ ego_rot.T  # [K, 3, 3] world to camera
        centre = np.array([e.x_m, e.y_m, 0.0]) + self._mount_xyz @ ego_rot.T  # [K, 3]
        imgs = [bg.copy() for bg in self._bg]
        self._draw_map(imgs, rot, centre)
        if self.light.night:
            for img, gain in zip(imgs, self._gain, strict=True):
                cv2.multiply(img, gain, dst=img, scale=1.0 / 128.0)
        self._draw_objects(imgs, rot, centre, world)
        for k, img in enumerate(imgs):
            if self.light.rain:
                self._rain(img, k, rng)
            if self._glare is not None:
                self._add_glare(img, self.cams[k], rot[k])
        return {c.mount.name: img for c, img in zip(self.cams, imgs, strict=True)}

    # -- map -----------------------------------------------------------------------
    def _draw_map(self, imgs: list[U8Image], rot: FloatArray, centre: FloatArray) -> None:
        mb = self._map
        f = self._f
        cx, cy = self.cams[0].cx_px, self.cams[0].cy_px
        rot_t = rot.transpose(0, 2, 1)
        if mb.n_polys:
            cam = ((mb.poly_pts[None] - centre[:, None]) @ rot_t).reshape(-1, 3)
            pts, ids = clip_polygons(cam, mb.poly_ids, mb.poly_nxt, NEAR_M)
            rings, rid = split_rings(_pixels(pts, f[ids // mb.n_polys], cx, cy), ids)
            bounds = np.searchsorted(rid, mb.poly_queries).reshape(len(imgs), -1).tolist()
            for img, bd in zip(imgs, bounds, strict=True):
                for layer, colour in enumerate(self._poly_colours):
                    a, b = bd[layer], bd[layer + 1]
                    if b > a:
                        cv2.fillPoly(img, rings[a:b], colour, self._aa, SHIFT)
        if mb.n_segs:
            seg = ((mb.seg.reshape(1, -1, 3) - centre[:, None]) @ rot_t).reshape(-1, 2, 3)
            a3, b3, keep = clip_segments(seg[:, 0], seg[:, 1], NEAR_M)
            keep &= np.minimum(a3[:, 2], b3[:, 2]) < self.config.draw_distance_m
            sid = keep.nonzero()[0]
            ab = np.stack([a3[sid], b3[sid]], 1).reshape(-1, 3)
            uv = _pixels(ab, np.repeat(f[sid // mb.n_segs], 2), cx, cy).reshape(-1, 2, 2)
            lines = list(uv)
            bounds = np.searchsorted(sid, mb.line_queries).reshape(len(imgs), -1).tolist()
            for img, bd in zip(imgs, bounds, strict=True):
                for layer, colour in enumerate(self._line_colours):
                    a, b = bd[layer], bd[layer + 1]
                    if b > a:
                        width = self._curb_px if layer == 2 else self._line_px
                        cv2.polylines(img, lines[a:b], False, colour, width, self._aa, SHIFT)

    # -- boxes ---------------------------------------------------------------------
    def _draw_objects(self, imgs: list[U8Image], rot: FloatArray, centre: FloatArray,
                      world: WorldState) -> None:
        e = world.ego
        reach = min(self.config.draw_distance_m, OBJECT_DISTANCE_M)
        boxes, lamps, n_users = self._scenery.frame(world, reach)
        if len(boxes.owner) == 0:
            return
        corners = boxes.corners()  # [B, 8, 3]
        normals = boxes.normals()  # [B, 5, 3]
        colours = self._scenery.shade(boxes, np.array([e.x_m, e.y_m]), e.heading_rad, normals)
        if self.light.shadows and n_users:
            paint_shadows(imgs, self.cams, rot, centre, corners[:n_users],
                          boxes.z1_m[:n_users], self.light.sun_dir, NEAR_M)
        paint_boxes(imgs, self.cams, rot, centre, boxes, corners, normals, colours, lamps,
                    NEAR_M, reach, self._aa)

    # -- weather -------------------------------------------------------------------
    def _rain(self, img: U8Image, k: int, rng: np.random.Generator | None) -> None:
        h, w = img.shape[:2]
        blurred = cv2.blur(img, (max(3, w // 24) | 1, max(3, w // 24) | 1))
        cv2.add(blurred, (8, 8, 8, 0), dst=blurred)  # saturates at 255
        cv2.copyTo(blurred, self._drops[k], img)
        if rng is None:
            return
        n = 25
        p = rng.random((n, 2)) * (w, h)  # uniform over the image (the same draws as uniform)
        ln = rng.uniform(0.04, 0.09, size=(n, 1)) * h
        q = p + ln * np.array([0.25, 1.0])
        segs = np.rint(np.stack([p, q], 1) * (1 << SHIFT)).astype(np.int32)
        cv2.polylines(img, list(segs), False, (150, 154, 162), 1, cv2.LINE_AA, SHIFT)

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
    uv = pts[:, :2] * inv[:, None]
    uv += (cx, cy)
    np.clip(uv, -2e5, 2e5, out=uv)
    uv *= 1 << SHIFT
    return np.rint(uv, out=uv).astype(np.int32)
