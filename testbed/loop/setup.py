"""Everything checked and built before an episode runs.

All user input is validated here (scenario, network, routes, driver parameters), so a
bad input fails with one clear :class:`InputError` before any simulator starts or any
output is written.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from testbed.drivers import PROFILES, DriverParams
from testbed.errors import InputError
from testbed.scenario import MAX_SEED, Backend, Mode, Scenario, load_scenario
from testbed.sim.base import World
from testbed.sim.worlds import WorldInputs, build_world_inputs, world_class

if TYPE_CHECKING:
    import sumolib

    from testbed.sim.highway_map import HighwayRoad
    from testbed.sim.network import BuiltNetwork
    from testbed.sim.route import EgoRoute


@dataclass(frozen=True)
class EpisodeSetup:
    """A validated episode: scenario, seed, mode, network, route and driver parameters.

    Attributes:
        network: SUMO's built network, or highway-env's road read into our map frame;
            either way ``network.name`` is the intersection's library name.
        net: the sumolib network (SUMO only; None for highway-env).
    """

    scenario: Scenario
    seed: int
    mode: Mode
    world: WorldInputs
    driver: DriverParams
    #: predictor model file given on the command line (overrides assistance.model)
    model: Path | None = None

    @property
    def network(self) -> BuiltNetwork | HighwayRoad:
        return self.world.network

    @property
    def net(self) -> sumolib.net.Net | None:
        return self.world.net

    @property
    def route(self) -> EgoRoute:
        return self.world.route

    def make_world(self, rng: np.random.Generator) -> World:
        """The episode's world, not started yet (``reset()`` starts it)."""
        return world_class(self.scenario.backend)(self.scenario, self.network, self.route,
                                                  self.net, self.seed, rng)


def prepare(scenario: Scenario | str | Path, *, seed: int | None = None,
            mode: Mode | None = None, backend: Backend | None = None,
            cache_dir: Path | None = None, model: Path | None = None) -> EpisodeSetup:
    """Validate and build everything an episode needs. Raises InputError on bad input.

    ``model`` (assisted mode): the predictor's model file, instead of the scenario's
    ``assistance.model``.
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    if backend is not None:
        scenario = replace(scenario, backend=backend)
    src = scenario.source or "<scenario>"
    mode = mode or scenario.assistance.mode
    if model is not None and mode is not Mode.ASSISTED:
        raise InputError("--model", "", "a predictor model is used only with --mode assisted")
    if mode is Mode.ASSISTED:
        _check_assistance(scenario, model)
    if seed is not None and not 0 <= seed <= MAX_SEED:
        raise InputError("--seed", "", f"must be in [0, {MAX_SEED}] (SUMO's seeds are 32-bit"
                                       f" signed integers), got {seed}")
    try:
        params = PROFILES.get(scenario.driver.profile)
    except KeyError as exc:
        raise InputError(src, "driver.profile", str(exc.args[0])) from None
    try:
        params = params.with_overrides(scenario.driver.params)
    except KeyError as exc:
        raise InputError(src, "", str(exc.args[0])) from None
    except ValueError as exc:
        raise InputError(src, "driver.params", str(exc)) from None
    seed = scenario.seed if seed is None else seed
    world = build_world_inputs(scenario, cache_dir)
    return EpisodeSetup(scenario, seed, mode, world, params,
                        None if model is None else Path(model).resolve())


def _check_assistance(scenario: Scenario, model: Path | None) -> None:
    """The assisted mode's settings: the predictor's model file exists."""
    if model is not None:
        if not Path(model).is_file():
            raise InputError("--model", "", f"model file not found: {model}")
    elif scenario.assistance.model is not None:
        path = (scenario.base_dir / scenario.assistance.model).resolve()
        if not path.is_file():
            raise InputError(scenario.source or "<scenario>", "assistance.model",
                             f"model file not found: {path}")
