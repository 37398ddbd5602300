"""Value types passed between the stages of the closed loop.

Units are SI throughout: metres, seconds, radians, m/s, m/s^2.

Frames:
    map frame: the network's Cartesian frame (SUMO's x east, y north), metres.
    heading: radians, counter-clockwise from the map's +x axis, wrapped to (-pi, pi].
    ego frame: origin at the ego's box centre, x forward along its heading, y to the left.

Positions of road users are the centre of their footprint box (not SUMO's front bumper).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def _frozen_array(values: object, shape_tail: tuple[int, ...], name: str) -> FloatArray:
    # No copy when handed a float64 array: it is frozen in place (the hot path builds
    # fresh arrays every tick).
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 1 + len(shape_tail) or arr.shape[1:] != shape_tail:
        raise ValueError(f"{name}: expected shape [N, {', '.join(map(str, shape_tail))}]"
                         f" got {arr.shape}")
    arr.setflags(write=False)
    return arr


def require_finite(owner: str, obj: object, names: tuple[str, ...]) -> None:
    """Raise ValueError naming the first of ``names`` on ``obj`` that is not finite."""
    for name in names:
        value = getattr(obj, name)
        if not math.isfinite(value):
            raise ValueError(f"{owner}.{name} must be finite, got {value}")


class VehicleSignal(enum.IntFlag):
    """Signal lamps of a road user, bit-compatible with SUMO's vehicle signal bits."""

    NONE = 0
    BLINKER_RIGHT = 1
    BLINKER_LEFT = 2
    BLINKER_EMERGENCY = 4
    BRAKE_LIGHT = 8


@dataclass(frozen=True, slots=True)
class EgoState:
    """State of the ego car.

    Attributes:
        x_m, y_m: box centre in the map frame.
        heading_rad: heading in the map frame.
        speed_mps: longitudinal speed (never negative: the ego does not reverse).
        yaw_rate_radps: d(heading)/dt.
        accel_long_mps2: longitudinal acceleration.
        accel_lat_mps2: lateral (centripetal) acceleration, positive to the left.
        road_wheel_angle_rad: front road-wheel steering angle, positive to the left.
        length_m, width_m: footprint box.
    """

    x_m: float
    y_m: float
    heading_rad: float
    speed_mps: float
    yaw_rate_radps: float = 0.0
    accel_long_mps2: float = 0.0
    accel_lat_mps2: float = 0.0
    road_wheel_angle_rad: float = 0.0
    length_m: float = 4.6
    width_m: float = 1.85

    def __post_init__(self) -> None:
        require_finite("EgoState", self, (
            "x_m", "y_m", "heading_rad", "speed_mps", "yaw_rate_radps", "accel_long_mps2",
            "accel_lat_mps2", "road_wheel_angle_rad"))
        if self.speed_mps < 0.0:
            raise ValueError(f"EgoState.speed_mps must be >= 0, got {self.speed_mps}")
        if self.length_m <= 0.0 or self.width_m <= 0.0:
            raise ValueError("EgoState footprint must be positive")


@dataclass(frozen=True, slots=True, eq=False)
class RoadUsers:
    """Every road user other than the ego, as arrays over users (struct of arrays).

    Attributes:
        ids: user ids, length N.
        xy_m: [N, 2] box centres in the map frame.
        heading_rad: [N] headings.
        speed_mps: [N] speeds.
        accel_mps2: [N] longitudinal accelerations.
        length_m, width_m: [N] footprint boxes.
        signals: [N] int, VehicleSignal bits.
        lane_ids: length N, the lane each user is on ('' when unknown); map matching of
            the simulator, which the synthetic drivers use as "which lane I see it in".
        lane_pos_m: [N] distance of the box *front* from the start of that lane.
        kinds: length N, e.g. 'passenger', 'truck', 'motorcycle'.
    """

    ids: tuple[str, ...]
    xy_m: FloatArray
    heading_rad: FloatArray
    speed_mps: FloatArray
    accel_mps2: FloatArray
    length_m: FloatArray
    width_m: FloatArray
    signals: npt.NDArray[np.int64]
    lane_ids: tuple[str, ...]
    lane_pos_m: FloatArray
    kinds: tuple[str, ...]

    def __post_init__(self) -> None:
        n = len(self.ids)
        object.__setattr__(self, "xy_m", _frozen_array(self.xy_m, (2,), "RoadUsers.xy_m"))
        for name in ("heading_rad", "speed_mps", "accel_mps2", "length_m", "width_m",
                     "lane_pos_m"):
            arr = _frozen_array(getattr(self, name), (), f"RoadUsers.{name}")
            if arr.shape != (n,):
                raise ValueError(f"RoadUsers.{name}: expected shape [{n}], got {arr.shape}")
            object.__setattr__(self, name, arr)
        sig = np.asarray(self.signals, dtype=np.int64)
        sig.setflags(write=False)
        object.__setattr__(self, "signals", sig)
        if self.xy_m.shape[0] != n or sig.shape != (n,):
            raise ValueError("RoadUsers: arrays disagree with len(ids)")
        if len(self.lane_ids) != n or len(self.kinds) != n:
            raise ValueError("RoadUsers: lane_ids/kinds disagree with len(ids)")

    def __len__(self) -> int:
        return len(self.ids)

    @staticmethod
    def empty() -> RoadUsers:
        z = np.zeros(0)
        return RoadUsers((), np.zeros((0, 2)), z, z, z, z, z, np.zeros(0, np.int64), (), z, ())


