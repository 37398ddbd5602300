"""The closed loop: one ``step`` per tick wiring world, driver and the co-pilot stages.

A tick (0.1 s by default):
    world state -> sensors -> predictor -> risk -> gate -> MPC -> world.step(control)
In ``driver-only`` mode the co-pilot stages are empty and the driver's pedals and wheel
go straight through the powertrain. Later stages plug in through :class:`CoPilot`.
"""

from __future__ import annotations

import abc
import contextlib
import dataclasses
import hashlib
import math
import platform
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import testbed
from testbed.datatypes import (
    AppliedControl,
    DriverInput,
    SensorFrame,
    TickRecord,
    WorldState,
)
from testbed.logs.writer import TOPIC_METRICS, TOPIC_SUMMARY, EpisodeLogWriter
from testbed.loop.setup import EpisodeSetup
from testbed.sensors.suite import SensorSuite
from testbed.sim.base import World
from testbed.sim.dynamics import DEFAULT_VEHICLE
from testbed.sim.geometry import boxes_overlap, time_to_collision

#: A driver is "in a hazardous episode" below this time-to-collision (and on collision).
HAZARD_TTC_S = 1.0
#: The stages timed per tick in EpisodeResult.tick_stage_s (logging is timed in total only).
TICK_STAGES = ("driver", "sensors", "copilot", "world", "metrics")
_TRACE_EVERY_S = 0.5


class CoPilot(abc.ABC):
    """Predictor, risk monitor, gate and MPC, behind one verb (``correct``).

    The loop calls, per episode, ``reset`` once, then per tick ``observe`` (the tick's
    sensor frame) and ``correct``, and writes ``log_records`` into the log; at the end
    ``summary`` goes into the episode summary (deterministic) and ``timing`` into
    timing.json (wall clock). The defaults are those of a co-pilot that keeps no state,
    reads no sensors and logs nothing (the pass-through).
    """

    def reset(self) -> None:
        """A new episode starts (the default keeps nothing between episodes)."""
        return None

    def observe(self, frame: SensorFrame) -> None:
        """This tick's sensor frame, before ``correct`` (the default reads none)."""
        return None

    def log_records(self) -> list[tuple[str, dict[str, object]]]:
        """(topic, JSON object) messages of this tick, after ``correct`` (default none)."""
        return []

    def summary(self) -> dict[str, object]:
        """Deterministic figures merged into the episode summary (default none)."""
        return {}

    def timing(self) -> dict[str, object]:
        """Wall-clock figures for timing.json (default none)."""
        return {}

    @abc.abstractmethod
    def correct(self, world: WorldState, driver: DriverInput, control: AppliedControl
                ) -> AppliedControl:
        """The control actually applied this tick, given what the driver asked for."""


class PassThrough(CoPilot):
    """``driver-only`` mode: the driver's control goes through unchanged."""

    def correct(self, world: WorldState, driver: DriverInput, control: AppliedControl
                ) -> AppliedControl:
        return control


@dataclass
class EpisodeResult:
    """What one episode produced."""

    summary: dict[str, object]
    ticks: list[TickRecord]
    others_trace: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    final_world: WorldState | None = None
    #: wall-clock seconds per stage over the episode's ticks (benchmarks only: never
    #: part of the summary, which must be bit-identical across runs)
    timing: dict[str, float] = field(default_factory=dict)
    #: wall-clock seconds of each tick's stages, [ticks, 5]:
    #: driver, sensors, co-pilot, world, metrics (TICK_STAGES)
    tick_stage_s: list[tuple[float, ...]] = field(default_factory=list)
    #: wall-clock seconds of each tick's finer stages (same ticks as ``tick_stage_s``):
    #: sim_step, sim_read, camera, log and, in assisted mode, predictor, risk, gate, mpc
    tick_detail_s: list[dict[str, float]] = field(default_factory=list)
    #: the co-pilot's wall-clock figures (MPC solve times), for timing.json only
    copilot_timing: dict[str, object] = field(default_factory=dict)


def _rngs(seed: int) -> tuple[np.random.Generator, np.random.Generator, np.random.Generator]:
    # Children by index: adding the sensors' stream kept the world's and driver's streams.
    world_ss, driver_ss, sensor_ss = np.random.SeedSequence(seed).spawn(3)
    return (np.random.default_rng(world_ss), np.random.default_rng(driver_ss),
            np.random.default_rng(sensor_ss))


