"""The intersection library and the network builder (testbed.sim.network)."""

from __future__ import annotations

import math
import shutil
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import sumolib

from testbed.errors import InputError
from testbed.scenario import SignalConfig
from testbed.sim import network
from testbed.sim.network import (
    BuiltNetwork,
    build_library_network,
    library_names,
    netconvert_binary,
    netgenerate_binary,
    user_network,
    validate_net_file,
)

LIBRARY = ["four_way_signalised", "four_way_unsignalised", "t_junction", "roundabout",
           "left_turn_lane"]


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> dict[str, BuiltNetwork]:
    cache = tmp_path_factory.mktemp("cache")
    return {name: build_library_network(name, SignalConfig(), cache) for name in LIBRARY}


@pytest.fixture(scope="module")
def nets(built: dict[str, BuiltNetwork]) -> dict[str, sumolib.net.Net]:
    return {name: sumolib.net.readNet(str(b.net_file), withInternal=True, withPrograms=True)
            for name, b in built.items()}


def test_library_names_lists_the_library() -> None:
    assert set(LIBRARY) <= set(library_names())


def test_binaries_exist() -> None:
    assert netconvert_binary().is_file()
    assert netgenerate_binary().is_file()


@pytest.mark.parametrize("name", LIBRARY)
def test_approaches_meet_the_central_junctions(name: str, built: dict[str, BuiltNetwork],
                                               nets: dict[str, sumolib.net.Net]) -> None:
    b, net = built[name], nets[name]
    assert b.net_file.is_file()
    assert b.approaches
    assert set(b.approaches) <= {"north", "east", "south", "west"}
    for arm in b.approaches.values():
        assert net.getEdge(arm.incoming_edge).getToNode().getID() in b.junctions
        assert net.getEdge(arm.outgoing_edge).getFromNode().getID() in b.junctions
    for node in net.getNodes():  # the fringe: dead ends, no turnarounds there
        if node.getID() not in b.junctions:
            assert node.getType() == "dead_end"
            assert node.getConnections() == []


@pytest.mark.parametrize("name", LIBRARY)
def test_every_approach_reaches_every_other(name: str, built: dict[str, BuiltNetwork],
                                            nets: dict[str, sumolib.net.Net]) -> None:
    b, net = built[name], nets[name]
    for a in b.approaches.values():
        for c in b.approaches.values():
            if a is c:
                continue
            route, _ = net.getShortestPath(net.getEdge(a.incoming_edge),
                                           net.getEdge(c.outgoing_edge))
            assert route is not None, f"{a.name} -> {c.name}"


@pytest.mark.parametrize("name", ["four_way_signalised", "four_way_unsignalised", "t_junction",
                                  "left_turn_lane"])
def test_single_junction_has_every_turn(name: str, built: dict[str, BuiltNetwork],
                                        nets: dict[str, sumolib.net.Net]) -> None:
    b, net = built[name], nets[name]
    for a in b.approaches.values():
        targets = {e.getID() for e in net.getEdge(a.incoming_edge).getOutgoing()}
        assert {c.outgoing_edge for c in b.approaches.values() if c is not a} <= targets


def test_signalised_junctions_have_a_programme(built: dict[str, BuiltNetwork],
                                               nets: dict[str, sumolib.net.Net]) -> None:
    for name in LIBRARY:
        b, node = built[name], nets[name].getNode(built[name].junctions[0])
        assert b.signalised == (node.getType() == "traffic_light"), name
    tls = nets["four_way_signalised"].getTLS("C")
    durations = [p.duration for p in tls.getPrograms()["0"].getPhases()]
    cfg = SignalConfig()
    assert durations == [cfg.green_s, cfg.amber_s, cfg.all_red_s] * 2


def _directions(lane: sumolib.net.lane.Lane) -> set[str]:
    return {c.getDirection() for c in lane.getOutgoing()}