@dataclass(frozen=True, slots=True)
class TrafficSignal:
    """State of one signal controller: one character per controlled link, SUMO's
    convention ('G' protected green, 'g' permissive green, 'y' amber, 'r' red, ...)."""

    id: str
    state: str


@dataclass(frozen=True, slots=True)
class WorldState:
    """Everything the simulator knows at one tick, in the map frame.

    Attributes:
        time_s: simulated time since the ego entered the scene.
        ego: the ego car.
        others: every other road user.
        signals: traffic-signal controllers, keyed by id.
        ego_lane_id: the lane the simulator maps the ego to ('' when off any lane).
    """

    time_s: float
    ego: EgoState
    others: RoadUsers
    signals: tuple[TrafficSignal, ...] = ()
    ego_lane_id: str = ""

    def signal(self, tls_id: str) -> str:
        for s in self.signals:
            if s.id == tls_id:
                return s.state
        raise KeyError(tls_id)


@dataclass(frozen=True, slots=True)
class DriverInput:
    """What the human (or a policy standing in for one) does with the controls.

    Attributes:
        steering_wheel_angle_rad: hand-wheel angle, positive to the left.
        gas: accelerator pedal travel, 0 (released) to 1 (floored).
        brake: brake pedal travel, 0 (released) to 1 (full braking).
    """

    steering_wheel_angle_rad: float
    gas: float
    brake: float

    def __post_init__(self) -> None:
        if not math.isfinite(self.steering_wheel_angle_rad):
            raise ValueError("DriverInput.steering_wheel_angle_rad must be finite")
        for name in ("gas", "brake"):
            v = getattr(self, name)
            if not (0.0 <= v <= 1.0):
                raise ValueError(f"DriverInput.{name} must be in [0, 1], got {v}")


@dataclass(frozen=True, slots=True)
class AppliedControl:
    """What the vehicle executes this tick, after any co-pilot correction.

    Attributes:
        road_wheel_angle_rad: commanded front road-wheel angle, positive to the left.
        accel_mps2: commanded longitudinal acceleration (negative brakes).
    """

    road_wheel_angle_rad: float
    accel_mps2: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.road_wheel_angle_rad) and math.isfinite(self.accel_mps2)):
            raise ValueError("AppliedControl must be finite")


class Outcome(enum.StrEnum):
    """How an episode ended."""

    GOAL = "goal"
    COLLISION = "collision"
    OFFROAD = "offroad"
    TIMEOUT = "timeout"


class Manoeuvre(enum.StrEnum):
    """What the ego does at the junction, derived from its entry and exit headings."""

    LEFT = "left"
    RIGHT = "right"
    STRAIGHT = "straight"
    U_TURN = "u_turn"


@dataclass(frozen=True, slots=True)
class TickRecord:
    """One row of the episode's state trace."""

    time_s: float
    ego: EgoState
    driver: DriverInput
    control: AppliedControl
    ttc_s: float
    n_others: int
    extras: dict[str, float] = field(default_factory=dict)


def _nan_only_if_invalid(owner: str, valid: bool, values: dict[str, float]) -> None:
    # The one rule for sensor frames: NaN is the "no measurement" marker and may appear only
    # when the frame says it is invalid. inf is never a measurement.
    for name, v in values.items():
        if math.isinf(v) or (math.isnan(v) and valid):
            raise ValueError(f"{owner}.{name} must be finite while valid=True, got {v}")


