"""Scenes to look at: the world states of a driver-only run, without sensors or log.

``testbed renders`` draws the cameras at one of them (``testbed.reports.contact_sheet``);
the sensor bench renders along them.
"""

from __future__ import annotations

from pathlib import Path

from testbed.datatypes import WorldState
from testbed.drivers import MODELS
from testbed.loop.setup import prepare
from testbed.loop.stepper import episode_rngs
from testbed.scenario import LIBRARY_DIR, load_scenario
from testbed.sim.dynamics import DEFAULT_VEHICLE, powertrain
from testbed.sim.mapgeometry import MapGeometry

#: The library's scenario files.
SCENARIO_DIR = LIBRARY_DIR.parent / "library"


def recorded_states(path: Path, seed: int, ticks: int, until_stop_m: float | None = None
                    ) -> tuple[list[WorldState], MapGeometry]:
    """World states of a driver-only run from the ego's entry, and the map.

    Args:
        ticks: how many ticks at most.
        until_stop_m: stop early once the ego is this close to its first stop line.
    """
    setup = prepare(path, seed=seed)
    # the episode's own streams, so the scene is the one `testbed run` shows at that time
    world_rng, driver_rng, _ = episode_rngs(setup.seed)
    driver = MODELS.get("human")(setup.driver, setup.route, driver_rng, setup.scenario.step_s)
    stop = setup.route.crossings[0].s_stop
    with setup.make_world(world_rng) as world:
        states = [world.reset()]
        for _ in range(ticks):
            inp = driver.act(states[-1])
            if until_stop_m is not None and stop - driver.s_m <= until_stop_m:
                break
            states.append(world.step(powertrain(inp, states[-1].ego.speed_mps,
                                                DEFAULT_VEHICLE)))
        return states, world.geometry


def scene(path: Path, seed: int, seconds: float, until_stop_m: float | None = None
          ) -> tuple[WorldState, MapGeometry]:
    """The world state ``seconds`` after the ego entered (or when it is ``until_stop_m``
    from its first stop line, if sooner), and the map."""
    step = load_scenario(path).step_s
    states, geo = recorded_states(path, seed, round(seconds / step), until_stop_m)
    return states[-1], geo
