"""Camera configuration and the pinhole model: where each camera sits and what it sees.

Frames:
    mount (ego) frame: origin at the ego's box centre (``EgoState.x_m, y_m``) on the
        ground, x forward, y left, z up, metres.
    camera frame: x right, y down, z along the optical axis (OpenCV's convention).
    pixels: (u, v) with (0, 0) the centre of the top-left pixel; u right, v down.

Intrinsics come from the horizontal field of view and the image size (square pixels,
principal point at the image centre): f = (W / 2) / tan(hfov / 2).

Default rig (``DEFAULT_MOUNTS``): a front camera behind the windscreen, 0.8 m ahead of the
box centre and 1.4 m up (a driver's eye height, 1.1-1.3 m, plus the camera's place at the
top of the windscreen), 95 deg wide, pitched 4 deg down so the road ahead fills the lower
half; two side cameras at the mirrors (0.9 m ahead, 1.0 m out, 1.2 m up), 95 deg wide,
yawed 70 deg to each side: what a driver's glance over the shoulder towards a crossing
road takes in. Angles in this config are degrees (named ``_deg``): scenario files are
edited by people.

This module must not import ``testbed.scenario`` (which imports it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pydantic import ConfigDict

from testbed.datatypes import FloatArray

_STRICT = ConfigDict(extra="forbid")
CAMERA_NAMES = ("front", "left", "right")


@dataclass(frozen=True, slots=True)
class CameraMount:
    """One camera's extrinsics and field of view.

    Attributes:
        name: key of its image in ``SensorFrame.images``.
        x_m, y_m, z_m: position in the mount frame (x forward, y left, z up from the
            ego's box centre on the ground).
        yaw_deg: optical axis left of the ego's heading.
        pitch_deg: optical axis below the horizontal.
        hfov_deg: horizontal field of view.
    """

    __pydantic_config__ = _STRICT
    name: str
    x_m: float = 0.8
    y_m: float = 0.0
    z_m: float = 1.4
    yaw_deg: float = 0.0
    pitch_deg: float = 4.0
    hfov_deg: float = 95.0

    def __post_init__(self) -> None:
        for n in ("x_m", "y_m", "z_m", "yaw_deg", "pitch_deg", "hfov_deg"):
            if not math.isfinite(getattr(self, n)):
                raise ValueError(f"{n}: must be finite")
        if not 10.0 <= self.hfov_deg <= 160.0:
            raise ValueError(f"hfov_deg: must be in [10, 160], got {self.hfov_deg}")
        if not -60.0 <= self.pitch_deg <= 60.0:
            raise ValueError(f"pitch_deg: must be in [-60, 60], got {self.pitch_deg}")
        if self.z_m <= 0.0:
            raise ValueError(f"z_m: must be above the ground, got {self.z_m}")


DEFAULT_MOUNTS = (
    CameraMount("front"),
    CameraMount("left", x_m=0.9, y_m=1.0, z_m=1.2, yaw_deg=70.0, pitch_deg=4.0),
    CameraMount("right", x_m=0.9, y_m=-1.0, z_m=1.2, yaw_deg=-70.0, pitch_deg=4.0),
)


@dataclass(frozen=True, slots=True)
class CameraConfig:
    """The camera rig (``sensors.camera`` in a scenario file).

    Attributes:
        width_px, height_px: image size of every camera (default small, for speed).
        rate_hz: frame rate; below the loop's tick rate the last frame is held.
        mounts: the cameras.
        noise_std: Gaussian pixel noise, in 8-bit counts (scaled up at night: gain).
        blur_sigma_px: Gaussian blur (optics, defocus); 0 turns it off.
        jpeg_quality: 1-100 passes each frame through JPEG at that quality; 0 is off.
        draw_distance_m: nothing farther than this is drawn (beyond it the scene is a
            few pixels at the default size anyway).
    """

    __pydantic_config__ = _STRICT
    width_px: int = 128
    height_px: int = 96
    rate_hz: float = 10.0
    mounts: tuple[CameraMount, ...] = field(default_factory=lambda: DEFAULT_MOUNTS)
    noise_std: float = 2.0
    blur_sigma_px: float = 0.5
    jpeg_quality: int = 0
    draw_distance_m: float = 150.0

    def __post_init__(self) -> None:
        if not (16 <= self.width_px <= 4096 and 16 <= self.height_px <= 4096):
            raise ValueError("width_px: width_px and height_px must be in [16, 4096]")
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0.0):
            raise ValueError(f"rate_hz: must be positive, got {self.rate_hz}")
        if not self.mounts:
            raise ValueError("mounts: at least one camera")
        names = [m.name for m in self.mounts]
        if len(set(names)) != len(names):
            raise ValueError(f"mounts: camera names must be unique, got {names}")
        if not (math.isfinite(self.noise_std) and self.noise_std >= 0.0):
            raise ValueError(f"noise_std: must be >= 0, got {self.noise_std}")
        if not (math.isfinite(self.blur_sigma_px) and 0.0 <= self.blur_sigma_px <= 10.0):
            raise ValueError(f"blur_sigma_px: must be in [0, 10], got {self.blur_sigma_px}")
        if not 0 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality: must be in [0, 100], got {self.jpeg_quality}")
        if not (math.isfinite(self.draw_distance_m) and self.draw_distance_m > 1.0):
            raise ValueError(f"draw_distance_m: must be > 1, got {self.draw_distance_m}")


@dataclass(frozen=True, slots=True)
class Pinhole:
    """Intrinsics and mount of one camera, with the projection maths.

    Attributes:
        mount: where it sits.
        width_px, height_px: image size.
        f_px: focal length in pixels (square pixels).
        cx_px, cy_px: principal point.
        rot_mount: [3, 3] rows = camera x, y, z axes in the mount frame.
    """

    mount: CameraMount
    width_px: int
    height_px: int
    f_px: float = field(init=False)
    cx_px: float = field(init=False)
    cy_px: float = field(init=False)
    rot_mount: FloatArray = field(init=False)

    def __post_init__(self) -> None:
        f = 0.5 * self.width_px / math.tan(math.radians(self.mount.hfov_deg) / 2.0)
        object.__setattr__(self, "f_px", f)
        object.__setattr__(self, "cx_px", (self.width_px - 1) / 2.0)
        object.__setattr__(self, "cy_px", (self.height_px - 1) / 2.0)
        object.__setattr__(self, "rot_mount", camera_axes(math.radians(self.mount.yaw_deg),
                                                          math.radians(self.mount.pitch_deg)))

    @property
    def horizon_v_px(self) -> float:
        """Image row of the horizon (vanishing line of the ground plane)."""
        return self.cy_px - self.f_px * math.tan(math.radians(self.mount.pitch_deg))

    def pose(self, x_m: float, y_m: float, heading_rad: float) -> tuple[FloatArray, FloatArray]:
        """World-to-camera rotation [3, 3] and camera centre [3] for an ego pose."""
        c, s = math.cos(heading_rad), math.sin(heading_rad)
        ego_rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # mount -> map
        m = self.mount
        centre = np.array([x_m, y_m, 0.0]) + ego_rot @ np.array([m.x_m, m.y_m, m.z_m])
        return self.rot_mount @ ego_rot.T, centre

    def project(self, pts_cam: FloatArray) -> FloatArray:
        """Pixels of camera-frame points ([N, 3], z > 0) as [N, 2] (u, v)."""
        z = pts_cam[:, 2:3]
        uv: FloatArray = self.f_px * pts_cam[:, :2] / z + np.array([self.cx_px, self.cy_px])
        return uv


def camera_axes(yaw_rad: float, pitch_rad: float) -> FloatArray:
    """[3, 3] rows: the camera's right, down and forward axes in its mount frame."""
    cy, sy, cp, sp = math.cos(yaw_rad), math.sin(yaw_rad), math.cos(pitch_rad), \
        math.sin(pitch_rad)
    fwd = np.array([cy * cp, sy * cp, -sp])
    right = np.array([sy, -cy, 0.0])
    down = np.cross(fwd, right)
    return np.stack([right, down, fwd])
