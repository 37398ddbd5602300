"""The camera rig: renders, then adds what a real camera does (blur, noise, JPEG), holds
frames at its own rate and applies the camera faults.

Per tick: if a frame is due (every ``round(tick_rate / rate_hz)`` ticks; the last frame is
held in between), the renderer draws it, then blur (Gaussian, the camera's sigma plus the
weather's), noise (Gaussian, ``noise_std`` times the weather's sensor gain) and optional
JPEG compression are applied. Faults then act on what the rig delivers:
    CAMERA_BLACKOUT: every pixel 0 (a dead sensor or cut cable delivers black frames).
    FROZEN_FRAME: the frame delivered at the fault's onset is repeated (a hung driver);
        black when no frame has been delivered yet.
    GARBAGE_FRAME: uniformly random bytes, fresh every tick, from the rig's seeded
        stream. Our images are uint8, so a "NaN frame" cannot exist; random bytes are the
        worst a corrupted buffer can look like and are still a valid image.
Delivered images are read-only [H, W, 3] uint8 RGB arrays.

Noise is drawn once per rig as a bank of Gaussian samples, and each frame reads it at a
random offset (from the seeded stream): the same statistics as fresh noise at a fraction
of the cost, and the same seed gives bit-identical images.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from testbed.datatypes import WorldState
from testbed.scenario import FaultKind, Weather
from testbed.scenario.sensors import CameraConfig
from testbed.sensors.lighting import PRESETS, U8Image
from testbed.sensors.render import Renderer
from testbed.sim.mapgeometry import MapGeometry


class CameraRig:
    """All cameras of the ego, with sensor effects, frame rate and faults.

    Args:
        geometry: the map.
        config: the rig's settings.
        weather: which lighting preset.
        rng: seeded stream for noise, rain streaks and garbage frames.
        step_s: the loop's tick.
    """

    def __init__(self, geometry: MapGeometry, config: CameraConfig, weather: Weather,
                 rng: np.random.Generator, step_s: float = 0.1) -> None:
        self.config = config
        self.light = PRESETS[Weather(weather)]
        self.renderer = Renderer(geometry, config, self.light)
        self.names = tuple(m.name for m in config.mounts)
        self._rng = rng
        self._period = max(1, round(1.0 / (step_s * config.rate_hz)))
        self._shape = (config.height_px, config.width_px, 3)
        self._count = 0
        self._held: dict[str, U8Image] | None = None
        self._frozen: dict[str, U8Image] | None = None
        sigma = config.noise_std * self.light.noise_gain
        n = int(np.prod(self._shape))
        if sigma > 0.0:
            bank = np.rint(rng.normal(0.0, sigma, size=4 * n)).clip(-255, 255)
            self._noise_pos = np.maximum(bank, 0).astype(np.uint8)
            self._noise_neg = np.maximum(-bank, 0).astype(np.uint8)
        else:
            self._noise_pos = self._noise_neg = np.zeros(0, np.uint8)
        self._blur = math.hypot(config.blur_sigma_px, self.light.extra_blur_px)
        self._black = _read_only(np.zeros(self._shape, np.uint8))

    def capture(self, world: WorldState, faults_active: tuple[str, ...]
                ) -> dict[str, U8Image]:
        """The images this tick: camera name -> [H, W, 3] uint8, faults applied."""
        if self._held is None or self._count % self._period == 0:
            self._held = {k: self._sensor(v) for k, v in
                          self.renderer.render(world, self._rng).items()}
        self._count += 1
        out = self._held
        if FaultKind.FROZEN_FRAME in faults_active:
            if self._frozen is None:
                self._frozen = out
            out = self._frozen
        else:
            self._frozen = None
        if FaultKind.GARBAGE_FRAME in faults_active:
            out = {k: _read_only(self._rng.integers(0, 256, self._shape, dtype=np.uint8))
                   for k in self.names}
        if FaultKind.CAMERA_BLACKOUT in faults_active:
            out = dict.fromkeys(self.names, self._black)
        return dict(out)

    def _sensor(self, img: U8Image) -> U8Image:
        if self._blur > 0.05:
            img = np.asarray(cv2.GaussianBlur(img, (0, 0), self._blur), np.uint8)
        n = len(self._noise_pos)
        if n:
            size = img.size
            k = int(self._rng.integers(0, n - size))
            pos = self._noise_pos[k:k + size].reshape(img.shape)
            neg = self._noise_neg[k:k + size].reshape(img.shape)
            cv2.add(img, pos, dst=img)
            cv2.subtract(img, neg, dst=img)
        q = self.config.jpeg_quality
        if q:
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, q])
            if ok:
                img = np.asarray(cv2.imdecode(buf, cv2.IMREAD_COLOR), np.uint8)
        return _read_only(img)


def _read_only(img: U8Image) -> U8Image:
    img.setflags(write=False)
    return img
