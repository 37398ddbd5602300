"""IMU model: yaw rate and accelerations with white noise and a constant per-episode bias.

Defaults are *typical datasheet orders of magnitude* for automotive MEMS IMUs (e.g. the
ESC-grade six-axis parts of the major suppliers), not the figures of one part:
    gyro rate-noise density 0.015 deg/s/sqrt(Hz): datasheets give ~0.01 to 0.02.
    accelerometer noise density 200 ug/sqrt(Hz): datasheets give ~100 to 300.
    gyro bias 0.1 deg/s (1 sigma, drawn once per episode): the residual offset after the
        vehicle's standstill offset compensation; raw zero-rate offsets are up to ~0.5 to
        1 deg/s, in-run bias instability is a few deg/h (negligible over an episode, hence a
        constant bias and no random walk).
    accelerometer bias 10 mg (1 sigma): raw zero-g offsets are ~10 to 40 mg; calibrated
        in the car, and road slope adds more in reality.
    speed noise 0.02 m/s: the speed channel is wheel odometry, quantised on the bus at
        0.01 m/s (see can.py); a small white noise stands in for tyre-radius error.
A sample averaged over the tick T has standard deviation density / sqrt(T) (the Allan
deviation of white noise, IEEE Std 952 convention, the one behind the datasheet conversion
ARW [deg/sqrt(h)] = 60 x density): 0.047 deg/s and 6.2 mm/s^2 at 0.1 s. Reading the
density as one-sided instead would give 1/sqrt(2) of that; the larger value is kept.
The IMU samples at ~100 Hz or more; the loop samples it at the tick.
"""

from __future__ import annotations

import math

import numpy as np

from testbed.datatypes import EgoState, ImuFrame
from testbed.scenario.sensors import ImuConfig


class Imu:
    """Measures yaw rate, accelerations and speed; the bias is drawn once, at creation."""

    def __init__(self, config: ImuConfig, step_s: float, rng: np.random.Generator) -> None:
        if not (math.isfinite(step_s) and step_s > 0.0):
            raise ValueError(f"step_s must be positive, got {step_s}")
        self.config = config
        self._rng = rng
        self.gyro_noise_std_radps = config.gyro_noise_density_radps_rthz / math.sqrt(step_s)
        self.accel_noise_std_mps2 = config.accel_noise_density_mps2_rthz / math.sqrt(step_s)
        # [yaw rate, accel long, accel lat]
        self.bias = rng.standard_normal(3) * np.array(
            [config.gyro_bias_std_radps, config.accel_bias_std_mps2, config.accel_bias_std_mps2])

    def measure(self, ego: EgoState) -> ImuFrame:
        """Returns the noisy, biased measurement of this instant."""
        n = self._rng.standard_normal(4)
        c = self.config
        return ImuFrame(
            yaw_rate_radps=float(ego.yaw_rate_radps + self.bias[0]
                                 + self.gyro_noise_std_radps * n[0]),
            accel_long_mps2=float(ego.accel_long_mps2 + self.bias[1]
                                  + self.accel_noise_std_mps2 * n[1]),
            accel_lat_mps2=float(ego.accel_lat_mps2 + self.bias[2]
                                 + self.accel_noise_std_mps2 * n[2]),
            speed_mps=max(0.0, float(ego.speed_mps + c.speed_noise_std_mps * n[3])),
        )
