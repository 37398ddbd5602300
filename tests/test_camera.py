"""Camera renderer: projection known answers, clipping, occlusion, determinism, faults."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from testbed.datatypes import DriverInput, EgoState, RoadUsers, TrafficSignal, WorldState
from testbed.scenario import FaultConfig, FaultKind, SignalConfig, Weather
from testbed.scenario.sensors import CameraConfig, CameraMount
from testbed.sensors.camera import Pinhole
from testbed.sensors.lighting import PRESETS
from testbed.sensors.projection import clip_polygons, ring_successors
from testbed.sensors.render import Renderer
from testbed.sensors.rig import CameraRig
from testbed.sensors.suite import SensorSuite
from testbed.sim.mapgeometry import LaneMarking, MapGeometry, MarkingKind, SignalHead

W, H = 128, 96


def road_map(heads: bool = True) -> MapGeometry:
    """A straight two-lane road along +x through the origin, 400 m long."""
    road = np.array([[-200.0, -3.5], [200.0, -3.5], [200.0, 3.5], [-200.0, 3.5]])
    centre = np.array([[-200.0, 0.0], [200.0, 0.0]])
    return MapGeometry(road=(road,), markings=(LaneMarking(centre, MarkingKind.DASHED),),
                       curbs=(road[:2], road[2:]),
                       signal_heads=(SignalHead("J", 0, (30.0, -4.5), math.pi),) if heads else ())


def users(xs: list[float], ids: list[str]) -> RoadUsers:
    n = len(xs)
    z = np.zeros(n)
    return RoadUsers(tuple(ids), np.stack([xs, z - 1.75], 1), z, z, z, np.full(n, 4.6),
                     np.full(n, 1.8), np.zeros(n, np.int64), ("",) * n, z, ("passenger",) * n)


def state(t: float = 0.0, others: RoadUsers | None = None) -> WorldState:
    ego = EgoState(x_m=0.0, y_m=-1.75, heading_rad=0.0, speed_mps=10.0)
    return WorldState(t, ego, others or RoadUsers.empty(), (TrafficSignal("J", "G"),))


def test_optical_axis_lands_at_principal_point_and_offsets_scale_with_f() -> None:
    cam = Pinhole(CameraMount("front", x_m=0.0, y_m=0.0, z_m=1.4, pitch_deg=0.0,
                              hfov_deg=90.0), W, H)
    assert cam.f_px == pytest.approx(64.0)
    rot, centre = cam.pose(0.0, 0.0, 0.0)
    on_axis = rot @ (np.array([10.0, 0.0, 1.4]) - centre)
    right = rot @ (np.array([10.0, -2.0, 1.4]) - centre)  # 2 m to the right, 10 m ahead
    uv = cam.project(np.stack([on_axis, right]))
    np.testing.assert_allclose(uv[0], [cam.cx_px, cam.cy_px], atol=1e-9)
    np.testing.assert_allclose(uv[1], [cam.cx_px + 64.0 * 2.0 / 10.0, cam.cy_px], atol=1e-9)


def test_pose_follows_ego_heading() -> None:
    cam = Pinhole(CameraMount("left", x_m=0.0, y_m=0.0, z_m=1.0, yaw_deg=90.0, pitch_deg=0.0),
                  W, H)
    rot, centre = cam.pose(5.0, 5.0, math.pi / 2)  # ego faces north, camera faces west
    p = rot @ (np.array([-5.0, 5.0, 1.0]) - centre)
    np.testing.assert_allclose(p, [0.0, 0.0, 10.0], atol=1e-9)


@pytest.mark.parametrize("pitch", [0.0, 5.0])
def test_horizon_row(pitch: float) -> None:
    cam = Pinhole(CameraMount("front", pitch_deg=pitch, hfov_deg=90.0), W, H)
    expected = cam.cy_px - 64.0 * math.tan(math.radians(pitch))
    assert cam.horizon_v_px == pytest.approx(expected)
    rot, centre = cam.pose(0.0, 0.0, 0.0)
    far = rot @ (np.array([1e6, 0.0, 0.0]) - centre)
    assert cam.project(far[None])[0, 1] == pytest.approx(expected, abs=1e-3)


def test_near_plane_clipping_keeps_only_the_front_part() -> None:
    square = np.array([[-1.0, 0.0, -5.0], [1.0, 0.0, -5.0], [1.0, 0.0, 5.0], [-1.0, 0.0, 5.0]])
    behind = square - np.array([0.0, 0.0, 20.0])
    pts = np.concatenate([square, behind])
    ids = np.repeat([0, 1], 4)
    out, oid = clip_polygons(pts, ids, ring_successors(np.array([4, 4])), 0.5)
    assert set(oid.tolist()) == {0}
    assert out[:, 2].min() == pytest.approx(0.5)
    assert len(out) == 4
    assert np.all(out[:, 2] >= 0.5 - 1e-12)


def test_single_face_clipping_matches_the_batched_clipping() -> None:
    # The painter clips the few box faces that cross the near plane one at a time; the
    # images stay those of the batched clipping only if the arithmetic is the same.
    from testbed.sensors.painter import _clipped_ring
    from testbed.sensors.projection import split_rings, to_pixels

    rng = np.random.default_rng(3)
    for _ in range(200):
        quad = rng.normal(0.0, 3.0, (4, 3))
        quad[:, 2] += 1.0
        pts, pid = clip_polygons(quad, np.zeros(4, np.int64), ring_successors(np.array([4])),
                                 0.3)
        rings, _ = split_rings(to_pixels(pts, 58.6, 63.5, 47.5), pid)
        one = _clipped_ring(quad.tolist(), 0.3, 58.6, 63.5, 47.5)
        if rings:
            np.testing.assert_array_equal(one, rings[0])
        else:
            assert len(one) < 3


def test_ground_crossing_behind_the_camera_draws_nothing_above_the_horizon() -> None:
    # The road polygon surrounds the camera (its vertices are behind it): unclipped it
    # would smear over the sky.
    light = PRESETS[Weather.CLEAR]
    r = Renderer(road_map(heads=False), replace(CameraConfig(), blur_sigma_px=0.0), light)
    img = r.render(state())["front"]
    horizon = int(math.floor(r.cams[0].horizon_v_px)) - 1
    sky = r._bg[0]
    np.testing.assert_array_equal(img[:horizon], sky[:horizon])
    asphalt = np.array(light.asphalt)
    bottom_centre = img[H - 2, W // 2].astype(int)
    assert np.abs(bottom_centre - asphalt).max() <= 2  # the lane under the car is road


def test_near_box_hides_far_box() -> None:
    r = Renderer(road_map(), CameraConfig(), PRESETS[Weather.CLEAR])
    mid = (int(round(r.cams[0].cy_px)) + 4, W // 2)
    near_only = r.render(state(0.0, users([10.0], ["near"])))["front"][mid]
    far_only = r.render(state(0.0, users([25.0], ["far1"])))["front"][mid]
    both = r.render(state(0.0, users([25.0, 10.0], ["far1", "near"])))["front"][mid]
    assert not np.array_equal(near_only, far_only)
    np.testing.assert_array_equal(both, near_only)
    both_rev = r.render(state(0.0, users([10.0, 25.0], ["near", "far1"])))["front"][mid]
    np.testing.assert_array_equal(both_rev, near_only)


def _rig(seed: int, weather: Weather = Weather.CLEAR) -> CameraRig:
    return CameraRig(road_map(), CameraConfig(), weather, np.random.default_rng(seed))


def test_same_seed_same_images_and_noise_differs_between_seeds() -> None:
    a, b, c = _rig(3, Weather.RAIN), _rig(3, Weather.RAIN), _rig(4, Weather.RAIN)
    for k in range(3):
        s = state(0.1 * k, users([15.0 + k], ["car"]))
        ia, ib, ic = a.capture(s, ()), b.capture(s, ()), c.capture(s, ())
        assert set(ia) == {"front", "left", "right"}
        for name in ia:
            assert ia[name].shape == (H, W, 3)
            assert ia[name].dtype == np.uint8
            np.testing.assert_array_equal(ia[name], ib[name])
        assert not np.array_equal(ia["front"], ic["front"])


@pytest.mark.parametrize("kind", [FaultKind.CAMERA_BLACKOUT, FaultKind.FROZEN_FRAME,
                                  FaultKind.GARBAGE_FRAME])
def test_camera_faults_give_valid_images(kind: FaultKind) -> None:
    suite = SensorSuite(np.random.default_rng(0), camera=CameraConfig(), geometry=road_map(),
                        faults=(FaultConfig(kind, 0.2, 0.3),))
    frames = [suite.measure(state(0.1 * k, users([20.0 - k], ["car"])), DriverInput(0, 0, 0))
              for k in range(8)]
    for f in frames:
        assert f.images is not None
        for img in f.images.values():
            assert img.shape == (H, W, 3)
            assert img.dtype == np.uint8
    on = [f for f in frames if kind.value in f.faults_active]
    assert len(on) == 3
    assert on[0].images is not None
    front = on[0].images["front"]
    if kind == FaultKind.CAMERA_BLACKOUT:
        assert int(front.max()) == 0
    elif kind == FaultKind.FROZEN_FRAME:
        for f in on[1:]:  # the frame delivered at onset, repeated
            assert f.images is not None
            np.testing.assert_array_equal(f.images["front"], front)
    else:
        assert front.std() > 60  # uniform bytes: std about 74
    after = frames[-1].images
    assert after is not None
    assert not np.array_equal(after["front"], front)


def test_night_is_darker_than_day_and_frame_rate_holds() -> None:
    s = state(0.0, users([15.0], ["car"]))
    day = _rig(0).capture(s, ())["front"].mean()
    night = _rig(0, Weather.NIGHT).capture(s, ())["front"].mean()
    assert night < 0.5 * day
    rig = CameraRig(road_map(), replace(CameraConfig(), rate_hz=5.0), Weather.CLEAR,
                    np.random.default_rng(0))
    imgs = [rig.capture(state(0.1 * k, users([15.0 + k], ["car"])), ())["front"]
            for k in range(4)]
    np.testing.assert_array_equal(imgs[0], imgs[1])
    assert not np.array_equal(imgs[1], imgs[2])
    np.testing.assert_array_equal(imgs[2], imgs[3])


def test_suite_without_cameras_has_no_images() -> None:
    f = SensorSuite(np.random.default_rng(0)).measure(state(), DriverInput(0, 0, 0))
    assert f.images is None


@pytest.mark.parametrize("name", ["four_way_signalised", "four_way_unsignalised", "t_junction",
                                  "roundabout", "left_turn_lane", "four_way_arterial"])
def test_sumo_geometry_of_library_networks(name: str) -> None:
    from testbed.sim.network import build_library_network
    from testbed.sim.route import load_net
    from testbed.sim.sumo_map import sumo_map_geometry

    built = build_library_network(name, SignalConfig())
    geo = sumo_map_geometry(built.net_file)
    assert geo.road
    assert geo.markings
    assert geo.curbs
    xmin, ymin, xmax, ymax = geo.bounds
    bx = load_net(built.net_file).getBoundary()  # xmin, ymin, xmax, ymax of the net
    margin = 10.0
    assert xmin >= bx[0] - margin
    assert ymin >= bx[1] - margin
    assert xmax <= bx[2] + margin
    assert ymax <= bx[3] + margin
    for h in geo.signal_heads:
        assert xmin <= h.xy_m[0] <= xmax
        assert ymin <= h.xy_m[1] <= ymax
    if name in ("four_way_signalised", "left_turn_lane", "four_way_arterial"):
        assert geo.signal_heads
        assert geo.stop_lines
        assert geo.crosswalks


def test_sumo_world_exposes_its_geometry() -> None:
    from testbed.loop.setup import prepare
    from testbed.scenario import LIBRARY_DIR

    setup = prepare(LIBRARY_DIR.parent / "library" / "t_junction.yaml")
    world = setup.make_world(np.random.default_rng(0))
    try:
        assert world.geometry.road
    finally:
        world.close()
