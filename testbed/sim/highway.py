"""highway-env world (``intersection-v2``): the only module that imports highway_env.

Background vehicles are highway-env's own (IDM cars following random routes, giving way
by lane priority); the ego is driven by our driver models and moved by our kinematic
bicycle, as in SUMO, so both backends drive the same car.

Frames: highway-env's y axis points south (it draws in screen coordinates), ours north.
Mirroring y (``y_map = -y_env``, ``heading_map = -heading_env``) turns its layout into
right-hand traffic in our map frame, with corner 0 the south approach, 1 west, 2 north
and 3 east (read from the geometry, not assumed). Its east-west road has priority, as the
``four_way_unsignalised`` library network's, so no rotation is needed.

Ego dynamics: the ego is a highway-env ``Vehicle`` subclass whose ``step(dt)`` places it
where our bicycle (:func:`~testbed.sim.dynamics.step_bicycle`) puts it ``dt`` after the
tick's start under the tick's control, so highway-env's traffic, collision checks and
right-of-way predictions see our motion at every sub-step; at the end of the tick the
ego is exactly ``step_bicycle(state, control, step_s)``, bit for bit the SUMO backend's
ego. The continuous action handed to ``env.step`` encodes the same control (acceleration,
road-wheel angle) and is checked to be finite first (a NaN crashes highway-env deep in
its polygon code).

Deviations from plain highway-env, each because of a measured behaviour:
- background cars that crash into each other (highway-env's traffic does so every 10 to
  60 s at these rates, and crashed cars stop for good, blocking the junction and piling
  up) are removed at the end of the tick and counted in ``background_crashes``; a car
  near the ego is kept so that the episode loop sees any collision with it;
- the ego's right-of-way prediction is computed by our bicycle, without highway-env's
  deep copy of the whole road (which cost 70% of every step).
"""

from __future__ import annotations

import math
import time
from typing import Any

import gymnasium as gym
import highway_env  # noqa: F401  (registers the environments)
import numpy as np
from highway_env.vehicle.kinematics import Vehicle

from testbed.datatypes import (
    AppliedControl,
    EgoState,
    Manoeuvre,
    RoadUsers,
    VehicleSignal,
    WorldState,
)
from testbed.errors import SimulationError
from testbed.scenario import Scenario
from testbed.sim.base import BACKENDS, World
from testbed.sim.dynamics import DEFAULT_VEHICLE, VehicleParams, step_bicycle
from testbed.sim.highway_map import (
    SUPPORTED_NETWORKS,
    HighwayLane,
    HighwayRoad,
    LineKind,
    compass,
    initial_vehicle_count,
    map_geometry,
    movement,
    spawn_probability,
)
from testbed.sim.mapgeometry import MapGeometry
from testbed.sim.route import EgoRoute

#: Sub-steps of highway-env's simulation per tick (its ``simulation_frequency`` is this
#: times ``policy_frequency``): at 10 Hz its IDM traffic crashed no more often than at
#: its default 15 Hz, at half the cost.
SUB_STEPS = 1

#: Acceleration range of the continuous action, m/s^2: covers our car's full braking and
#: full throttle, so the action encodes the applied control without clipping.
_ACCEL_RANGE = (-DEFAULT_VEHICLE.max_brake_decel_mps2 - 1.0,
                DEFAULT_VEHICLE.max_drive_accel_mps2 + 1.0)
_STEER_RANGE = (-DEFAULT_VEHICLE.max_road_wheel_angle_rad,
                DEFAULT_VEHICLE.max_road_wheel_angle_rad)
_SAMPLE_M = 0.5
_TURN_SIGNAL = {Manoeuvre.LEFT: VehicleSignal.BLINKER_LEFT,
                Manoeuvre.RIGHT: VehicleSignal.BLINKER_RIGHT}


def _config(scenario: Scenario | None, duration_s: float = 60.0) -> dict[str, Any]:
    hz = int(round(1.0 / scenario.step_s)) if scenario is not None else 10
    cfg: dict[str, Any] = {
        # The cheapest observation: road users are read from the road directly.
        "observation": {"type": "AttributesObservation", "attributes": ["time"]},
        "action": {"type": "ContinuousAction", "longitudinal": True, "lateral": True,
                   "acceleration_range": _ACCEL_RANGE, "steering_range": _STEER_RANGE},
        "policy_frequency": hz,
        "simulation_frequency": hz * SUB_STEPS,
        "duration": duration_s,
        "offroad_terminal": False,
    }
    if scenario is not None:
        cfg["spawn_probability"] = spawn_probability(scenario)
        cfg["initial_vehicle_count"] = initial_vehicle_count(scenario)
    return cfg