def test_left_turn_lane_is_dedicated_and_protected(built: dict[str, BuiltNetwork],
                                                   nets: dict[str, sumolib.net.Net]) -> None:
    net = nets["left_turn_lane"]
    phases = net.getTLS("C").getPrograms()["0"].getPhases()
    for arm in built["left_turn_lane"].approaches.values():
        lanes = net.getEdge(arm.incoming_edge).getLanes()
        assert len(lanes) == 3
        assert len(net.getEdge(arm.outgoing_edge).getLanes()) == 2
        # Leftmost lane: left turns (and U-turns), never straight or right.
        assert _directions(lanes[2]) == {"l", "t"}
        assert _directions(lanes[0]) == {"r", "s"}
        assert _directions(lanes[1]) == {"s"}
        left = next(c for c in lanes[2].getOutgoing() if c.getDirection() == "l")
        # A protected phase: this left has a full green while every through movement is red.
        through = [c.getTLLinkIndex() for e in net.getEdges() for c in
                   [c for ln in e.getLanes() for c in ln.getOutgoing()]
                   if c.getDirection() == "s" and c.getTLSID() == "C"]
        assert any(p.state[left.getTLLinkIndex()] == "G"
                   and all(p.state[i] == "r" for i in through) for p in phases)


def test_roundabout_is_a_real_two_lane_roundabout(built: dict[str, BuiltNetwork],
                                                  nets: dict[str, sumolib.net.Net]) -> None:
    assert b"<roundabout " in built["roundabout"].net_file.read_bytes()
    net = nets["roundabout"]
    (ring,) = net.getRoundabouts()
    assert set(ring.getNodes()) == set(built["roundabout"].junctions)
    for eid in ring.getEdges():
        edge = net.getEdge(eid)
        assert edge.getLaneNumber() == 2
        for lane in edge.getLanes():
            radii = [math.hypot(x, y) for x, y in lane.getShape()]
            assert min(radii) > 19.0
            assert max(radii) < 25.0
    for arm in built["roundabout"].approaches.values():
        assert net.getEdge(arm.incoming_edge).getLaneNumber() == 2
        assert net.getEdge(arm.outgoing_edge).getLaneNumber() == 2


def test_priority_junctions(nets: dict[str, sumolib.net.Net]) -> None:
    assert nets["four_way_unsignalised"].getNode("C").getType() == "priority_stop"
    stop = nets["four_way_unsignalised"].getEdge("S2C").getLanes()[0].getOutgoing()
    assert {c.getState() for c in stop} == {"s"}  # STOP sign on the minor road
    major = nets["four_way_unsignalised"].getEdge("W2C").getLanes()[0].getOutgoing()
    assert any(c.getState() == "M" for c in major)
    stem = nets["t_junction"].getEdge("S2C").getLanes()[0].getOutgoing()
    assert {c.getState() for c in stem} == {"m"}  # the stem yields


