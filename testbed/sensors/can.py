"""CAN bus signals: steering-wheel angle, pedal positions and wheel speed.

Defaults are *typical* figures for passenger-car CAN signals, not from one vehicle's DBC:
    steering-wheel angle resolution 0.1 deg/bit: a common resolution of steering-angle
        sensor (SAS) messages, e.g. VW MQB ``LWI_01.LWI_Lenkradwinkel`` is 13 bit at
        0.1 deg/bit in the public opendbc ``vw_mqb`` DBC; other makes use other values.
    pedal resolution 1/250 (0.4 %/bit): an 8-bit pedal signal scaled to 0..100 % with
        0.4 %/bit, as common for accelerator-pedal-position signals (J1939's SPN 91 uses
        exactly 0.4 %/bit).
    wheel speed resolution 0.01 m/s (0.036 km/h): a typical order for 16-bit wheel-speed
        signals (roughly 0.01 to 0.06 km/h per bit across makes); not one vehicle's figure.
    noise: 0 on every channel by default, since CAN signals are digital and their error is
        dominated by quantisation; configurable.
The bus sends these at ~100 Hz in a real car; the loop ticks at 10 Hz, so the suite samples
the latest value at the tick (see ``suite.py``). Bus latency (~10 ms) is below one tick,
hence ``latency_s = 0`` by default.
"""

from __future__ import annotations

import math

import numpy as np

from testbed.datatypes import CanFrame, DriverInput, EgoState
from testbed.scenario.sensors import CanConfig, SteeringSource


def quantise(value: float, resolution: float) -> float:
    """Rounds ``value`` to the nearest multiple of ``resolution`` (NaN stays NaN).

    >>> quantise(0.123, 0.1)
    0.1
    """
    return float(np.round(value / resolution) * resolution)


class CanBus:
    """Measures the CAN signals of one instant."""

    def __init__(self, config: CanConfig, steering_ratio: float,
                 rng: np.random.Generator) -> None:
        if not (math.isfinite(steering_ratio) and steering_ratio > 0.0):
            raise ValueError(f"steering_ratio must be positive, got {steering_ratio}")
        self.config = config
        self.steering_ratio = steering_ratio
        self._rng = rng

    def measure(self, ego: EgoState, driver: DriverInput) -> CanFrame:
        """Returns the quantised (and, if configured, noisy) signals for this instant."""
        c = self.config
        if c.steering_source is SteeringSource.ROAD_WHEEL:
            swa = ego.road_wheel_angle_rad * self.steering_ratio
        else:
            swa = driver.steering_wheel_angle_rad
        # Always draw both, so the random stream does not depend on the noise settings.
        n_swa, n_v = self._rng.standard_normal(2)
        swa += c.steering_noise_std_rad * n_swa
        speed = max(0.0, ego.speed_mps + c.wheel_speed_noise_std_mps * n_v)
        return CanFrame(
            steering_wheel_angle_rad=quantise(swa, c.steering_resolution_rad),
            gas=min(1.0, quantise(driver.gas, c.pedal_resolution)),
            brake=min(1.0, quantise(driver.brake, c.pedal_resolution)),
            wheel_speed_mps=quantise(speed, c.wheel_speed_resolution_mps),
        )