def _make_env(cfg: dict[str, Any]) -> Any:
    # No render mode, and render() is never called: after the first render every step
    # also draws each sub-step (FAILURES.md).
    return gym.make("intersection-v2", config=cfg, disable_env_checker=True)


def raw_reference(scenario: Scenario | None, seed: int, ticks: int, warmup_ticks: int = 0,
                  duration_s: float = 60.0) -> dict[str, list[float]]:
    """Reference figure for benchmarks: plain highway-env ``intersection-v2`` stepped with
    a constant action (none of our world, driver or checks). ``scenario``: with the
    configuration our world gives it (10 Hz continuous control, its traffic); None: the
    environment's own default (1 Hz meta-actions, action IDLE).

    Returns:
        ``step_s``: each timed step's wall-clock seconds (``ticks`` of them, after
        ``warmup_ticks`` untimed ones; an episode that ends is reset with the next seed,
        untimed), ``road_users``: the other vehicles at each timed step.
    """
    if scenario is not None:
        env = _make_env(_config(scenario, duration_s))
        action: Any = np.array([0.0, 0.0])
    else:
        env = gym.make("intersection-v2", disable_env_checker=True)
        action = 1  # IDLE
    env.action_space.seed(seed)
    step_s: list[float] = []
    users: list[float] = []
    try:
        env.reset(seed=seed)
        for _ in range(warmup_ticks):
            env.step(action)
        while len(step_s) < ticks:
            t0 = time.perf_counter()
            _, _, terminated, truncated, _ = env.step(action)
            step_s.append(time.perf_counter() - t0)
            users.append(float(len(env.unwrapped.road.vehicles) - 1))
            if terminated or truncated:
                seed += 1
                env.reset(seed=seed)
    finally:
        env.close()
    return {"step_s": step_s, "road_users": users}


def _to_map(xy: Any) -> np.ndarray:
    arr = np.asarray(xy, dtype=np.float64)
    return arr * np.array([1.0, -1.0])


def load_road(name: str = "four_way_unsignalised") -> HighwayRoad:
    """Read highway-env's road network (built by a seeded reset) into our map frame."""
    env = _make_env(_config(None))
    try:
        env.action_space.seed(0)
        env.reset(seed=0)
        network = env.unwrapped.road.network
        lanes: dict[str, HighwayLane] = {}
        for a, to in network.graph.items():
            for b, group in to.items():
                for i, lane in enumerate(group):
                    lanes[f"{a}:{b}:{i}"] = _lane(f"{a}:{b}:{i}", lane)
    finally:
        env.close()
    approaches = {}
    for lane in lanes.values():
        if lane.start.startswith("o"):
            approaches[compass(*lane.centre[0])] = int(lane.start[1:])
    return HighwayRoad(name, SUPPORTED_NETWORKS[name], lanes, approaches)


def _lane(lid: str, lane: Any) -> HighwayLane:
    length = float(lane.length)
    n = 2 if type(lane).__name__ == "StraightLane" else max(2, math.ceil(length / _SAMPLE_M) + 1)
    ss = np.linspace(0.0, length, n)
    half = 0.5 * float(lane.width)

    def line(lat: float) -> np.ndarray:
        return _to_map(np.array([lane.position(s, lat) for s in ss]))

    kinds = [LineKind(int(t)) for t in lane.line_types]
    # highway-env's lateral +width/2 is the right border once y is mirrored.
    return HighwayLane(lid, line(0.0), line(-half), line(half), float(lane.width), kinds[0],
                       kinds[1], int(lane.priority), float(lane.speed_limit), length)


class _EgoVehicle(Vehicle):
    """The ego inside highway-env, moved by our bicycle (see the module docstring)."""

    LENGTH = DEFAULT_VEHICLE.length_m
    WIDTH = DEFAULT_VEHICLE.width_m

    def __init__(self, road: Any, state: EgoState, params: VehicleParams) -> None:
        super().__init__(road, _to_map([state.x_m, state.y_m]), -state.heading_rad,
                         state.speed_mps)
        self.LENGTH, self.WIDTH = params.length_m, params.width_m
        self.diagonal = math.hypot(params.length_m, params.width_m)
        self.params = params
        self.state = state
        self.tick_start = state
        self.control = AppliedControl(state.road_wheel_angle_rad, 0.0)
        self.elapsed = 0.0

    def place(self, state: EgoState) -> None:
        self.state = state
        self.position = _to_map([state.x_m, state.y_m])
        self.heading = -state.heading_rad
        self.speed = state.speed_mps
        self.on_state_update()

    def begin_tick(self, control: AppliedControl) -> None:
        self.tick_start, self.control, self.elapsed = self.state, control, 0.0

    def step(self, dt: float) -> None:
        self.elapsed += dt
        self.place(step_bicycle(self.tick_start, self.control, self.elapsed, self.params))
        self.impact = None  # highway-env's collision push: our motion is ours alone

    def predict_trajectory_constant_speed(self, times: np.ndarray
                                          ) -> tuple[list[np.ndarray], list[float]]:
        hold = AppliedControl(self.state.road_wheel_angle_rad, 0.0)
        future = [step_bicycle(self.state, hold, float(t), self.params) for t in times]
        return ([_to_map([s.x_m, s.y_m]) for s in future], [-s.heading_rad for s in future])


