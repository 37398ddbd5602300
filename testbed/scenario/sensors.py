"""The sensors' configurations, as scenario files give them (``sensors:`` in a scenario):
CAN, IMU, GNSS and the camera rig, with their defaults and where the defaults come from
(the models themselves are in ``testbed.sensors``; their docstrings cite the figures).

Camera angles are degrees (named ``_deg``): scenario files are edited by people.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

from pydantic import ConfigDict

#: The fastest sensor rate and the longest latency a scenario may ask for (a CAN bus
#: sends at about 100 Hz, cameras at 10 to 60 Hz; latencies are milliseconds).
MAX_RATE_HZ = 10_000.0
MAX_LATENCY_S = 10.0


def _check_bounded(owner: str, rate_hz: float, latency_s: float) -> None:
    if rate_hz > MAX_RATE_HZ:
        raise ValueError(f"{owner}.rate_hz: must be <= {MAX_RATE_HZ:g}, got {rate_hz}")
    if latency_s > MAX_LATENCY_S:
        raise ValueError(f"{owner}.latency_s: must be <= {MAX_LATENCY_S:g}, got {latency_s}")

# --- camera ------------------------------------------------------------------------------

_STRICT = ConfigDict(extra="forbid")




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
        if not (math.isfinite(self.rate_hz) and 0.0 < self.rate_hz <= MAX_RATE_HZ):
            raise ValueError(f"rate_hz: must be in (0, {MAX_RATE_HZ:g}], got {self.rate_hz}")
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


# --- can ---------------------------------------------------------------------------------

STEERING_RESOLUTION_RAD = math.radians(0.1)


PEDAL_RESOLUTION = 1.0 / 250.0


WHEEL_SPEED_RESOLUTION_MPS = 0.01


class SteeringSource(StrEnum):
    """Where the steering-wheel angle sensor reads from."""

    # The column is mechanically coupled to the rack: the SAS sees the road-wheel angle
    # times the steering ratio, including any co-pilot correction and the slew-rate lag.
    ROAD_WHEEL = "road_wheel"
    # The driver's commanded hand-wheel angle (a steer-by-wire car's hand-wheel sensor).
    DRIVER = "driver"


def _check_non_negative(owner: str, **values: float) -> None:
    for name, v in values.items():
        if not (math.isfinite(v) and v >= 0.0):
            raise ValueError(f"{owner}.{name}: must be a finite number >= 0, got {v}")


@dataclass(frozen=True, slots=True)
class CanConfig:
    """CAN signal model (see the module docstring for where the defaults come from).

    Attributes:
        steering_resolution_rad: steering-wheel angle LSB.
        pedal_resolution: gas and brake pedal LSB (fraction of full travel).
        wheel_speed_resolution_mps: wheel speed LSB.
        steering_noise_std_rad, wheel_speed_noise_std_mps: white noise before quantising.
        steering_source: what the steering-angle sensor measures.
        rate_hz: update rate of the signals; at or above the tick rate they are sampled at
            every tick, below it the last value is held.
        latency_s: transport delay, rounded to whole ticks.
    """

    __pydantic_config__ = ConfigDict(extra="forbid")  # scenario files: unknown key = error

    steering_resolution_rad: float = STEERING_RESOLUTION_RAD
    pedal_resolution: float = PEDAL_RESOLUTION
    wheel_speed_resolution_mps: float = WHEEL_SPEED_RESOLUTION_MPS
    steering_noise_std_rad: float = 0.0
    wheel_speed_noise_std_mps: float = 0.0
    steering_source: SteeringSource = SteeringSource.ROAD_WHEEL
    rate_hz: float = 100.0
    latency_s: float = 0.0

    def __post_init__(self) -> None:
        _check_non_negative("CanConfig", steering_noise_std_rad=self.steering_noise_std_rad,
                            wheel_speed_noise_std_mps=self.wheel_speed_noise_std_mps,
                            latency_s=self.latency_s)
        for name in ("steering_resolution_rad", "pedal_resolution",
                     "wheel_speed_resolution_mps", "rate_hz"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"CanConfig.{name}: must be a positive number, got {v}")
        _check_bounded("CanConfig", self.rate_hz, self.latency_s)


# --- gnss --------------------------------------------------------------------------------

CEP_TO_SIGMA = 1.0 / math.sqrt(2.0 * math.log(2.0))


@dataclass(frozen=True, slots=True)
class GnssConfig:
    """GNSS error model (see the module docstring for where the defaults come from).

    Attributes:
        cep_m: horizontal circular error probable (50 %).
        heading_noise_std_rad: heading white noise.
        rate_hz: fix rate; below the tick rate the last fix is held.
        latency_s: fix latency, rounded to whole ticks.
    """

    __pydantic_config__ = ConfigDict(extra="forbid")  # scenario files: unknown key = error

    cep_m: float = 1.5
    heading_noise_std_rad: float = math.radians(1.0)
    rate_hz: float = 10.0
    latency_s: float = 0.1

    def __post_init__(self) -> None:
        for name in ("cep_m", "heading_noise_std_rad", "latency_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"GnssConfig.{name}: must be a finite number >= 0, got {v}")
        if not (math.isfinite(self.rate_hz) and 0.0 < self.rate_hz <= MAX_RATE_HZ):
            raise ValueError(f"GnssConfig.rate_hz: must be in (0, {MAX_RATE_HZ:g}], got "
                             f"{self.rate_hz}")
        if self.latency_s > MAX_LATENCY_S:
            raise ValueError(f"GnssConfig.latency_s: must be <= {MAX_LATENCY_S:g}, got "
                             f"{self.latency_s}")

    @property
    def position_sigma_m(self) -> float:
        """Per-axis standard deviation of the position error."""
        return self.cep_m * CEP_TO_SIGMA


CONSUMER_GNSS = GnssConfig()


RTK_GNSS = GnssConfig(cep_m=0.02, heading_noise_std_rad=math.radians(0.2))


# --- imu ---------------------------------------------------------------------------------

G_MPS2 = 9.80665


@dataclass(frozen=True, slots=True)
class ImuConfig:
    """IMU noise and bias (see the module docstring for where the defaults come from).

    Attributes:
        gyro_noise_density_radps_rthz: yaw-rate white-noise density, rad/s/sqrt(Hz).
        accel_noise_density_mps2_rthz: acceleration white-noise density, m/s^2/sqrt(Hz).
        gyro_bias_std_radps: standard deviation of the constant yaw-rate bias.
        accel_bias_std_mps2: standard deviation of each constant acceleration bias.
        speed_noise_std_mps: white noise of the speed channel.
        rate_hz: update rate (sampled at the tick when at or above the tick rate).
        latency_s: output delay, rounded to whole ticks (MEMS filters: a few ms, so 0).
    """

    __pydantic_config__ = ConfigDict(extra="forbid")  # scenario files: unknown key = error

    gyro_noise_density_radps_rthz: float = math.radians(0.015)
    accel_noise_density_mps2_rthz: float = 200e-6 * G_MPS2
    gyro_bias_std_radps: float = math.radians(0.1)
    accel_bias_std_mps2: float = 0.010 * G_MPS2
    speed_noise_std_mps: float = 0.02
    rate_hz: float = 100.0
    latency_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("gyro_noise_density_radps_rthz", "accel_noise_density_mps2_rthz",
                     "gyro_bias_std_radps", "accel_bias_std_mps2", "speed_noise_std_mps",
                     "latency_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"ImuConfig.{name}: must be a finite number >= 0, got {v}")
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0.0):
            raise ValueError(f"ImuConfig.rate_hz: must be positive, got {self.rate_hz}")
        _check_bounded("ImuConfig", self.rate_hz, self.latency_s)


IDEAL_IMU = ImuConfig(0.0, 0.0, 0.0, 0.0, 0.0)
