"""The highway-env backend: World contract, determinism, route and map, refusals."""

from __future__ import annotations

import hashlib
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import Point

from testbed.datatypes import AppliedControl, Manoeuvre, WorldState
from testbed.errors import InputError, SimulationError
from testbed.loop.setup import EpisodeSetup, prepare
from testbed.scenario import Backend, SignalConfig, load_scenario
from testbed.sim.dynamics import step_bicycle
from testbed.sim.highway import HighwayWorld
from testbed.sim.highway_map import HighwayRoad, map_geometry

ROOT = Path(__file__).resolve().parents[1]
LIB = ROOT / "scenarios" / "library"
UNSIG = LIB / "four_way_unsignalised.yaml"


def _setup(warmup_s: float = 3.0, **ego: object) -> EpisodeSetup:
    sc = load_scenario(UNSIG)
    sc = replace(sc, traffic=replace(sc.traffic, warmup_s=(warmup_s, warmup_s)),
                 ego=replace(sc.ego, **ego))  # type: ignore[arg-type]
    return prepare(sc, backend=Backend.HIGHWAY, seed=0)


@pytest.fixture(scope="module")
def setup() -> EpisodeSetup:
    return _setup()


def _world(setup: EpisodeSetup, seed: int = 0) -> HighwayWorld:
    world = setup.make_world(np.random.default_rng(seed))
    assert isinstance(world, HighwayWorld)
    return world


def _digest(states: list[WorldState]) -> str:
    h = hashlib.sha256()
    for s in states:
        e, o = s.ego, s.others
        h.update(repr((s.time_s, e.x_m, e.y_m, e.heading_rad, e.speed_mps, o.ids, o.lane_ids,
                       s.ego_lane_id)).encode())
        for arr in (o.xy_m, o.heading_rad, o.speed_mps, o.accel_mps2, o.lane_pos_m, o.signals):
            h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()


def _run(setup: EpisodeSetup, seed: int, ticks: int) -> list[WorldState]:
    with _world(setup, seed) as w:
        states = [w.reset()]
        for k in range(ticks):
            states.append(w.step(AppliedControl(0.02 * math.sin(k / 10.0), 0.3)))
    return states


# -- World contract ------------------------------------------------------------------------
def test_reset_step_close_contract(setup: EpisodeSetup) -> None:
    w = _world(setup)
    with pytest.raises(SimulationError):
        _ = w.ego
    with pytest.raises(SimulationError):
        w.step(AppliedControl(0.0, 0.0))
    s0 = w.reset()
    assert s0.time_s == 0.0
    assert s0.signals == ()
    assert s0.ego_lane_id == setup.route.lanes[0]
    s1 = w.step(AppliedControl(0.0, 0.0))
    assert s1.time_s == pytest.approx(0.1)
    for s in (s0, s1):
        o = s.others
        assert np.all(np.isfinite(o.xy_m))
        assert np.all(np.isfinite(o.speed_mps))
        assert np.all(np.isfinite(o.lane_pos_m))
        assert set(o.kinds) <= {"passenger"}
        assert np.all(o.length_m == 5.0)
        assert np.all(o.width_m == 2.0)
        assert all(lane in setup.network.lanes for lane in o.lane_ids)  # type: ignore[union-attr]
    w.reset()  # a second reset starts over
    assert w.step(AppliedControl(0.0, 0.0)).time_s == pytest.approx(0.1)
    w.close()
    w.close()
    with pytest.raises(SimulationError):
        w.step(AppliedControl(0.0, 0.0))


def test_ego_moves_exactly_as_our_bicycle(setup: EpisodeSetup) -> None:
    """Known answer: 2 s at constant speed straight up the south approach is speed * 2 m;
    and any control gives exactly step_bicycle's state, tick by tick."""
    with _world(setup) as w:
        s = w.reset()
        start = s.ego
        assert start.heading_rad == pytest.approx(math.pi / 2)
        for _ in range(20):
            s = w.step(AppliedControl(0.0, 0.0))
        assert s.ego.y_m - start.y_m == pytest.approx(2.0 * start.speed_mps, abs=1e-9)
        assert s.ego.x_m == pytest.approx(start.x_m, abs=1e-9)
        expect = s.ego
        for k in range(15):
            control = AppliedControl(0.05 * (k % 3 - 1), -1.0 + 0.2 * k)
            expect = step_bicycle(expect, control, 0.1)
            s = w.step(control)
            assert s.ego == expect


def test_nan_control_is_refused_clearly(setup: EpisodeSetup) -> None:
    with _world(setup) as w:
        w.reset()
        bad = object.__new__(AppliedControl)  # bypasses AppliedControl's own check
        object.__setattr__(bad, "road_wheel_angle_rad", float("nan"))
        object.__setattr__(bad, "accel_mps2", 0.0)
        with pytest.raises(SimulationError, match="non-finite control"):
            w.step(bad)
        assert w.step(AppliedControl(0.0, 0.0)).time_s == pytest.approx(0.1)  # still usable
    with pytest.raises(ValueError, match="finite"):
        AppliedControl(0.0, float("nan"))