def _lane_id(index: tuple[str, str, int]) -> str:
    return f"{index[0]}:{index[1]}:{index[2]}"


class HighwayWorld(World):
    """One highway-env ``intersection-v2`` episode with the ego pushed in by our bicycle.

    Args:
        scenario: the scenario (traffic rate, step, duration, ego start).
        network: the road read by :func:`load_road`.
        route: the ego's route on it.
        net: unused (SUMO's network; the backends share one constructor).
        seed: episode seed (unused directly: every draw comes from ``rng``).
        rng: the episode's generator: the warm-up and highway-env's seeds come from it.
    """

    def __init__(self, scenario: Scenario, network: HighwayRoad, route: EgoRoute,
                 net: object, seed: int, rng: np.random.Generator,
                 vehicle: VehicleParams = DEFAULT_VEHICLE) -> None:
        super().__init__(scenario, network, route, net, seed, rng, vehicle)
        self.network: HighwayRoad = network
        self._geometry = map_geometry(network)
        self._turn_signal = {lane.id.rsplit(":", 1)[0]: _TURN_SIGNAL.get(movement(lane), 0)
                             for lane in network.junction_lanes()}
        self._env: Any = None
        self._ego_vehicle: _EgoVehicle | None = None
        self._time = 0.0
        self._next_id = 0
        self.warmup_s = 0.0
        self.background_crashes = 0
        #: set when highway-env flags the ego as crashed (the loop checks boxes itself)
        self.highway_ego_crashed = False
        self.timing = {"highway_step": 0.0, "highway_read": 0.0}

    @property
    def geometry(self) -> MapGeometry:
        return self._geometry

    # -- lifecycle -----------------------------------------------------------------
    def close(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None
        self._ego_vehicle = None

    def reset(self) -> WorldState:
        self.close()
        lo, hi = self.scenario.traffic.warmup_s
        self.warmup_s = round(float(self._rng.uniform(lo, hi)) / self._dt) * self._dt
        env_seed, action_seed = (int(v) for v in self._rng.integers(0, 2**31 - 1, size=2))
        duration = self.warmup_s + self.scenario.duration_s + 120.0
        self._env = _make_env(_config(self.scenario, duration))
        # reset() samples the action space for its info dict: seed it too.
        self._env.action_space.seed(action_seed)
        self._env.reset(seed=env_seed)
        self._next_id = 0
        self.background_crashes = 0
        self.highway_ego_crashed = False
        try:
            return self._place_ego()
        except Exception:
            self.close()
            raise

    def _place_ego(self) -> WorldState:
        u = self._env.unwrapped
        road = u.road
        # highway-env's own ego is replaced by ours, kept off the road during warm-up.
        road.vehicles.remove(u.vehicle)
        lane = self.route.lanes[0]
        pos = min(self.scenario.ego.depart_pos_m, self.route.crossings[0].s_stop - 10.0)
        x, y = self.route.path.point_at(pos - self.vehicle.length_m / 2.0)
        heading = self.route.path.heading_at(pos - self.vehicle.length_m / 2.0)
        state = EgoState(x, y, heading, self.scenario.ego.initial_speed_mps,
                         length_m=self.vehicle.length_m, width_m=self.vehicle.width_m)
        ego = _EgoVehicle(road, state, self.vehicle)
        u.controlled_vehicles = [ego]
        idle = self._action(AppliedControl(0.0, 0.0))
        for _ in range(int(round(self.warmup_s / self._dt))):
            self._env.step(idle)
            self._tidy(None)
        # Wait (deterministically) until no background car is near the ego's start.
        for _ in range(600):
            near = [v.lane.local_coordinates(v.position)[0] + 0.5 * v.LENGTH
                    for v in road.vehicles if _lane_id(v.lane_index) == lane]
            if all(p < pos - self.vehicle.length_m - 3.0 or p > pos + 25.0 for p in near):
                break
            self._env.step(idle)
            self._tidy(None)
            self.warmup_s += self._dt
        else:
            raise SimulationError(f"entry lane {lane} never cleared for the ego")
        road.vehicles.append(ego)
        self._ego_vehicle = ego
        self._ego = state
        self._time = 0.0
        return self._observe()

    # -- ticking -------------------------------------------------------------------
    @staticmethod
    def _action(control: AppliedControl) -> np.ndarray:
        values = (control.accel_mps2, control.road_wheel_angle_rad)
        if not all(math.isfinite(v) for v in values):
            raise SimulationError(f"refused a non-finite control {values} (highway-env "
                                  "crashes on NaN)")
        a = (2.0 * (control.accel_mps2 - _ACCEL_RANGE[0]) / (_ACCEL_RANGE[1] - _ACCEL_RANGE[0])
             - 1.0)
        # Steering sign: highway-env's y points the other way, so its angles do too.
        d = -2.0 * (control.road_wheel_angle_rad - _STEER_RANGE[0]) / (
            _STEER_RANGE[1] - _STEER_RANGE[0]) + 1.0
        return np.clip(np.array([a, d]), -1.0, 1.0)

    def step(self, control: AppliedControl) -> WorldState:
        if self._env is None or self._ego_vehicle is None:
            raise SimulationError("step() on a world that is not running")
        action = self._action(control)
        ego = self._ego_vehicle
        ego.begin_tick(control)
        t0 = time.perf_counter()
        self._env.step(action)
        # Exactly our bicycle over the whole tick, whatever the sub-steps summed to.
        self._ego = step_bicycle(ego.tick_start, control, self._dt, self.vehicle)
        ego.place(self._ego)
        if ego.crashed:
            self.highway_ego_crashed = True
        self._tidy(ego)
        t1 = time.perf_counter()
        self._time = round(self._time + self._dt, 9)
        state = self._observe()
        t2 = time.perf_counter()
        self.timing["highway_step"] += t1 - t0
        self.timing["highway_read"] += t2 - t1
        self.last_step_s = (t1 - t0, t2 - t1)  # this tick's (simulation step, state read)
        return state

    def _tidy(self, ego: _EgoVehicle | None) -> None:
        """Remove background cars crashed into each other, away from the ego."""
        road = self._env.unwrapped.road
        keep = []
        for v in road.vehicles:
            if v.crashed and v is not ego and (ego is None or np.linalg.norm(
                    v.position - ego.position) > ego.diagonal + v.diagonal + 1.0):
                self.background_crashes += 1
                continue
            keep.append(v)
        road.vehicles = keep

    def _observe(self) -> WorldState:
        ego = self._ego_vehicle
        others = [v for v in self._env.unwrapped.road.vehicles if v is not ego]
        ids = []
        for v in others:
            vid = getattr(v, "testbed_id", None)
            if vid is None:
                # Ids in order of first appearance: deterministic, unlike id().
                vid = v.testbed_id = f"hw{self._next_id}"
                self._next_id += 1
            ids.append(vid)
        n = len(others)
        xy = _to_map(np.array([v.position for v in others], dtype=np.float64).reshape(n, 2))
        heading = np.array([-v.heading for v in others], dtype=np.float64)
        heading = np.arctan2(np.sin(heading), np.cos(heading))
        speed = np.array([v.speed for v in others], dtype=np.float64)
        accel = np.array([float(v.action.get("acceleration", 0.0)) for v in others],
                         dtype=np.float64)
        length = np.array([v.LENGTH for v in others], dtype=np.float64)
        width = np.array([v.WIDTH for v in others], dtype=np.float64)
        lanes = tuple(_lane_id(v.lane_index) for v in others)
        lane_pos = np.array([v.lane.local_coordinates(v.position)[0] + 0.5 * v.LENGTH
                             for v in others], dtype=np.float64)
        signals = np.array([self._signals(v) for v in others], dtype=np.int64)
        users = RoadUsers(tuple(ids), xy, heading, speed, accel, length, width, signals,
                          lanes, lane_pos, ("passenger",) * n)
        ego_lane = _lane_id(ego.lane_index) if ego is not None else ""
        return WorldState(self._time, self.ego, users, (), ego_lane)

    def _signals(self, v: Any) -> int:
        """Indicators for the turn a car's planned route makes, and brake lights."""
        bits = VehicleSignal.BRAKE_LIGHT if v.action.get("acceleration", 0.0) < -0.5 else 0
        for a, b, _ in [v.lane_index, *(v.route or ())]:
            if a.startswith("ir"):
                return int(bits | self._turn_signal.get(f"{a}:{b}", 0))
            if a.startswith("il"):
                break  # past the junction
        return int(bits)


BACKENDS.register("highway", HighwayWorld)

__all__ = ["SUB_STEPS", "HighwayWorld", "load_road", "raw_reference"]
