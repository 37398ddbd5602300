"""Everything checked and built before an episode runs.

All user input is validated here (scenario, network, routes, driver parameters), so a
bad input fails with one clear :class:`InputError` before any simulator starts or any
output is written.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import sumolib

from testbed.drivers import PROFILES, DriverParams
from testbed.errors import InputError
from testbed.scenario import Backend, Mode, Scenario, load_scenario
from testbed.sim.base import BACKENDS, World
from testbed.sim.highway_map import HighwayRoad, check_scenario
from testbed.sim.network import (
    BuiltNetwork,
    build_library_network,
    library_names,
    user_network,
    validate_net_file,
)
from testbed.sim.route import EgoRoute, build_route, edge_manoeuvre, load_net
from testbed.sim.traffic import approach_edge, background_flows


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
    network: BuiltNetwork | HighwayRoad
    net: sumolib.net.Net | None
    route: EgoRoute
    driver: DriverParams
    #: predictor model file given on the command line (overrides assistance.model)
    model: Path | None = None

    def make_world(self, rng: np.random.Generator) -> World:
        """The episode's world, not started yet (``reset()`` starts it)."""
        # Imported here, so each backend's simulator loads only when it is used.
        if self.scenario.backend == Backend.HIGHWAY:
            import testbed.sim.highway
        else:
            import testbed.sim.sumo  # noqa: F401  (registers the backend)

        world_cls = BACKENDS.get(str(self.scenario.backend))
        return world_cls(self.scenario, self.network, self.route, self.net,
                         self.seed, rng)


def _ego_edges(scenario: Scenario, network: BuiltNetwork, net: sumolib.net.Net
               ) -> tuple[str, str]:
    src = scenario.source or "<scenario>"
    ego = scenario.ego
    entry = approach_edge(network, ego.entry, True, src, "ego.entry")
    if ego.exit is not None:
        exit_edge = approach_edge(network, ego.exit, False, src, "ego.exit")
    elif not network.approaches:
        raise InputError(src, "ego.exit", "a user network needs an explicit exit edge")
    else:
        matches = [a.outgoing_edge for _, a in sorted(network.approaches.items())
                   if net.getShortestPath(net.getEdge(entry),
                                          net.getEdge(a.outgoing_edge))[0] is not None
                   and edge_manoeuvre(net, entry, a.outgoing_edge) == ego.manoeuvre]
        if not matches:
            raise InputError(src, "ego.manoeuvre", f"no {ego.manoeuvre} from approach "
                                                   f"{ego.entry!r} in {network.name}")
        exit_edge = matches[0]
    for eid, name in ((entry, "ego.entry"), (exit_edge, "ego.exit")):
        if not net.hasEdge(eid):
            raise InputError(src, name, f"edge {eid!r} is not in the network")
    if ego.manoeuvre is not None:
        got = edge_manoeuvre(net, entry, exit_edge)
        if got != ego.manoeuvre:
            raise InputError(src, "ego.manoeuvre", f"entry {ego.entry!r} to exit {ego.exit!r}"
                                                   f" is a {got}, not a {ego.manoeuvre}")
    return entry, exit_edge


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
    if seed is not None and seed < 0:
        raise InputError("--seed", "", f"must be >= 0, got {seed}")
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
    if scenario.backend == Backend.HIGHWAY:
        return _prepare_highway(scenario, seed, mode, params, model)
    if scenario.network.library is not None:
        if scenario.network.library not in library_names():
            raise InputError(src, "network.library",
                             f"no such library network {scenario.network.library!r} (known: "
                             f"{', '.join(library_names())})")
        network = build_library_network(scenario.network.library, scenario.signals,
                                        cache_dir=cache_dir)
    else:
        path = scenario.network_file()
        assert path is not None
        validate_net_file(path, src)  # names the scenario and network.file
        network = user_network(path)
    net = load_net(network.net_file)
    entry, exit_edge = _ego_edges(scenario, network, net)
    route = build_route(net, entry, exit_edge, source=src,
                        goal_past_junction_m=scenario.ego.goal_past_junction_m)
    if not route.crossings:
        raise InputError(src, "ego", "the route crosses no junction")
    if scenario.ego.depart_pos_m >= route.crossings[0].s_stop - 5.0:
        raise InputError(src, "ego.depart_pos_m",
                         f"must be at least 5 m before the stop line at "
                         f"{route.crossings[0].s_stop:.1f} m")
    background_flows(scenario, network, net)  # every flow checked before anything runs
    return EpisodeSetup(scenario, seed, mode, network, net, route, params,
                        None if model is None else Path(model).resolve())


def _prepare_highway(scenario: Scenario, seed: int, mode: Mode, params: DriverParams,
                     model: Path | None) -> EpisodeSetup:
    """highway-env's intersection: what it cannot express is refused (check_scenario)."""
    check_scenario(scenario)
    from testbed.sim.highway import load_road
    from testbed.sim.highway_map import build_route as build_highway_route

    assert scenario.network.library is not None  # check_scenario refused user nets
    road = load_road(scenario.network.library)
    route = build_highway_route(road, scenario)
    return EpisodeSetup(scenario, seed, mode, road, None, route, params,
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
