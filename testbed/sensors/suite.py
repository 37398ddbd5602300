"""The sensor suite: CAN, IMU, GNSS, optionally the cameras; timing, past trajectory, faults.

Cameras: given a camera config and the map geometry, the suite owns a
:class:`~testbed.sensors.rig.CameraRig` and fills ``SensorFrame.images`` (camera name ->
[H, W, 3] uint8 RGB) every tick, with the camera faults applied and the camera's own rate
(held below the tick rate); without them ``images`` stays None and nothing else changes.

Timing: the loop ticks every ``step_s`` (0.1 s). A sensor whose rate is at or above the
tick rate (CAN and IMU at ~100 Hz) is sampled at each tick, i.e. the suite reads the latest
value; one slower than the tick holds its last sample. Latency is a delay line in whole
ticks (``round(latency_s / step_s)``); until the line has filled, the oldest sample is
returned.

Past trajectory: the *true* ego poses of the last ``past_window_s`` (3 s), from the world
state rather than from GNSS, standing for the vehicle's own trajectory estimate (the paper
builds it from wheel odometry / the vehicle trajectory, which is smooth and locally
accurate, unlike a 1.5 m CEP fix). Faults do not touch it. It is expressed in the ego frame
of the current tick.

Fault order on CAN: measure -> delay (plus CAN_DELAY) -> CAN_STUCK -> CAN_DROPOUT, so a
dropout wins over a stuck value, and a stuck value freezes what the bus delivered at onset.
"""

from __future__ import annotations

import math
import time
from collections import deque
from typing import Generic, TypeVar

import numpy as np

from testbed.datatypes import (
    CanFrame,
    DriverInput,
    FloatArray,
    GnssFrame,
    ImuFrame,
    SensorFrame,
    WorldState,
)
from testbed.scenario import FaultConfig, FaultKind, Weather
from testbed.scenario.sensors import CameraConfig, CanConfig, GnssConfig, ImuConfig
from testbed.sensors.can import CanBus
from testbed.sensors.faults import FaultEffects, FaultSchedule, bias_imu, drop_can, jump_gnss
from testbed.sensors.gnss import GnssReceiver
from testbed.sensors.imu import Imu
from testbed.sensors.rig import CameraRig
from testbed.sim.dynamics import VehicleParams
from testbed.sim.mapgeometry import MapGeometry

T = TypeVar("T")

PAST_WINDOW_S = 3.0  # the paper's past horizon


def ticks_for(duration_s: float, step_s: float) -> int:
    """Whole ticks closest to ``duration_s``."""
    return round(duration_s / step_s)


class DelayLine(Generic[T]):
    """Returns the value pushed ``ticks`` calls ago (the oldest one while filling)."""

    def __init__(self, max_ticks: int) -> None:
        if max_ticks < 0:
            raise ValueError(f"max_ticks must be >= 0, got {max_ticks}")
        self.max_ticks = max_ticks
        self._values: deque[T] = deque(maxlen=max_ticks + 1)

    def delay(self, value: T, ticks: int) -> T:
        """Pushes ``value`` and returns the value from ``ticks`` pushes ago."""
        if not 0 <= ticks <= self.max_ticks:
            raise ValueError(f"ticks must be in [0, {self.max_ticks}], got {ticks}")
        self._values.append(value)
        return self._values[max(0, len(self._values) - 1 - ticks)]


class _Hold(Generic[T]):
    """Sample-and-hold for a sensor slower than the tick: refresh every ``period`` ticks."""

    def __init__(self, period_ticks: int) -> None:
        self.period_ticks = max(1, period_ticks)
        self._count = 0
        self._value: T | None = None

    def due(self) -> bool:
        return self._value is None or self._count % self.period_ticks == 0

    def hold(self, value: T | None) -> T:
        if value is not None:
            self._value = value
        self._count += 1
        assert self._value is not None
        return self._value


