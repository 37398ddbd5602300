"""Sensor faults: which are active when, and what each does to a frame.

A fault is active for ``onset_s <= t < onset_s + duration_s`` (with a 1e-9 s tolerance so
that ticks computed as k * step_s land on the intended side of each edge).

Effects (sizes in ``FaultEffects``):
    CAN_DROPOUT: the CAN frame is lost: valid=False, every value NaN.
    CAN_STUCK: the CAN values freeze at the frame delivered at onset (state kept by the
        suite, since it needs memory).
    CAN_DELAY: extra CAN latency while active (``can_delay_s``).
    IMU_BIAS_JUMP: a bias step on yaw rate and both accelerations.
    GNSS_JUMP: a position offset; valid stays True, since a receiver that knew would not
        report the fix.
    Camera kinds (blackout, frozen, garbage frame) are passed through in ``faults_active``
    for the renderer to apply.
The default sizes are design choices, sized to be clearly visible to the predictor, not
figures from a failure statistic: 0.5 s extra CAN latency (five ticks), a 0.05 rad/s
(~2.9 deg/s) yaw-rate and 0.5 m/s^2 acceleration bias step (about an order of magnitude
above the nominal biases in imu.py), and a 10 m GNSS jump (the order of the urban multipath
jumps consumer receivers are known for; no source value is claimed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from testbed.datatypes import CanFrame, GnssFrame, ImuFrame, require_finite
from testbed.scenario import FaultConfig, FaultKind

_EDGE_TOL_S = 1e-9
NAN = math.nan


@dataclass(frozen=True, slots=True)
class FaultEffects:
    """How large each fault is.

    Attributes:
        can_delay_s: extra CAN latency during CAN_DELAY, rounded to whole ticks.
        imu_yaw_bias_step_radps: yaw-rate bias added during IMU_BIAS_JUMP.
        imu_accel_bias_step_mps2: bias added to both accelerations during IMU_BIAS_JUMP.
        gnss_jump_x_m, gnss_jump_y_m: map-frame offset added during GNSS_JUMP.
    """

    can_delay_s: float = 0.5
    imu_yaw_bias_step_radps: float = 0.05
    imu_accel_bias_step_mps2: float = 0.5
    gnss_jump_x_m: float = 10.0
    gnss_jump_y_m: float = 0.0

    def __post_init__(self) -> None:
        require_finite("FaultEffects", self, (
            "can_delay_s", "imu_yaw_bias_step_radps", "imu_accel_bias_step_mps2",
            "gnss_jump_x_m", "gnss_jump_y_m"))
        if self.can_delay_s < 0.0:
            raise ValueError(f"FaultEffects.can_delay_s must be >= 0, got {self.can_delay_s}")


class FaultSchedule:
    """Decides which faults are active at a time."""

    def __init__(self, faults: tuple[FaultConfig, ...]) -> None:
        self.faults = tuple(faults)

    def active(self, time_s: float) -> tuple[FaultKind, ...]:
        """Kinds active at ``time_s``, each once, in the order the faults were given."""
        kinds: list[FaultKind] = []
        for f in self.faults:
            on = f.onset_s - _EDGE_TOL_S <= time_s < f.onset_s + f.duration_s - _EDGE_TOL_S
            if on and f.kind not in kinds:
                kinds.append(f.kind)
        return tuple(kinds)


def drop_can(frame: CanFrame) -> CanFrame:
    """The frame as seen when it was lost on the bus."""
    del frame
    return CanFrame(NAN, NAN, NAN, NAN, valid=False)


def bias_imu(frame: ImuFrame, effects: FaultEffects) -> ImuFrame:
    """Adds the bias step (NaN in, NaN out: an invalid frame stays invalid)."""
    return replace(frame,
                   yaw_rate_radps=frame.yaw_rate_radps + effects.imu_yaw_bias_step_radps,
                   accel_long_mps2=frame.accel_long_mps2 + effects.imu_accel_bias_step_mps2,
                   accel_lat_mps2=frame.accel_lat_mps2 + effects.imu_accel_bias_step_mps2)


def jump_gnss(frame: GnssFrame, effects: FaultEffects) -> GnssFrame:
    """Adds the position jump; the fix stays valid."""
    return replace(frame, x_m=frame.x_m + effects.gnss_jump_x_m,
                   y_m=frame.y_m + effects.gnss_jump_y_m)