@dataclass(frozen=True, slots=True)
class CanFrame:
    """Vehicle CAN signals as the bus delivers them (quantised, possibly delayed).

    Attributes:
        steering_wheel_angle_rad: hand-wheel angle, positive to the left.
        gas: accelerator pedal position, 0 to 1 (quantised).
        brake: brake pedal position, 0 to 1 (quantised).
        wheel_speed_mps: vehicle speed from the wheel-speed sensors.
        valid: False when the frame was lost (e.g. a CAN dropout); then every value is NaN
            and consumers must not use them. While valid, every value is finite.
    """

    steering_wheel_angle_rad: float
    gas: float
    brake: float
    wheel_speed_mps: float
    valid: bool = True

    def __post_init__(self) -> None:
        _nan_only_if_invalid("CanFrame", self.valid, {
            "steering_wheel_angle_rad": self.steering_wheel_angle_rad, "gas": self.gas,
            "brake": self.brake, "wheel_speed_mps": self.wheel_speed_mps})


@dataclass(frozen=True, slots=True)
class ImuFrame:
    """Inertial measurements in the ego frame.

    Attributes:
        yaw_rate_radps: yaw rate, positive counter-clockwise (turning left).
        accel_long_mps2: longitudinal acceleration, positive forward.
        accel_lat_mps2: lateral acceleration, positive to the left.
        speed_mps: vehicle speed (wheel odometry, as the paper's "IMU" input uses it).
        valid: False when no measurement is available; then values may be NaN. While
            valid, every value is finite (a bias fault keeps it valid: wrong, not missing).
    """

    yaw_rate_radps: float
    accel_long_mps2: float
    accel_lat_mps2: float
    speed_mps: float
    valid: bool = True

    def __post_init__(self) -> None:
        _nan_only_if_invalid("ImuFrame", self.valid, {
            "yaw_rate_radps": self.yaw_rate_radps, "accel_long_mps2": self.accel_long_mps2,
            "accel_lat_mps2": self.accel_lat_mps2, "speed_mps": self.speed_mps})


@dataclass(frozen=True, slots=True)
class GnssFrame:
    """A GNSS fix in the map frame.

    Attributes:
        x_m, y_m: antenna position (taken as the box centre) in the map frame.
        heading_rad: heading in the map frame, wrapped to (-pi, pi].
        valid: False when there is no fix; then values may be NaN. A GNSS jump fault keeps
            valid=True on purpose: the receiver does not know it is wrong.
    """

    x_m: float
    y_m: float
    heading_rad: float
    valid: bool = True

    def __post_init__(self) -> None:
        _nan_only_if_invalid("GnssFrame", self.valid, {
            "x_m": self.x_m, "y_m": self.y_m, "heading_rad": self.heading_rad})


@dataclass(frozen=True, slots=True, eq=False)
class SensorFrame:
    """Everything the sensors deliver at one tick.

    Attributes:
        time_s: the tick's simulated time (WorldState.time_s).
        can, imu, gnss: the frames of each sensor, faults applied; check ``valid``.
        past_xy_ego: [N, 2] past ego positions in the ego frame at this tick (x forward,
            y left), oldest first; the last row is the current tick, (0, 0). N >= 1.
        past_times_s: [N] times of those positions relative to this tick (<= 0, strictly
            increasing, last entry 0).
        images: camera images keyed by camera name, or None until the renderer fills them.
        faults_active: values of the FaultKinds active at this tick (camera kinds too, for
            the renderer to apply).
    """

    time_s: float
    can: CanFrame
    imu: ImuFrame
    gnss: GnssFrame
    past_xy_ego: FloatArray
    past_times_s: FloatArray
    images: dict[str, npt.NDArray[np.uint8]] | None = None
    faults_active: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not math.isfinite(self.time_s):
            raise ValueError(f"SensorFrame.time_s must be finite, got {self.time_s}")
        xy = _frozen_array(self.past_xy_ego, (2,), "SensorFrame.past_xy_ego")
        times = _frozen_array(self.past_times_s, (), "SensorFrame.past_times_s")
        n = xy.shape[0]
        if n < 1 or times.shape != (n,):
            raise ValueError(f"SensorFrame.past_times_s: expected shape [{n}] with N >= 1, "
                             f"got {times.shape}")
        if not (np.all(np.isfinite(xy)) and np.all(np.isfinite(times))):
            raise ValueError("SensorFrame past trajectory must be finite")
        if times[-1] != 0.0 or np.any(np.diff(times) <= 0.0):
            raise ValueError("SensorFrame.past_times_s must be strictly increasing, ending at 0")
        object.__setattr__(self, "past_xy_ego", xy)
        object.__setattr__(self, "past_times_s", times)