def episode_meta(setup: EpisodeSetup) -> dict[str, object]:
    """What the log's /episode/meta records: enough to label samples and rerun it."""
    sc = setup.scenario
    # The file's hash rather than its path: a moved checkout logs the same bytes.
    src = Path(sc.source) if sc.source else None
    digest = hashlib.sha256(src.read_bytes()).hexdigest() if src and src.is_file() else ""
    return {"scenario": sc.name, "scenario_sha256": digest, "seed": setup.seed,
            "backend": str(sc.backend), "mode": str(setup.mode),
            "intersection": setup.network.name, "manoeuvre": str(setup.route.manoeuvre),
            "driver_profile": sc.driver.profile, "weather": str(sc.weather.condition),
            "step_s": sc.step_s, "duration_s": sc.duration_s,
            "faults": [{"kind": str(f.kind), "onset_s": f.onset_s, "duration_s": f.duration_s}
                       for f in sc.faults],
            "sensors": {"can": dataclasses.asdict(sc.sensors.can),
                        "imu": dataclasses.asdict(sc.sensors.imu),
                        "gnss": dataclasses.asdict(sc.sensors.gnss),
                        "cameras": sc.sensors.cameras},
            "versions": _versions(str(sc.backend))}


def _ttc(world: WorldState) -> float:
    e, o = world.ego, world.others
    return time_to_collision(e.x_m, e.y_m, e.heading_rad, e.speed_mps, e.length_m, e.width_m,
                             o.xy_m, o.heading_rad, o.speed_mps, o.length_m, o.width_m)


def _collision(world: WorldState) -> str | None:
    e, o = world.ego, world.others
    if len(o) == 0:
        return None
    # Only boxes whose bounding circles touch can overlap.
    reach = 0.5 * (np.hypot(o.length_m, o.width_m) + math.hypot(e.length_m, e.width_m))
    near = np.nonzero(np.hypot(o.xy_m[:, 0] - e.x_m, o.xy_m[:, 1] - e.y_m) <= reach)[0]
    if len(near) == 0:
        return None
    hit = boxes_overlap(e.x_m, e.y_m, e.heading_rad, e.length_m, e.width_m, o.xy_m[near],
                        o.heading_rad[near], o.length_m[near], o.width_m[near])
    idx = np.nonzero(hit)[0]
    return o.ids[int(near[idx[0]])] if len(idx) else None


def _log_tick(log: EpisodeLogWriter, state: WorldState, inp: DriverInput,
              control: AppliedControl, frame: SensorFrame, eyes_on_road: bool, ttc: float,
              copilot_records: list[tuple[str, dict[str, object]]]) -> None:
    """Everything the car logs at one tick, stamped with the tick's time."""
    t = state.time_s
    log.write_ego(t, state.ego)
    log.write_others(t, state.others)
    log.write_driver(t, inp)
    log.write_control(t, control)
    log.write_sensors(frame)
    log.write_json(TOPIC_METRICS, t, {
        "time_s": t, "ttc_s": None if math.isinf(ttc) else ttc,
        "road_users": len(state.others), "eyes_on_road": eyes_on_road})
    for topic, payload in copilot_records:
        log.write_json(topic, t, payload)


#: The packages whose versions an episode's results depend on, per backend.
_BACKEND_PACKAGES = {"sumo": ("eclipse-sumo", "libsumo", "sumolib"),
                     "highway": ("highway-env", "gymnasium")}


def _versions(backend: str) -> dict[str, str]:
    from importlib.metadata import version

    out = {"testbed": testbed.__version__, "python": platform.python_version(),
           "numpy": np.__version__}
    for pkg in _BACKEND_PACKAGES[backend]:
        out[pkg] = version(pkg)
    return out


def make_sensors(setup: EpisodeSetup, rng: np.random.Generator, world: World) -> SensorSuite:
    """The scenario's sensor suite; its cameras draw the world's map."""
    sc = setup.scenario
    cams = sc.sensors.cameras
    return SensorSuite(rng, sc.step_s, DEFAULT_VEHICLE, can=sc.sensors.can, imu=sc.sensors.imu,
                       gnss=sc.sensors.gnss, faults=sc.faults,
                       camera=sc.sensors.camera if cams else None,
                       geometry=world.geometry if cams else None,
                       weather=sc.weather.condition)


def run_episode(setup: EpisodeSetup, copilot: CoPilot | None = None,
                log_path: Path | None = None) -> EpisodeResult:
    """Run one episode to its outcome (goal, collision, off-road or timeout).

    Args:
        setup: the validated episode.
        copilot: the co-pilot stages; by default the one of ``setup.mode``: the
            pass-through in driver-only mode, ``testbed.loop.assist.make_copilot(setup)``
            in assisted mode.
        log_path: write the episode's MCAP log here (crash-safe: it is a ``.partial``
            beside the path until the episode has finished).
    """
    with contextlib.ExitStack() as stack:
        log = None
        if log_path is not None:
            log = stack.enter_context(EpisodeLogWriter(Path(log_path)))
        if copilot is None:
            from testbed.loop.assist import make_copilot

            copilot = make_copilot(setup)
        from testbed.loop.stepper import Stepper

        with Stepper(setup, copilot, log) as stepper:
            stepper.reset()
            while not stepper.done:
                stepper.step()
        result = stepper.result()
        if log is not None:
            log.write_json(TOPIC_SUMMARY, result.ticks[-1].time_s if result.ticks else 0.0,
                           result.summary)
        return result
