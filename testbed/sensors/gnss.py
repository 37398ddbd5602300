"""GNSS receiver: map-frame position and heading with white noise.

Defaults, *typical* figures rather than one receiver's datasheet:
    CONSUMER_GNSS: 1.5 m CEP horizontal (consumer single-band receivers quote ~1.5 to
        2.5 m CEP in open sky), heading (course over ground) 1 deg, 10 Hz, 0.1 s latency
        (fix latency of consumer receivers is ~50 to 100 ms).
    RTK_GNSS: 0.02 m horizontal (RTK fixed solutions quote ~1 cm + 1 ppm), heading
        0.2 deg (dual-antenna), 10 Hz, 0.1 s latency.
CEP is the radius holding half of the fixes; for an isotropic Gaussian error the per-axis
sigma is CEP / sqrt(2 ln 2) = CEP / 1.1774. The noise is white here; a real receiver's
error is correlated over seconds to minutes (a simplification, stated).
"""

from __future__ import annotations

import math

import numpy as np

from testbed.datatypes import EgoState, GnssFrame
from testbed.scenario.sensors import GnssConfig


def wrap_angle(a: float) -> float:
    """Wraps an angle to (-pi, pi]."""
    w = math.remainder(a, 2.0 * math.pi)
    return math.pi if w == -math.pi else w


class GnssReceiver:
    """Measures one fix."""

    def __init__(self, config: GnssConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._rng = rng

    def measure(self, ego: EgoState) -> GnssFrame:
        """Returns a noisy fix of the ego's box centre and heading."""
        n = self._rng.standard_normal(3)
        s = self.config.position_sigma_m
        return GnssFrame(
            x_m=float(ego.x_m + s * n[0]),
            y_m=float(ego.y_m + s * n[1]),
            heading_rad=wrap_angle(ego.heading_rad + self.config.heading_noise_std_rad * n[2]),
        )
