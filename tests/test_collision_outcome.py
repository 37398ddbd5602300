"""Known answers for the closed loop's collision check on hand-built world states."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from testbed.datatypes import EgoState, RoadUsers, WorldState
from testbed.sim.geometry import collision_with as _collision
from testbed.sim.geometry import world_ttc as _ttc

EGO = EgoState(10.0, 5.0, 0.0, 8.0)  # 4.6 x 1.85 m, heading east
L, W = EGO.length_m, EGO.width_m


def users(*boxes: tuple[str, float, float, float, float, float, float]) -> RoadUsers:
    """(id, x, y, heading, speed, length, width) per user."""
    n = len(boxes)
    return RoadUsers(
        ids=tuple(b[0] for b in boxes),
        xy_m=np.array([[b[1], b[2]] for b in boxes]).reshape(n, 2),
        heading_rad=np.array([b[3] for b in boxes]),
        speed_mps=np.array([b[4] for b in boxes]),
        accel_mps2=np.zeros(n),
        length_m=np.array([b[5] for b in boxes]),
        width_m=np.array([b[6] for b in boxes]),
        signals=np.zeros(n, dtype=np.int64),
        lane_ids=("",) * n,
        lane_pos_m=np.zeros(n),
        kinds=("passenger",) * n,
    )


def world(others: RoadUsers, ego: EgoState = EGO) -> WorldState:
    return WorldState(12.3, ego, others)


def test_overlapping_user_is_reported() -> None:
    # rear-ended: the other car's tail 0.5 m into the ego's front
    w = world(users(("veh7", EGO.x_m + L - 0.5, EGO.y_m, 0.0, 0.0, L, W)))
    assert _collision(w) == "veh7"


def test_user_two_metres_clear_is_not_a_collision() -> None:
    ahead = ("ahead", EGO.x_m + L + 2.0, EGO.y_m, 0.0, 0.0, L, W)         # 2 m gap ahead
    beside = ("beside", EGO.x_m, EGO.y_m + W + 2.0, 0.0, 0.0, L, W)       # 2 m to the left
    across = ("across", EGO.x_m + L / 2 + 2.0 + W / 2, EGO.y_m, math.pi / 2, 5.0, L, W)
    for u in (ahead, beside, across):
        assert _collision(world(users(u))) is None, u[0]
    assert _collision(world(users(ahead, beside, across))) is None


def test_the_overlapping_one_among_several() -> None:
    w = world(users(
        ("far", EGO.x_m + 50.0, EGO.y_m, math.pi, 10.0, L, W),
        ("clear", EGO.x_m, EGO.y_m - W - 2.0, 0.0, 0.0, 9.5, 2.5),
        ("t-bone", EGO.x_m + 1.0, EGO.y_m - W / 2 - 2.2 + 0.4, math.pi / 2, 6.0, 4.4, 1.8),
        ("behind", EGO.x_m - L - 3.0, EGO.y_m, 0.0, 8.0, L, W),
    ))
    # t-bone: heading north, centre 2.2 m below the ego's right side, 4.4 m long, so its
    # nose is 0.4 m into the ego
    assert _collision(w) == "t-bone"


def test_no_users() -> None:
    assert _collision(world(RoadUsers.empty())) is None


def test_rotated_ego_diagonal_contact() -> None:
    ego = EgoState(0.0, 0.0, math.pi / 4, 5.0)
    # a motorcycle straight ahead along the ego's diagonal heading
    d_touch = L / 2 + 2.2 / 2
    inside = (d_touch - 0.3) / math.sqrt(2)
    clear = (d_touch + 2.0) / math.sqrt(2)
    assert _collision(world(users(("m", inside, inside, math.pi / 4, 0.0, 2.2, 0.9)),
                            ego)) == "m"
    assert _collision(world(users(("m", clear, clear, math.pi / 4, 0.0, 2.2, 0.9)),
                            ego)) is None


@settings(deadline=None)
@given(gap=st.floats(0.01, 30.0), side=st.sampled_from(["ahead", "behind", "left", "right"]))
def test_any_positive_gap_is_clear(gap: float, side: str) -> None:
    dx = {"ahead": L + gap, "behind": -(L + gap), "left": 0.0, "right": 0.0}[side]
    dy = {"ahead": 0.0, "behind": 0.0, "left": W + gap, "right": -(W + gap)}[side]
    assert _collision(world(users(("u", EGO.x_m + dx, EGO.y_m + dy, 0.0, 0.0, L, W)))) is None
    # and moved in to overlap by the same amount (capped to stay an overlap)
    over = min(gap, 1.0)
    dx2 = math.copysign(L - over, dx) if dx else 0.0
    dy2 = math.copysign(W - over, dy) if dy else 0.0
    hit = users(("u", EGO.x_m + dx2, EGO.y_m + dy2, 0.0, 0.0, L, W))
    assert _collision(world(hit)) == "u"


def test_ttc_of_hand_built_world() -> None:
    # a stopped car 25.4 m ahead bumper to bumper, ego at 8 m/s: 3.175 s
    w = world(users(("stopped", EGO.x_m + L + 25.4, EGO.y_m, 0.0, 0.0, L, W)))
    t = _ttc(w)
    assert t == pytest.approx(3.175, abs=1e-9)
    # no look-around range: a head-on car 61 m away closing at 28 m/s counts too
    far = _ttc(world(users(("far", EGO.x_m + 61.0, EGO.y_m, math.pi, 20.0, L, W))))
    assert far == pytest.approx((61.0 - L) / 28.0, abs=1e-9)
    assert _ttc(world(RoadUsers.empty())) == math.inf


@pytest.mark.parametrize("overlap_m", [0.05, 0.5, 2.0])
def test_head_on_overlap_depths(overlap_m: float) -> None:
    w = world(users(("oncoming", EGO.x_m + L - overlap_m, EGO.y_m, math.pi, 10.0, L, W)))
    assert _collision(w) == "oncoming"
    assert _ttc(w) == 0.0
