"""One tick of the closed loop per ``step()``: the code path ``testbed run`` and the
gymnasium environments share.

A tick: driver (the synthetic human, or a policy's :class:`DriverInput`) -> powertrain ->
sensors -> co-pilot (``observe``/``correct``) -> log -> ``world.step`` -> metrics and
outcome. ``run_episode`` is ``reset()`` then ``step()`` until ``done``, then ``result()``.

A policy cannot see this tick's sensor frame before it acts (the frame's CAN carries the
input it is about to choose), so the environments measure the frame first, with the
previous input on the bus (:meth:`Stepper.measure`), hand it to the policy and then to
``step(action, frame)``; the synthetic driver's ticks measure after it acts, as always.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from types import TracebackType

from testbed.datatypes import (
    AppliedControl,
    DriverInput,
    Outcome,
    SensorFrame,
    TickRecord,
    WorldState,
)
from testbed.drivers import MODELS
from testbed.logs.writer import TOPIC_META, EpisodeLogWriter
from testbed.loop.episode import (
    HAZARD_TTC_S,
    CoPilot,
    EpisodeResult,
    _collision,
    _log_tick,
    _rngs,
    _ttc,
    _versions,
    episode_meta,
    make_sensors,
)
from testbed.loop.setup import EpisodeSetup
from testbed.sim.dynamics import DEFAULT_VEHICLE, powertrain
from testbed.sim.geometry import TTC_HORIZON_S

_TRACE_EVERY_S = 0.5


@dataclass(frozen=True, slots=True)
class Tick:
    """What one ``step`` did.

    Attributes:
        state: the world after the tick.
        driver: what the driver (or the policy) asked for.
        requested: the powertrain's control for that input (before the co-pilot).
        control: the control applied (after the co-pilot).
        frame: the sensor frame the co-pilot saw.
        ttc_s: time-to-collision after the tick (``inf``: no conflict in the horizon).
        s_before_m, s_m: the ego's arc length along its route before and after the tick.
        outcome: how the episode ended at this tick, or None while it goes on.
        collision_with: the road user hit (collision ticks only).
    """

    state: WorldState
    driver: DriverInput
    requested: AppliedControl
    control: AppliedControl
    frame: SensorFrame
    ttc_s: float
    s_before_m: float
    s_m: float
    outcome: Outcome | None
    collision_with: str | None


class Stepper:
    """One episode of the closed loop, a tick per :meth:`step`.

    Args:
        setup: the validated episode.
        copilot: the co-pilot stages (the pass-through in driver-only mode).
        log: the episode's log writer, or None.
    """

    def __init__(self, setup: EpisodeSetup, copilot: CoPilot,
                 log: EpisodeLogWriter | None = None) -> None:
        self.setup, self.copilot, self.log = setup, copilot, log
        scenario = setup.scenario
        world_rng, driver_rng, sensor_rng = _rngs(setup.seed)
        self.world = setup.make_world(world_rng)
        self.sensors = make_sensors(setup, sensor_rng, self.world)
        self.driver = MODELS.get("human")(setup.driver, setup.route, driver_rng,
                                          scenario.step_s)
        self.n_ticks = int(round(scenario.duration_s / scenario.step_s))
        self._every = max(1, int(round(_TRACE_EVERY_S / scenario.step_s)))
        self.ticks: list[TickRecord] = []
        self.others_trace: dict[str, list[tuple[float, float]]] = {}
        self.outcome: Outcome | None = None
        self.collision_with: str | None = None
        self.min_ttc = math.inf
        self.distance_m = 0.0
        self.eyes_off_ticks = 0
        self.timing = dict.fromkeys(("reset", "driver", "sensors", "copilot", "world",
                                     "metrics", "log"), 0.0)
        self.per_tick: list[tuple[float, ...]] = []
        self.per_tick_detail: list[dict[str, float]] = []
        self._k = 0
        self._seg = 0
        self._s = 0.0
        self._lateral = 0.0
        self._state: WorldState | None = None
        self._ttc = math.inf
        self._warmup = 0.0
        self._closed = False

    @property
    def state(self) -> WorldState:
        """The world now (after ``reset`` or the last ``step``)."""
        if self._state is None:
            raise RuntimeError("Stepper.reset() has not been called")
        return self._state

    @property
    def done(self) -> bool:
        """The episode has ended (goal, collision, off-road or the time limit)."""
        return self.outcome is not None

    @property
    def s_m(self) -> float:
        """The ego's arc length along its route now."""
        return self._s

    def reset(self) -> WorldState:
        """Start the world (once per stepper)."""
        self.copilot.reset()
        t0 = time.perf_counter()
        state = self.world.reset()
        self.timing["reset"] = time.perf_counter() - t0
        self._state = state
        self._ttc = _ttc(state)
        # The whole route for where the ego starts; the goal's search window still
        # starts at the first segment, as it always has (the outputs depend on it).
        self._s, self._lateral, _ = self.setup.route.path.project(state.ego.x_m,
                                                                  state.ego.y_m)
        if self.n_ticks <= 0:
            self.outcome = Outcome.TIMEOUT
        return state

    def measure(self, driver: DriverInput) -> SensorFrame:
        """The sensor frame of the world now, with ``driver`` on the CAN bus; hand it to
        the next :meth:`step` (one measurement per tick)."""
        return self.sensors.measure(self.state, driver)

    def step(self, driver: DriverInput | None = None, frame: SensorFrame | None = None
             ) -> Tick:
        """Advance one tick.

        Args:
            driver: the policy's input; None lets the synthetic driver act.
            frame: this tick's sensor frame from :meth:`measure`; None measures it now,
                after the driver has acted.
        """
        if self.done:
            raise RuntimeError("the episode has ended; make a new Stepper")
        state, setup, log = self.state, self.setup, self.log
        clock = time.perf_counter
        t0 = clock()
        if driver is None:
            inp = self.driver.act(state)
            eyes_on_road = self.driver.eyes_on_road
            extras = {"s_m": self.driver.s_m, "lateral_m": self.driver.lateral_m,
                      "eyes_on_road": float(eyes_on_road)}
        else:
            inp, eyes_on_road = driver, True
            extras = {"s_m": self._s, "lateral_m": self._lateral, "eyes_on_road": 1.0}
        self.eyes_off_ticks += not eyes_on_road
        raw = powertrain(inp, state.ego.speed_mps, DEFAULT_VEHICLE)
        ts = clock()
        if frame is None:
            frame = self.sensors.measure(state, inp)
        t1 = clock()
        self.copilot.observe(frame)
        control = self.copilot.correct(state, inp, raw)
        t2 = clock()
        if log is not None:
            if self._k == 0:
                log.write_json(TOPIC_META, state.time_s, episode_meta(setup))
            _log_tick(log, state, inp, control, frame, eyes_on_road, self._ttc,
                      self.copilot.log_records())
        tl = clock()
        prev = state.ego
        state = self.world.step(control)
        t3 = clock()
        self._state = state
        self.distance_m += math.hypot(state.ego.x_m - prev.x_m, state.ego.y_m - prev.y_m)
        ttc = self._ttc = _ttc(state)
        self.min_ttc = min(self.min_ttc, ttc)
        self.ticks.append(TickRecord(state.time_s, state.ego, inp, control, ttc,
                                     len(state.others), extras))
        if self._k % self._every == 0:
            for j, vid in enumerate(state.others.ids):
                self.others_trace.setdefault(vid, []).append(
                    (float(state.others.xy_m[j, 0]), float(state.others.xy_m[j, 1])))
        self._k += 1
        s_before = self._s
        self._s, self._lateral, self._seg = setup.route.path.project(
            state.ego.x_m, state.ego.y_m, self._seg - 2, self._seg + 40)
        outcome: Outcome | None = None
        self.collision_with = _collision(state)
        if self.collision_with is not None:
            outcome = Outcome.COLLISION
        elif not setup.route.on_road(state.ego.x_m, state.ego.y_m):
            outcome = Outcome.OFFROAD
        else:
            t4 = clock()
            timing = self.timing
            timing["driver"] += ts - t0
            timing["sensors"] += t1 - ts
            timing["copilot"] += t2 - t1
            timing["log"] += tl - t2
            timing["world"] += t3 - tl
            timing["metrics"] += t4 - t3
            self.per_tick.append((ts - t0, t1 - ts, t2 - t1, t3 - tl, t4 - t3))
            step_s, read_s = getattr(self.world, "last_step_s", (math.nan, math.nan))
            self.per_tick_detail.append({
                "sim_step": step_s, "sim_read": read_s,
                "camera": getattr(self.sensors, "last_camera_s", 0.0), "log": tl - t2,
                **getattr(self.copilot, "last_stage_s", {})})
            if self._s + 0.5 * state.ego.length_m >= setup.route.goal_s:
                outcome = Outcome.GOAL
            elif self._k >= self.n_ticks:
                outcome = Outcome.TIMEOUT
        self.outcome = outcome
        return Tick(state, inp, raw, control, frame, ttc, s_before, self._s, outcome,
                    self.collision_with)

    def close(self) -> None:
        """Release the world (safe to call twice)."""
        if self._closed:
            return
        self._closed = True
        self._warmup = self.world.warmup_s if hasattr(self.world, "warmup_s") else 0.0
        self.world.close()

    def __enter__(self) -> Stepper:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def result(self) -> EpisodeResult:
        """The episode's summary and trace (call after ``close``)."""
        scenario, setup, ticks = self.setup.scenario, self.setup, self.ticks
        outcome = self.outcome or Outcome.TIMEOUT
        timing = dict(self.timing)
        timing.update(getattr(self.world, "timing", {}))
        timing["ticks"] = float(len(ticks))
        duration = ticks[-1].time_s if ticks else 0.0
        collision = outcome == Outcome.COLLISION
        min_ttc = self.min_ttc
        summary: dict[str, object] = {
            "scenario": scenario.name,
            "seed": setup.seed,
            "backend": str(scenario.backend),
            "mode": str(setup.mode),
            "driver_profile": scenario.driver.profile,
            "intersection": setup.network.name,
            "manoeuvre": str(setup.route.manoeuvre),
            "outcome": str(outcome),
            "collision": collision,
            "collision_with": self.collision_with,
            # null: no conflict within the TTC horizon at any tick
            "min_ttc_s": None if math.isinf(min_ttc) else round(min_ttc, 3),
            "ttc_horizon_s": TTC_HORIZON_S,
            "hazardous": collision or min_ttc < HAZARD_TTC_S,
            "duration_s": round(duration, 3),
            "distance_m": round(self.distance_m, 3),
            "ticks": len(ticks),
            "step_s": scenario.step_s,
            "warmup_s": round(float(self._warmup), 3),
            "eyes_off_road_s": round(self.eyes_off_ticks * scenario.step_s, 3),
            **self.copilot.summary(),
            "versions": _versions(str(scenario.backend)),
        }
        result = EpisodeResult(summary, ticks, self.others_trace, self._state, timing,
                               self.per_tick, self.per_tick_detail)
        result.copilot_timing = self.copilot.timing()
        return result