# -- determinism ---------------------------------------------------------------------------
def test_same_seed_same_states_other_seed_differs(setup: EpisodeSetup) -> None:
    a, b = _run(setup, 3, 60), _run(setup, 3, 60)
    assert _digest(a) == _digest(b)
    assert _digest(_run(setup, 4, 60)) != _digest(a)


def test_same_seed_same_states_in_a_fresh_process(setup: EpisodeSetup) -> None:
    code = ("import sys; sys.path.insert(0, 'tests'); import test_highway as t; "
            "print(t._digest(t._run(t._setup(), 3, 60)))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout.split()[-1]
    assert out == _digest(_run(setup, 3, 60))


# -- route and map -------------------------------------------------------------------------
def test_route_crosses_the_junction_with_foes(setup: EpisodeSetup) -> None:
    route, road = setup.route, setup.network
    assert isinstance(road, HighwayRoad)
    assert road.approaches == {"south": 0, "west": 1, "north": 2, "east": 3}
    assert route.lanes == ("o0:ir0:0", "ir0:il1:0", "il1:o1:0")
    assert route.manoeuvre == Manoeuvre.LEFT
    (c,) = route.crossings
    centre = Point(0.0, 0.0)
    mid = Point(*route.path.point_at(0.5 * (c.s_stop + c.s_exit)))
    assert mid.distance(centre) < 8.0  # the path goes through the junction
    assert c.s_stop < min(c.conflict_s)
    assert max(c.conflict_s) < c.s_exit
    assert not c.on_major_road
    assert c.link_state == "m"
    assert set(c.foe_lanes) <= set(road.lanes)
    # A left turn from the minor road crosses both major streams and the opposite one.
    assert {"o1:ir1:0", "o2:ir2:0", "o3:ir3:0"} <= set(c.foe_lanes)
    assert all(fe.ego_yields for entries in c.foe_lanes.values() for fe in entries)
    assert route.on_road(*route.path.point_at(c.s_stop + 3.0))
    assert not route.on_road(30.0, 30.0)
    assert route.goal_s > c.s_exit


def test_major_road_straight_has_right_of_way() -> None:
    setup = _setup(entry="east", manoeuvre=Manoeuvre.STRAIGHT)
    (c,) = setup.route.crossings
    assert c.on_major_road
    assert c.link_state == "M"
    assert c.foe_lanes
    assert not any(fe.ego_yields for es in c.foe_lanes.values() for fe in es)


def test_map_geometry(setup: EpisodeSetup) -> None:
    assert isinstance(setup.network, HighwayRoad)
    geo = map_geometry(setup.network)
    assert len(geo.road) == 1  # one surface: overlapping rings would fill as holes
    assert not geo.signal_heads
    assert not geo.stop_lines
    assert geo.curbs
    assert geo.markings
    assert {m.kind.value for m in geo.markings} == {"solid", "dashed"}
    xmin, ymin, xmax, ymax = geo.bounds
    assert xmin < -100
    assert xmax > 100
    assert ymin < -100
    assert ymax > 100
    # Give-way lines across the minor road's two approaches (south, north), at their ends.
    assert len(geo.give_way_lines) == 2
    south = min(geo.give_way_lines, key=lambda g: float(g[:, 1].mean()))
    assert np.allclose(sorted(south[:, 0]), [0.0, 4.0])
    assert np.allclose(south[:, 1], -11.0)
    assert _world(setup).geometry.bounds == geo.bounds


# -- refusals ------------------------------------------------------------------------------
@pytest.mark.parametrize(("name", "field", "words"), [
    ("roundabout.yaml", "network.library", "'roundabout' has no highway-env counterpart"),
    ("t_junction.yaml", "network.library", "'t_junction' has no highway-env counterpart"),
    ("four_way_signalised.yaml", "network.library", "highway supports: four_way_unsignalised"),
])
def test_unsupported_library_networks_are_refused(name: str, field: str, words: str) -> None:
    with pytest.raises(InputError) as err:
        prepare(LIB / name, backend=Backend.HIGHWAY)
    assert err.value.field == field
    assert words in err.value.message


def test_unexpressible_features_are_refused() -> None:
    sc = load_scenario(UNSIG)
    cases = [
        (replace(sc, signals=SignalConfig(green_s=30.0)), "signals", "unsignalised"),
        (replace(sc, ego=replace(sc.ego, manoeuvre=Manoeuvre.U_TURN)), "ego.manoeuvre",
         "U-turn"),
        (replace(sc, ego=replace(sc.ego, entry="S2C")), "ego.entry", "not an approach"),
        (replace(sc, traffic=replace(sc.traffic, flows=(
            replace(sc.traffic.flows[0], entry="E2C"),))), "traffic.flows[0].entry",
         "between approaches"),
        (replace(sc, step_s=0.3), "step_s", "whole hertz"),
        (replace(sc, network=replace(sc.network, library=None, file="x.net.xml")),
         "network.file", "user networks"),
    ]
    for scenario, field, words in cases:
        with pytest.raises(InputError) as err:
            prepare(scenario, backend=Backend.HIGHWAY)
        assert err.value.field == field, err.value
        assert words in err.value.message, err.value