class SensorSuite:
    """CAN, IMU and GNSS measured from the world state and the driver's input.

    Args:
        rng: seeded generator; each sensor gets its own child stream, so changing one
            sensor's settings does not change another's noise.
        step_s: tick length of the loop.
        vehicle: for the steering ratio.
        can, imu, gnss: sensor configs.
        faults: the scenario's faults.
        effects: fault sizes.
        past_window_s: length of the past-trajectory buffer.
        camera: camera rig settings; cameras are rendered only with ``geometry`` too.
        geometry: the map the cameras draw (``World.geometry``).
        weather: lighting preset of the cameras.
    """

    def __init__(self, rng: np.random.Generator, step_s: float = 0.1,
                 vehicle: VehicleParams | None = None, can: CanConfig | None = None,
                 imu: ImuConfig | None = None, gnss: GnssConfig | None = None,
                 faults: tuple[FaultConfig, ...] = (), effects: FaultEffects | None = None,
                 past_window_s: float = PAST_WINDOW_S, camera: CameraConfig | None = None,
                 geometry: MapGeometry | None = None,
                 weather: Weather = Weather.CLEAR) -> None:
        if not (math.isfinite(step_s) and step_s > 0.0):
            raise ValueError(f"step_s must be positive, got {step_s}")
        if not (math.isfinite(past_window_s) and past_window_s >= 0.0):
            raise ValueError(f"past_window_s must be >= 0, got {past_window_s}")
        self.step_s = step_s
        self.vehicle = vehicle or VehicleParams()
        self.can_config = can or CanConfig()
        self.imu_config = imu or ImuConfig()
        self.gnss_config = gnss or GnssConfig()
        self.schedule = FaultSchedule(faults)
        self.effects = effects or FaultEffects()
        self.past_window_s = past_window_s
        self.camera_config = camera
        self.geometry = geometry
        self.weather = weather
        self.reset(rng)

    def reset(self, rng: np.random.Generator) -> None:
        """Forgets all history (delay lines, held samples, past poses) and redraws biases."""
        # Children by index: the camera's stream (the fourth) leaves the others unchanged.
        can_rng, imu_rng, gnss_rng, camera_rng = rng.spawn(4)
        self._rig: CameraRig | None = None
        #: wall-clock seconds of the last tick's camera capture (benchmarks; 0 without)
        self.last_camera_s = 0.0
        if self.camera_config is not None and self.geometry is not None:
            self._rig = CameraRig(self.geometry, self.camera_config, self.weather, camera_rng,
                                  self.step_s)
        self._can = CanBus(self.can_config, self.vehicle.steering_ratio, can_rng)
        self._imu = Imu(self.imu_config, self.step_s, imu_rng)
        self._gnss = GnssReceiver(self.gnss_config, gnss_rng)
        hz = 1.0 / self.step_s
        self._can_hold: _Hold[CanFrame] = _Hold(round(hz / self.can_config.rate_hz))
        self._imu_hold: _Hold[ImuFrame] = _Hold(round(hz / self.imu_config.rate_hz))
        self._gnss_hold: _Hold[GnssFrame] = _Hold(round(hz / self.gnss_config.rate_hz))
        self._can_ticks = ticks_for(self.can_config.latency_s, self.step_s)
        self._can_fault_ticks = ticks_for(self.effects.can_delay_s, self.step_s)
        self._can_line: DelayLine[CanFrame] = DelayLine(self._can_ticks + self._can_fault_ticks)
        self._imu_ticks = ticks_for(self.imu_config.latency_s, self.step_s)
        self._imu_line: DelayLine[ImuFrame] = DelayLine(self._imu_ticks)
        self._gnss_ticks = ticks_for(self.gnss_config.latency_s, self.step_s)
        self._gnss_line: DelayLine[GnssFrame] = DelayLine(self._gnss_ticks)
        self._stuck_can: CanFrame | None = None
        self._past: deque[tuple[float, float, float]] = deque()  # (t, x, y), map frame
        self._last_time_s = -math.inf

    def measure(self, world: WorldState, driver: DriverInput) -> SensorFrame:
        """Measures one tick; call once per tick with increasing ``world.time_s``."""
        t = world.time_s
        if not t > self._last_time_s:
            raise ValueError(f"SensorSuite.measure: time {t} s does not advance past "
                             f"{self._last_time_s} s; call reset() for a new episode")
        self._last_time_s = t
        active = self.schedule.active(t)
        ego = world.ego

        can = self._can_hold.hold(self._can.measure(ego, driver)
                                  if self._can_hold.due() else None)
        extra = self._can_fault_ticks if FaultKind.CAN_DELAY in active else 0
        can = self._can_line.delay(can, self._can_ticks + extra)
        if FaultKind.CAN_STUCK in active:
            if self._stuck_can is None:
                self._stuck_can = can
            can = self._stuck_can
        else:
            self._stuck_can = None
        if FaultKind.CAN_DROPOUT in active:
            can = drop_can(can)

        imu = self._imu_hold.hold(self._imu.measure(ego) if self._imu_hold.due() else None)
        imu = self._imu_line.delay(imu, self._imu_ticks)
        if FaultKind.IMU_BIAS_JUMP in active:
            imu = bias_imu(imu, self.effects)

        gnss = self._gnss_hold.hold(self._gnss.measure(ego) if self._gnss_hold.due() else None)
        gnss = self._gnss_line.delay(gnss, self._gnss_ticks)
        if FaultKind.GNSS_JUMP in active:
            gnss = jump_gnss(gnss, self.effects)

        past_xy, past_t = self._past_in_ego_frame(world)
        faults = tuple(k.value for k in active)
        t0 = time.perf_counter()
        images = self._rig.capture(world, faults) if self._rig is not None else None
        self.last_camera_s = time.perf_counter() - t0
        return SensorFrame(time_s=t, can=can, imu=imu, gnss=gnss, past_xy_ego=past_xy,
                           past_times_s=past_t, images=images, faults_active=faults)

    def _past_in_ego_frame(self, world: WorldState) -> tuple[FloatArray, FloatArray]:
        ego, t = world.ego, world.time_s
        self._past.append((t, ego.x_m, ego.y_m))
        # A small tolerance keeps the sample exactly past_window_s old despite float ticks.
        while t - self._past[0][0] > self.past_window_s + 1e-6:
            self._past.popleft()
        hist = np.array(self._past, dtype=np.float64)  # [N, 3]: t, x, y
        dx, dy = hist[:, 1] - ego.x_m, hist[:, 2] - ego.y_m
        c, s = math.cos(ego.heading_rad), math.sin(ego.heading_rad)
        xy = np.stack([c * dx + s * dy, -s * dx + c * dy], axis=1)  # [N, 2]
        times = hist[:, 0] - t
        times[-1] = 0.0
        return xy, times