def test_builds_are_reproducible_and_cached(tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    a = build_library_network("left_turn_lane", SignalConfig(), tmp_path / "a")
    b = build_library_network("left_turn_lane", SignalConfig(), tmp_path / "b")
    assert a.net_file.name == b.net_file.name
    assert a.net_file.read_bytes() == b.net_file.read_bytes()
    assert b"generated on" not in a.net_file.read_bytes()
    mtime = a.net_file.stat().st_mtime_ns

    def no_netconvert(*args: object, **kwargs: object) -> None:
        raise AssertionError(f"the cached network was rebuilt: {args}")

    # a cache hit runs no SUMO tool at all
    monkeypatch.setattr(network.subprocess, "run", no_netconvert)
    again = build_library_network("left_turn_lane", SignalConfig(), tmp_path / "a")
    assert again == a
    assert again.net_file.stat().st_mtime_ns == mtime
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == [a.net_file.name]


def test_cache_dir_from_environment(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TESTBED_CACHE", str(tmp_path))
    b = build_library_network("t_junction", SignalConfig())
    assert b.net_file.parent == tmp_path / "networks"


def test_signal_timings_are_exact(tmp_path: Path) -> None:
    cfg = SignalConfig(green_s=20.5, amber_s=4.5, all_red_s=0.0, left_green_s=6.0)
    b = build_library_network("left_turn_lane", cfg, tmp_path)
    default = build_library_network("left_turn_lane", SignalConfig(), tmp_path)
    assert b.net_file != default.net_file
    net = sumolib.net.readNet(str(b.net_file), withPrograms=True)
    durations = [p.duration for p in net.getTLS("C").getPrograms()["0"].getPhases()]
    assert durations == [20.5, 4.5, 6.0, 4.5] * 2  # no all-red phase when all_red_s == 0
    # Unsignalised nets ignore the signal programme, so they share one cache entry.
    u1 = build_library_network("t_junction", cfg, tmp_path)
    assert u1.net_file == build_library_network("t_junction", SignalConfig(), tmp_path).net_file


def test_concurrent_builds_are_safe(tmp_path: Path) -> None:
    with ThreadPoolExecutor(4) as pool:
        results = list(pool.map(
            lambda _: build_library_network("roundabout", SignalConfig(), tmp_path), range(4)))
    assert len({r.net_file for r in results}) == 1
    validate_net_file(results[0].net_file)
    assert [p.name for p in tmp_path.iterdir()] == [results[0].net_file.name]


# --- broken library entries -------------------------------------------------------------

@pytest.fixture
def fake_library(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    lib = tmp_path / "lib"
    shutil.copytree(network.LIBRARY_DIR / "t_junction", lib / "t")
    monkeypatch.setattr(network, "LIBRARY_DIR", lib)
    return lib / "t"


def test_unknown_library_name() -> None:
    with pytest.raises(InputError, match="no such library network"):
        build_library_network("no_such_net", SignalConfig())


def test_unknown_yaml_key(fake_library: Path, tmp_path: Path) -> None:
    yml = fake_library / "network.yaml"
    yml.write_text(yml.read_text() + "colour: red\n")
    with pytest.raises(InputError) as err:
        build_library_network("t", SignalConfig(), tmp_path / "c")
    assert err.value.field == "colour"
    assert err.value.message == "unknown key"


def test_missing_input_file(fake_library: Path, tmp_path: Path) -> None:
    (fake_library / "net.edg.xml").unlink()
    with pytest.raises(InputError) as err:
        build_library_network("t", SignalConfig(), tmp_path / "c")
    assert err.value.field == "inputs.edges"
    assert "not found" in err.value.message


def test_netconvert_failure_is_reported(fake_library: Path, tmp_path: Path) -> None:
    edges = fake_library / "net.edg.xml"
    edges.write_text(edges.read_text().replace('from="S"', 'from="nowhere"'))
    with pytest.raises(InputError, match=r"netconvert failed.*nowhere"):
        build_library_network("t", SignalConfig(), tmp_path / "c")
    assert list((tmp_path / "c").iterdir()) == []  # nothing half-built left behind


def test_bad_approach_edge(fake_library: Path, tmp_path: Path) -> None:
    yml = fake_library / "network.yaml"
    yml.write_text(yml.read_text().replace("incoming: S2C", "incoming: X2C"))
    with pytest.raises(InputError) as err:
        build_library_network("t", SignalConfig(), tmp_path / "c")
    assert err.value.field == "approaches.south.incoming"


def test_input_change_invalidates_cache(fake_library: Path, tmp_path: Path) -> None:
    first = build_library_network("t", SignalConfig(), tmp_path / "c")
    edges = fake_library / "net.edg.xml"
    edges.write_text(edges.read_text().replace('speed="13.89"', 'speed="11.11"', 1))
    assert build_library_network("t", SignalConfig(), tmp_path / "c").net_file != first.net_file


# --- user nets ----------------------------------------------------------------------------

def test_user_network(built: dict[str, BuiltNetwork], tmp_path: Path) -> None:
    path = tmp_path / "mine.net.xml"
    shutil.copy(built["four_way_signalised"].net_file, path)
    user = user_network(path)
    assert user.name == "mine"
    assert user.net_file == path
    assert user.approaches == {}
    assert user.junctions == ("C",)
    assert user.signalised
    assert set(user_network(built["roundabout"].net_file).junctions) == {"RE", "RN", "RS", "RW"}


@pytest.mark.parametrize(("content", "message"), [
    (None, "not found"),
    (b"", "empty"),
    (b'<net version="1.20">\n    <edge id="a" from="x" to="y"/>\n', "not well-formed"),
    (b"\x00\x01 this is not xml at all", "not well-formed"),
    (b'<routes><vehicle id="v" depart="0"/></routes>', "not <net>"),
    (b'<net version="1.20"><location netOffset="0,0"/></net>', "no edges"),
])
def test_validate_rejects_bad_files(tmp_path: Path, content: bytes | None,
                                    message: str) -> None:
    path = tmp_path / "bad.net.xml"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(InputError, match=message):
        validate_net_file(path)
    with pytest.raises(InputError, match=message):
        user_network(path)


def test_validate_names_the_source(tmp_path: Path) -> None:
    with pytest.raises(InputError) as err:
        validate_net_file(tmp_path / "gone.net.xml", source="scenario.yaml")
    assert err.value.source == "scenario.yaml"
    assert "gone.net.xml" in err.value.message
