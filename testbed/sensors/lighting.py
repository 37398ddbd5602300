"""Weather and lighting presets for the camera renderer, and their static image layers.

Colours are RGB, 0-255. Each preset fixes the sky, the ground colours and how boxes are
shaded (ambient plus a directional sun, Lambert). Per camera, the layers that do not
change with the scene (sky gradient and ground, the night-time light from our own
headlights, a low sun's glare sprite) are made once.

Presets:
    clear: high sun (50 deg), blue sky, crisp.
    rain: overcast grey, dark wet asphalt and dim paint, haze towards the horizon,
        falling streaks, water drops on the lens, more blur and noise.
    night: dark sky; the ground is lit only by the ego's low beams (a pool 5-40 m ahead
        of the front camera) and a faint ambient; other cars' head and tail lights and the
        signal lamps glow; sensor gain triples the noise.
    low_sun: warm sun 7 deg above the horizon, north-north-west (ahead of an ego driving
        north), long shadows of every road user on the ground and glare around the sun.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from testbed.scenario import Weather
from testbed.sensors.camera import Pinhole

Rgb = tuple[int, int, int]
U8Image = npt.NDArray[np.uint8]


@dataclass(frozen=True, slots=True)
class Lighting:
    """One weather and light condition.

    Attributes:
        sky_top, sky_horizon: sky gradient, top of the image to the horizon.
        grass, sidewalk, asphalt, paint, yellow, curb: ground colours.
        ambient: share of a box colour lit by diffuse light (0-1).
        sun: share added by the sun on a face turned fully to it.
        sun_tint: colour of the sunlight (multiplies the sun term).
        sun_azimuth_rad: direction towards the sun in the map frame (CCW from east).
        sun_elevation_rad: height of the sun above the horizon.
        haze: blend of the far ground into the horizon colour (0 none, 1 full).
        rain: draw streaks and lens drops.
        night: headlights light the ground; lamps glow.
        shadows: draw the road users' shadows on the ground.
        glare: strength of the glare around the sun (0 none).
        noise_gain: multiplies the camera's noise (sensor gain).
        extra_blur_px: added to the camera's blur sigma.
    """

    sky_top: Rgb
    sky_horizon: Rgb
    grass: Rgb
    sidewalk: Rgb
    asphalt: Rgb
    paint: Rgb
    yellow: Rgb
    curb: Rgb
    ambient: float
    sun: float
    sun_tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    sun_azimuth_rad: float = 2.4
    sun_elevation_rad: float = math.radians(50.0)
    haze: float = 0.25
    rain: bool = False
    night: bool = False
    shadows: bool = False
    glare: float = 0.0
    noise_gain: float = 1.0
    extra_blur_px: float = 0.0

    @property
    def sun_dir(self) -> npt.NDArray[np.float64]:
        """[3] unit vector towards the sun, map frame."""
        ce = math.cos(self.sun_elevation_rad)
        return np.array([ce * math.cos(self.sun_azimuth_rad), ce * math.sin(self.sun_azimuth_rad),
                         math.sin(self.sun_elevation_rad)])


PRESETS: dict[Weather, Lighting] = {
    Weather.CLEAR: Lighting(
        sky_top=(70, 125, 205), sky_horizon=(190, 212, 235), grass=(104, 128, 78),
        sidewalk=(168, 165, 158), asphalt=(82, 84, 88), paint=(232, 232, 226),
        yellow=(226, 184, 48), curb=(196, 194, 186), ambient=0.55, sun=0.5),
    Weather.RAIN: Lighting(
        sky_top=(112, 117, 126), sky_horizon=(158, 162, 168), grass=(72, 88, 64),
        sidewalk=(118, 118, 116), asphalt=(54, 56, 60), paint=(170, 172, 170),
        yellow=(160, 134, 52), curb=(140, 140, 136), ambient=0.72, sun=0.08,
        haze=0.7, rain=True, noise_gain=1.5, extra_blur_px=0.5),
    Weather.NIGHT: Lighting(
        sky_top=(4, 6, 14), sky_horizon=(22, 26, 42), grass=(60, 72, 50),
        sidewalk=(150, 148, 142), asphalt=(92, 94, 98), paint=(235, 235, 228),
        yellow=(228, 186, 50), curb=(190, 190, 182), ambient=0.09, sun=0.0,
        haze=0.0, night=True, noise_gain=3.0),
    Weather.LOW_SUN: Lighting(
        sky_top=(96, 132, 192), sky_horizon=(248, 206, 150), grass=(118, 122, 70),
        sidewalk=(182, 166, 146), asphalt=(94, 88, 82), paint=(240, 226, 206),
        yellow=(236, 186, 60), curb=(206, 190, 170), ambient=0.32, sun=0.85,
        sun_tint=(1.0, 0.82, 0.6), sun_azimuth_rad=1.9, sun_elevation_rad=math.radians(7.0),
        haze=0.35, shadows=True, glare=1.0),
}


def background(cam: Pinhole, light: Lighting) -> U8Image:
    """Sky gradient above the horizon, grass below it, with haze towards the horizon.

    Returns:
        [H, W, 3] uint8 RGB.
    """
    h, w = cam.height_px, cam.width_px
    rows = np.arange(h, dtype=np.float64)
    hv = cam.horizon_v_px
    top, hor = np.array(light.sky_top, float), np.array(light.sky_horizon, float)
    a = np.clip(rows / max(hv, 1.0), 0.0, 1.0)[:, None] ** 0.7
    sky = top * (1 - a) + hor * a  # [H, 3]
    # Ground distance of each row below the horizon, for the haze.
    below = np.maximum(rows - hv, 1e-3)
    dist = cam.mount.z_m * cam.f_px / below
    haze = light.haze * (1.0 - np.exp(-dist / 120.0))
    ground = np.array(light.grass, float) * (1 - haze[:, None]) + hor * haze[:, None]
    col = np.where((rows > hv)[:, None], ground, sky)  # [H, 3]
    img = np.repeat(col[:, None, :], w, axis=1)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def headlight_gain(cam: Pinhole, light: Lighting) -> U8Image:
    """Per-pixel gain on the ground layers at night (128 = 1.0), from ambient light plus
    the ego's low beams; 1.0 above the horizon (the sky is already dark).

    Returns:
        [H, W, 3] uint8.
    """
    h, w = cam.height_px, cam.width_px
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    rays = np.stack([(u - cam.cx_px) / cam.f_px, (v - cam.cy_px) / cam.f_px, np.ones_like(u)],
                    axis=-1) @ cam.rot_mount  # [H, W, 3] mount frame
    down = -rays[..., 2]
    t = np.where(down > 1e-6, cam.mount.z_m / np.maximum(down, 1e-6), np.inf)
    gx = cam.mount.x_m + t * rays[..., 0] - 2.3  # ahead of the front bumper
    gy = cam.mount.y_m + t * rays[..., 1]
    r = np.hypot(gx, gy)
    ang = np.arctan2(np.abs(gy) - 0.6, np.maximum(gx, 1e-3))
    beam = np.exp(-(np.maximum(ang, 0.0) / 0.45) ** 2) * np.clip(10.0 / np.maximum(r, 1.0), 0, 1)
    beam = np.where((gx > 0.0) & np.isfinite(t), beam * np.clip((60.0 - r) / 30.0, 0, 1), 0.0)
    gain = np.where(np.isfinite(t), light.ambient * 2.0 + 1.1 * beam, 1.0)
    g = np.clip(np.rint(128.0 * gain), 0, 255).astype(np.uint8)
    return np.repeat(g[:, :, None], 3, axis=2)


def glare_sprite(cam: Pinhole, light: Lighting) -> U8Image:
    """A radial glare around the sun, [3H, 3W, 3], centred; added where the sun projects."""
    h, w = cam.height_px, cam.width_px
    yy, xx = np.mgrid[0:3 * h, 0:3 * w].astype(float)
    r = np.hypot(xx - 1.5 * w, yy - 1.5 * h) / w
    core = np.exp(-(r / 0.05) ** 2) * 255.0
    halo = light.glare * (np.exp(-(r / 0.18) ** 2) * 140.0 + np.exp(-r / 0.5) * 30.0)
    tint = np.array(light.sun_tint)
    img = (core + halo)[..., None] * np.array([1.0, 0.5 + 0.5 * tint[1], 0.3 + 0.7 * tint[2]])
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