@dataclass(frozen=True, slots=True, eq=False)
class Prediction:
    """Where the driver is taking the ego over the next seconds, and how far to trust it.

    Everything is in the ego frame at ``time_s`` (x forward, y left, metres), at the
    horizons ``horizons_s`` (seconds after ``time_s``, strictly increasing, > 0).

    Attributes:
        time_s: the tick the prediction was made at.
        horizons_s: [H] horizons.
        experts: names of the experts, e.g. ("variational", "odometry"); length E.
        mean_xy: [E, H, 2] each expert's mean (most likely) future positions.
        samples_xy: [S, H, 2] samples of the future positions from the arbiter's choice
            (S may be 0 when no expert is stochastic; then use ``best_xy`` and ``best_error_m``).
        error_m: [E, H] the confidence estimator's expected L2 error of each expert.
        chosen: [H] int, the arbiter's expert per horizon (lowest estimated error).
        uncertain: [H] bool, True where even the chosen expert's estimate is at or above
            the arbiter's threshold.
    """

    time_s: float
    horizons_s: FloatArray
    experts: tuple[str, ...]
    mean_xy: FloatArray
    samples_xy: FloatArray
    error_m: FloatArray
    chosen: npt.NDArray[np.int64]
    uncertain: npt.NDArray[np.bool_]

    def __post_init__(self) -> None:
        h = np.asarray(self.horizons_s, dtype=np.float64)
        n_h, n_e = h.shape[0], len(self.experts)
        checks = ((self.mean_xy, (n_e, n_h, 2), "mean_xy"), (self.error_m, (n_e, n_h), "error_m"),
                  (self.chosen, (n_h,), "chosen"), (self.uncertain, (n_h,), "uncertain"))
        for arr, shape, name in checks:
            if np.shape(arr) != shape:
                raise ValueError(f"Prediction.{name}: expected shape {list(shape)}, "
                                 f"got {list(np.shape(arr))}")
        s = np.asarray(self.samples_xy, dtype=np.float64)
        if s.ndim != 3 or s.shape[1:] != (n_h, 2):
            raise ValueError(f"Prediction.samples_xy: expected shape [S, {n_h}, 2], got "
                             f"{list(s.shape)}")
        if n_h == 0 or not (np.all(np.isfinite(h)) and h[0] > 0 and np.all(np.diff(h) > 0)):
            raise ValueError("Prediction.horizons_s must be finite, > 0 and increasing")
        dtypes: tuple[tuple[str, type[np.generic]], ...] = (
            ("horizons_s", np.float64), ("mean_xy", np.float64), ("samples_xy", np.float64),
            ("error_m", np.float64), ("chosen", np.int64), ("uncertain", np.bool_))
        for name, dtype in dtypes:
            frozen: npt.NDArray[np.generic] = np.array(getattr(self, name), dtype=dtype)
            frozen.setflags(write=False)
            object.__setattr__(self, name, frozen)

    @property
    def best_xy(self) -> FloatArray:
        """[H, 2] the chosen expert's mean position at each horizon."""
        return self.mean_xy[self.chosen, np.arange(len(self.horizons_s))]

    @property
    def best_error_m(self) -> FloatArray:
        """[H] the chosen expert's estimated error at each horizon."""
        return self.error_m[self.chosen, np.arange(len(self.horizons_s))]


class GateAction(enum.StrEnum):
    """What the co-pilot does with the driver's input at one tick."""

    PASS = "pass"  # the driver's input goes through unchanged
    WARN = "warn"  # risk is high but the prediction is not trusted: alert only
    INTERVENE = "intervene"  # risk is high and the prediction is trusted: the MPC corrects


