"""The pinhole model: where each camera sits and what it sees (the rig's configuration,
``CameraConfig``, is in ``testbed.scenario.sensors``).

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
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from testbed.datatypes import FloatArray
from testbed.scenario.sensors import CameraMount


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
