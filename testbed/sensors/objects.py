"""The 3-D things in a camera's view: road users and signal heads as shaded boxes.

Every object is one or more boxes (a car: body and a glass cabin; a truck: one tall box; a
signal: pole, housing and, over a lane, a mast arm), plus lamps (discs on a face: head
and tail lights, signal lamps). Box faces are shaded by Lambert's law against the
preset's sun plus its ambient light; at night a box in the ego's low beams is lit on the
faces turned towards it. Colours are deterministic per road-user id (CRC-32).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from testbed.datatypes import FloatArray, VehicleSignal, WorldState
from testbed.sensors.lighting import Lighting
from testbed.sim.mapgeometry import SignalHead

#: Face order of every box; FACES[f] are corner indices (corners 0-3 bottom: front-left,
#: front-right, rear-right, rear-left; 4-7 the same on top).
FACES = np.array([[0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7], [4, 5, 6, 7]])
FRONT, RIGHT, REAR, LEFT, TOP = range(5)

#: kind -> (body height, cabin: True for a car-like glass house on top), metres
_SHAPES = {"passenger": (0.9, True), "truck": (3.3, False), "bus": (3.1, False),
           "motorcycle": (1.35, False), "bicycle": (1.6, False), "pedestrian": (1.75, False)}
_PALETTE = np.array([(225, 226, 228), (168, 170, 175), (34, 36, 40), (150, 24, 28),
                     (30, 60, 130), (88, 92, 98), (210, 200, 180), (20, 90, 60),
                     (190, 120, 30), (120, 20, 60)], dtype=np.float64)
_GLASS = np.array([34.0, 44.0, 56.0])
_TRUCK = np.array([(200, 200, 196), (180, 40, 30), (40, 80, 150), (230, 180, 40)], float)
LAMP_COLOURS = {"r": (255, 40, 28), "y": (255, 168, 0), "g": (60, 255, 130)}
_HEAD_DARK = (38, 36, 34)
_BRAKE = int(VehicleSignal.BRAKE_LIGHT)
#: head and tail lamps of a road user, in drawing order: front left, front right, rear
#: left, rear right (sign: towards the front; side: towards the left; height; colour)
_LAMP_SIGN = np.array([1.0, 1.0, -1.0, -1.0])[:, None]
_LAMP_SIDE = np.array([1.0, -1.0, 1.0, -1.0])[:, None]
_LAMP_Z = np.array([0.65, 0.65, 0.8, 0.8])
_LAMP_RGB = np.array([(255.0, 246, 214)] * 2 + [(255.0, 30, 20)] * 2)
_LAMP_OFF = (55, 52, 48)
_LAMP_FACE = np.array([FRONT, FRONT, REAR, REAR])


@dataclass(frozen=True, slots=True)
class Boxes:
    """Boxes in the map frame (struct of arrays over B boxes).

    Attributes:
        xy_m: [B, 2] footprint centres; heading_rad: [B]; length_m, width_m: [B].
        z0_m, z1_m: [B] bottom and top heights.
        colour: [B, 5, 3] unshaded RGB per face (FACES order).
        owner: [B] object index (boxes of one object are drawn together, in order).
    """

    xy_m: FloatArray
    heading_rad: FloatArray
    length_m: FloatArray
    width_m: FloatArray
    z0_m: FloatArray
    z1_m: FloatArray
    colour: FloatArray
    owner: npt.NDArray[np.int64]

    def corners(self) -> FloatArray:
        """[B, 8, 3] corners in the map frame."""
        c, s = np.cos(self.heading_rad)[:, None], np.sin(self.heading_rad)[:, None]
        sx = np.array([1.0, 1.0, -1.0, -1.0]) * 0.5 * self.length_m[:, None]
        sy = np.array([1.0, -1.0, -1.0, 1.0]) * 0.5 * self.width_m[:, None]
        out = np.empty((len(c), 2, 4, 3))  # bottom ring, top ring
        out[..., 0] = (self.xy_m[:, :1] + c * sx - s * sy)[:, None]
        out[..., 1] = (self.xy_m[:, 1:] + s * sx + c * sy)[:, None]
        out[:, 0, :, 2] = self.z0_m[:, None]
        out[:, 1, :, 2] = self.z1_m[:, None]
        return out.reshape(-1, 8, 3)

    def normals(self) -> FloatArray:
        """[B, 5, 3] outward face normals."""
        c, s = np.cos(self.heading_rad), np.sin(self.heading_rad)
        cs = np.stack([c, s, -c, -s], 1)  # x of the front, right, rear, left normals
        out = np.zeros((len(c), 5, 3))
        out[:, :4, 0] = cs
        out[:, :4, 1] = cs[:, [1, 2, 3, 0]]
        out[:, TOP, 2] = 1.0
        return out


@dataclass(frozen=True, slots=True)
class Lamps:
    """Discs on box faces (struct of arrays over L lamps).

    Attributes:
        xyz_m: [L, 3] centres, map frame; colour: [L, 3] RGB.
        box: [L] index of the box they sit on; face: [L] which face (FACES order).
        radius_m: [L]; min_radius_px: [L] drawn at least this large (glow); 0 lets a
            far lamp vanish.
    """

    xyz_m: FloatArray
    colour: FloatArray
    box: npt.NDArray[np.int64]
    face: npt.NDArray[np.int64]
    radius_m: FloatArray
    min_radius_px: FloatArray


def concat(parts: list[Boxes]) -> Boxes:
    return Boxes(*(np.concatenate([getattr(p, f) for p in parts])
                   for f in Boxes.__slots__))


class Scenery:
    """Builds the boxes and lamps of one world state.

    Args:
        heads: the map's signal heads (static).
        light: the lighting preset.
    """

    def __init__(self, heads: tuple[SignalHead, ...], light: Lighting) -> None:
        self.light = light
        self.heads = heads
        self._colours: dict[str, FloatArray] = {}
        self._looks_key: tuple[tuple[str, ...], tuple[str, ...]] | None = None
        self._looks: tuple[FloatArray, npt.NDArray[np.bool_], FloatArray] = (
            np.zeros(0), np.zeros(0, bool), np.zeros((0, 3)))
        n = len(heads)
        xy = np.array([h.xy_m for h in heads], float).reshape(n, 2)
        face = np.array([h.facing_rad for h in heads], float)
        hz = np.array([h.height_m for h in heads], float)
        grey, dark = np.array([110.0, 112, 110]), np.array(_HEAD_DARK, float)
        over = hz > 4.5
        # Mast arms reach 3.5 m to the right of the approaching driver (left of the head
        # as it faces them), from the head outwards.
        arm_dir = np.stack([-np.sin(face), np.cos(face)], 1)
        boxes = [
            _static(xy, face, 0.3, 0.42, hz - 0.55, hz + 0.55, dark, np.arange(n)),
            _static(xy[~over], face[~over], 0.14, 0.14, np.zeros((~over).sum()),
                    hz[~over] - 0.55, grey, np.flatnonzero(~over)),
            _static(xy[over] + 1.9 * arm_dir[over], face[over] + np.pi / 2, 3.5, 0.12,
                    hz[over] + 0.45, hz[over] + 0.6, grey, np.flatnonzero(over)),
        ]
        self.head_boxes = concat(boxes)
        f = np.stack([np.cos(face), np.sin(face)], 1)
        self._lamp_rgb = np.array([LAMP_COLOURS[k] for k in "ryg"], float)  # [3, 3]
        self.head_lamp_xyz = np.stack([  # [n, 3 lamps (r, y, g), 3]
            np.concatenate([xy + 0.16 * f, (hz + dz)[:, None]], 1) for dz in (0.33, 0.0, -0.33)],
            axis=1)
        # the signal lamps' parts of Lamps that do not change (box: after the users')
        self._head_lamp_xyz = self.head_lamp_xyz.reshape(-1, 3)
        self._head_lamp_box = np.repeat(np.arange(n), 3)
        self._head_lamp_face = np.full(3 * n, FRONT)
        self._head_lamp_radius = np.full(3 * n, 0.13)
        self._head_on_rgb = np.tile(self._lamp_rgb, (n, 1))  # [n * 3, 3]
        self._head_off_rgb = np.array(_LAMP_OFF, float)

    def _user_looks(self, ids: tuple[str, ...], kinds: tuple[str, ...]
                    ) -> tuple[FloatArray, npt.NDArray[np.bool_], FloatArray]:
        """Body height [N], whether a cabin sits on top [N] and colour [N, 3] of every road
        user; the road users change seldom from tick to tick, so the last answer is kept."""
        if self._looks_key != (ids, kinds):
            shapes = [_SHAPES.get(k, _SHAPES["passenger"]) for k in kinds]
            self._looks = (np.array([s[0] for s in shapes], float),
                           np.array([s[1] for s in shapes], dtype=bool),
                           np.array([self.user_colour(i, k) for i, k in zip(ids, kinds,
                                                                            strict=True)],
                                    float).reshape(-1, 3))
            self._looks_key = (ids, kinds)
        return self._looks

    def user_colour(self, uid: str, kind: str) -> FloatArray:
        col = self._colours.get(uid)
        if col is None:
            pal = _TRUCK if kind in ("truck", "bus") else _PALETTE
            col = pal[zlib.crc32(uid.encode()) % len(pal)]
            self._colours[uid] = col
        return col

    def user_boxes(self, world: WorldState, keep: npt.NDArray[np.int64],
                   detail: npt.NDArray[np.bool_]) -> tuple[Boxes, Boxes]:
        """Boxes of the road users ``keep`` (indices into ``world.others``): (one body per
        user, box i being user keep[i]'s; the cabins of those with ``detail``)."""
        o = world.others
        body_h, cabin, base = self._user_looks(o.ids, o.kinds)
        body_h, cabin, base = body_h[keep], cabin[keep], base[keep]
        xy, hd = o.xy_m[keep], o.heading_rad[keep]
        ln, wd = o.length_m[keep], o.width_m[keep]
        n = len(keep)
        body = Boxes(xy, hd, ln, wd, np.full(n, 0.12), body_h,
                     np.repeat(base[:, None], 5, 1), np.arange(n))
        c = (cabin & detail).nonzero()[0]
        hc, lc = hd[c], ln[c]
        back = np.stack([np.cos(hc), np.sin(hc)], 1) * (0.1 * lc)[:, None]
        glass = np.empty((len(c), 5, 3))
        glass[:] = _GLASS
        glass[:, TOP] = 0.8 * base[c]
        hb = body_h[c]
        cab = Boxes(xy[c] - back, hc, 0.52 * lc, 0.9 * wd[c], hb, hb + 0.55, glass, c)
        return body, cab

    def frame(self, world: WorldState, reach_m: float, detail_m: float = 40.0
              ) -> tuple[Boxes, Lamps, int]:
        """Every box and lamp of one world state: (boxes, lamps, number of road-user
        boxes, which come first). Road users beyond ``reach_m`` are left out; cars beyond
        ``detail_m`` get no cabin."""
        e = world.ego
        ego_xy = np.array([e.x_m, e.y_m])
        o = world.others
        dist = np.hypot(*(o.xy_m - ego_xy).T) if len(o) else np.zeros(0)
        keep = (dist < reach_m).nonzero()[0]
        body, cab = self.user_boxes(world, keep, dist[keep] < detail_m)
        nu = len(body.owner) + len(cab.owner)
        hb = self.head_boxes
        boxes = concat([body, cab, Boxes(hb.xy_m, hb.heading_rad, hb.length_m, hb.width_m,
                                         hb.z0_m, hb.z1_m, hb.colour, hb.owner + len(keep))])
        p, c, b, f = self._user_lamps(world, keep)
        states = {s.id: s.state for s in world.signals}
        lit = np.array(["rygo".find(lamp_state(st[h.link_index]) or "o")
                        if h.link_index < len(st := states.get(h.tls_id, "")) else 3
                        for h in self.heads], dtype=np.int64).reshape(-1, 1)
        on = (lit == np.arange(3)[None]).ravel()  # [n * 3]
        head_col = np.where(on[:, None], self._head_on_rgb, self._head_off_rgb)
        head_min_px = np.where(on, 0.8, 0.0)
        head_box = self._head_lamp_box + nu
        if len(b) == 0:
            lamps = Lamps(self._head_lamp_xyz, head_col, head_box, self._head_lamp_face,
                          self._head_lamp_radius, head_min_px)
        else:
            lamps = Lamps(
                np.concatenate([p, self._head_lamp_xyz]), np.concatenate([c, head_col]),
                np.concatenate([b, head_box]), np.concatenate([f, self._head_lamp_face]),
                np.concatenate([np.full(len(b), 0.1), self._head_lamp_radius]),
                np.concatenate([np.full(len(b), 0.5 if self.light.night else 0.35),
                                head_min_px]))
        return boxes, lamps, nu

    def _user_lamps(self, world: WorldState, keep: npt.NDArray[np.int64]
                    ) -> tuple[FloatArray, FloatArray, npt.NDArray[np.int64],
                               npt.NDArray[np.int64]]:
        """Head and tail lamps: ([L, 3] positions, [L, 3] colours, [L] box, [L] face)."""
        o = world.others
        n = len(keep)
        braking = (o.signals[keep] & _BRAKE) != 0
        night = self.light.night
        if not night and not braking.any():
            z3 = np.zeros((0, 3))
            zi = np.zeros(0, np.int64)
            return z3, z3, zi, zi
        xy, hd = o.xy_m[keep], o.heading_rad[keep]
        c, s = np.cos(hd), np.sin(hd)
        ln, wd = o.length_m[keep], o.width_m[keep]
        # four groups, in drawing order: front left, front right, rear left, rear right
        lat = _LAMP_SIDE * np.maximum(0.5 * wd - 0.25, 0.0)
        fx = _LAMP_SIGN * (0.5 * ln + 0.02)
        sel = np.empty((4, n), bool)
        sel[:2] = night
        sel[2:] = braking | night
        g, i = np.nonzero(sel)
        fx, lat, c, s = fx[g, i], lat[g, i], c[i], s[i]
        pts = np.empty((len(i), 3))
        pts[:, 0] = xy[i, 0] + c * fx - s * lat
        pts[:, 1] = xy[i, 1] + s * fx + c * lat
        pts[:, 2] = _LAMP_Z[g]
        dim = np.where(braking[i] | (g < 2), 1.0, 0.55)[:, None]
        col = dim * _LAMP_RGB[g]
        return pts, col, i, _LAMP_FACE[g]

    def shade(self, boxes: Boxes, ego_xy: FloatArray, ego_heading: float,
              normals: FloatArray | None = None) -> FloatArray:
        """[B, 5, 3] lit face colours (``normals``: ``boxes.normals()`` if known)."""
        lt = self.light
        n = boxes.normals() if normals is None else normals  # [B, 5, 3]
        lam = np.maximum(n @ lt.sun_dir, 0.0)[..., None]  # [B, 5, 1]
        k = lt.ambient + lt.sun * lam * np.array(lt.sun_tint)
        k = k + 0.08 * (n[..., 2:3] > 0.5)  # sky light on roofs
        if lt.night:
            c, s = np.cos(ego_heading), np.sin(ego_heading)
            d = boxes.xy_m - ego_xy
            fx, fy = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
            beam = np.where((fx > 2.0) & (np.abs(fy) < 0.35 * fx + 1.5),
                            np.clip(14.0 / np.maximum(fx, 1.0), 0.0, 1.2) *
                            np.clip((60.0 - fx) / 20.0, 0.0, 1.0), 0.0)
            towards = np.maximum(-(n[..., 0] * c + n[..., 1] * s), 0.0)  # faces the ego
            k = k + (beam[:, None] * (0.25 + 0.75 * towards))[..., None]
        out: FloatArray = np.clip(boxes.colour * k, 0.0, 255.0)
        return out


def _static(xy: FloatArray, heading: FloatArray, length: float, width: float,
            z0: FloatArray, z1: FloatArray, colour: FloatArray,
            owner: npt.NDArray[np.int64]) -> Boxes:
    n = len(xy)
    return Boxes(xy.reshape(n, 2), heading, np.full(n, length), np.full(n, width),
                 np.broadcast_to(z0, (n,)).astype(float), np.asarray(z1, float),
                 np.broadcast_to(colour, (n, 5, 3)).astype(float), owner.astype(np.int64))


def lamp_state(char: str) -> str:
    """SUMO signal character -> which lamp is lit: 'r', 'y', 'g', or '' (dark)."""
    if char in "Gg":
        return "g"
    if char in "yY":
        return "y"
    if char in "rRsu":
        return "r"
    return ""