@dataclass(frozen=True, slots=True)
class Risk:
    """The risk monitor's estimate at one tick.

    Attributes:
        time_s: the tick.
        p_collision: share of the predicted driver trajectories (samples, or the chosen
            expert's mean spread by its estimated error) whose footprint overlaps a road
            user's predicted footprint at some horizon, in [0, 1].
        p_collision_hold: the same for the driver's current input held over the horizon.
        min_ttc_s: the smaller of the constant-velocity time-to-collision and the first
            horizon by which both the predicted mean trajectory and the held-input
            rollout overlap a road user (``inf`` when neither happens within the horizon).
        hold_ttc_s: first horizon at which the held-input rollout overlaps (``inf`` if none).
        confidence: share of the horizons up to the first conflict (all horizons when there
            is none) at which the arbiter trusts its chosen expert, in [0, 1].
        worst_user: id of the road user most often hit by the predicted trajectories
            ('' when none).
        n_users: road users considered (finite position, within range).
        prediction_valid: False when the prediction was missing or not finite; then
            ``p_collision`` is the held-input figure and ``confidence`` is 0.
    """

    time_s: float
    p_collision: float
    p_collision_hold: float
    min_ttc_s: float
    hold_ttc_s: float
    confidence: float
    worst_user: str = ""
    n_users: int = 0
    prediction_valid: bool = True

    def __post_init__(self) -> None:
        for name in ("p_collision", "p_collision_hold", "confidence"):
            v = getattr(self, name)
            if not (0.0 <= v <= 1.0):
                raise ValueError(f"Risk.{name} must be in [0, 1], got {v}")
        for name in ("min_ttc_s", "hold_ttc_s"):
            v = getattr(self, name)
            if math.isnan(v) or v < 0.0:
                raise ValueError(f"Risk.{name} must be >= 0 (inf allowed), got {v}")


@dataclass(frozen=True, slots=True)
class Decision:
    """The gate's verdict at one tick, with the inputs it was made from.

    Attributes:
        time_s: the tick.
        action: PASS, WARN or INTERVENE.
        risk: the risk estimate the decision was made from.
        risk_high: the risk crossed the gate's onset thresholds this tick.
        risk_low: the risk is below the gate's release thresholds this tick.
        confident: the prediction's confidence reached the gate's threshold.
        reason: a short human-readable reason ('onset', 'hold', 'release', ...).
    """

    time_s: float
    action: GateAction
    risk: Risk
    risk_high: bool
    risk_low: bool
    confident: bool
    reason: str = ""

    def as_record(self) -> dict[str, float | str]:
        """Flat record of the decision and its inputs, for logs (inf kept as inf)."""
        r = self.risk
        return {"time_s": self.time_s, "action": str(self.action), "reason": self.reason,
                "p_collision": r.p_collision, "p_collision_hold": r.p_collision_hold,
                "min_ttc_s": r.min_ttc_s, "hold_ttc_s": r.hold_ttc_s,
                "confidence": r.confidence, "risk_high": float(self.risk_high),
                "risk_low": float(self.risk_low), "confident": float(self.confident),
                "worst_user": r.worst_user, "n_users": float(r.n_users),
                "prediction_valid": float(r.prediction_valid)}


class MpcStatus(enum.StrEnum):
    """How the MPC's command was obtained."""

    SOLVED = "solved"  # optimal with every soft constraint met (slack ~ 0)
    SOFT = "soft"  # optimal only by using slack on a safety or road constraint
    SHIFTED = "shifted"  # solver failed: the last good plan, shifted by the ticks since
    FALLBACK = "fallback"  # solver failed and no plan to reuse: brake while holding the lane


@dataclass(frozen=True, slots=True)
class Intervention:
    """One tick of the co-pilot's correction.

    Attributes:
        time_s: the tick.
        status: how the command was obtained.
        driver: what the driver's input would have applied.
        command: what the co-pilot applies instead (finite, within the vehicle's bounds).
        magnitude: |delta - delta_driver| + |accel - accel_driver| / 10 (rad, and m/s^2
            scaled so that 1 m/s^2 weighs like 0.1 rad); integrate over time for the KPI.
        solver_status: the solver's own return status ('' when it did not run).
        iterations: solver iterations (0 when it did not run).
        max_slack: largest slack used by the solution (0 when hard constraints held).
        solve_s: wall-clock seconds of the solve (diagnostics only: never in summaries that
            must be bit-identical).
    """

    time_s: float
    status: MpcStatus
    driver: AppliedControl
    command: AppliedControl
    magnitude: float
    solver_status: str = ""
    iterations: int = 0
    max_slack: float = 0.0
    solve_s: float = 0.0
