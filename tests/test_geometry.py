"""Oriented-box overlap, box corners and time-to-collision: known answers and properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon

from testbed.sim.geometry import box_corners, boxes_overlap, time_to_collision

TTC_STEP_S = 0.1  # resolution of the brute-force reference below

L, W = 4.6, 1.85  # a passenger car
Q = math.pi / 4


def overlap(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    """Box a = (cx, cy, heading, length, width) against a single box b."""
    bx, by, bh, bl, bw = b
    out = boxes_overlap(*a, np.array([[bx, by]]), np.array([bh]), np.array([bl]),
                        np.array([bw]))
    assert out.shape == (1,)
    return bool(out[0])


def ttc(ego: tuple[float, ...], others: list[tuple[float, ...]], **kw: float) -> float:
    """ego = (cx, cy, heading, speed, length, width); others: the same per user."""
    o = np.array(others, dtype=np.float64).reshape(-1, 6)
    return time_to_collision(*ego, o[:, :2], o[:, 2], o[:, 3], o[:, 4], o[:, 5], **kw)


# -- boxes_overlap: hand-made boxes --------------------------------------------------------

@pytest.mark.parametrize(("b", "expected"), [
    ((3.0, 0.0, 0.0, 4.0, 2.0), True),          # overlapping by 1 m nose to tail
    ((4.0, 0.0, 0.0, 4.0, 2.0), True),          # exactly touching end to end (closed boxes)
    ((4.0 + 1e-6, 0.0, 0.0, 4.0, 2.0), False),  # 1 micron apart
    ((0.0, 2.0, 0.0, 4.0, 2.0), True),          # touching side by side
    ((0.0, 2.01, 0.0, 4.0, 2.0), False),        # 1 cm apart side by side
    ((6.0, 0.0, 0.0, 4.0, 2.0), False),         # 2 m gap
    ((0.0, 0.0, 1.0, 1.0, 0.5), True),          # small box inside
    ((0.0, 0.0, 0.0, 100.0, 0.1), True),        # crossing through without corners inside
    ((0.0, 0.0, math.pi / 2, 100.0, 0.1), True),
])
def test_axis_aligned_known_answers(b: tuple[float, ...], expected: bool) -> None:
    a = (0.0, 0.0, 0.0, 4.0, 2.0)
    assert overlap(a, b) is expected


def _aabbs_overlap(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    ca, cb = box_corners(*a), box_corners(*b)
    return bool(np.all(ca.min(axis=0) <= cb.max(axis=0))
                and np.all(cb.min(axis=0) <= ca.max(axis=0)))


def test_diamond_near_square_corner_separated_although_aabbs_overlap() -> None:
    # A: 2x2 square at the origin. B: 2x2 square turned 45 deg (a diamond, tips sqrt(2)
    # from its centre along x and y) at (1.9, 1.9): its bounding box [0.486, 3.314]^2
    # overlaps A's [-1, 1]^2, but B's nearest point, the middle of its lower-left side,
    # is at 1.9 - 1/sqrt(2) = (1.193, 1.193), beyond A's corner (1, 1).
    a = (0.0, 0.0, 0.0, 2.0, 2.0)
    assert _aabbs_overlap(a, (1.9, 1.9, Q, 2.0, 2.0))
    assert not overlap(a, (1.9, 1.9, Q, 2.0, 2.0))
    assert not overlap(a, (2.3, 2.3, Q, 2.0, 2.0))
    # moved in so that the side's middle is at (0.893, 0.893): inside A
    assert overlap(a, (1.6, 1.6, Q, 2.0, 2.0))


def test_two_diamonds_side_by_side_separated_although_aabbs_overlap() -> None:
    # both turned 45 deg, offset along their common diagonal: 2.1*sqrt(2) = 2.97 m apart
    # along the boxes' own axis, half-lengths sum to 2 m. Bounding boxes overlap in x and y.
    a = (0.0, 0.0, Q, 2.0, 2.0)
    b = (2.1, 2.1, Q, 2.0, 2.0)
    assert _aabbs_overlap(a, b)
    assert not overlap(a, b)
    assert overlap(a, (1.3, 1.3, Q, 2.0, 2.0))  # 1.84 m apart: overlapping


def test_diamond_tip_into_square_side() -> None:
    a = (0.0, 0.0, 0.0, 2.0, 2.0)
    # diamond tip at x = 1.9 - sqrt(2) = 0.486 < 1: overlapping
    assert overlap(a, (1.9, 0.0, Q, 2.0, 2.0))
    # tip at x = 2.5 - sqrt(2) = 1.086 > 1: separated
    assert not overlap(a, (2.5, 0.0, Q, 2.0, 2.0))


def test_rotated_cars_crossing_at_right_angles() -> None:
    ego = (0.0, 0.0, 0.0, L, W)
    # a car across the ego's nose: its side 0.3 m ahead of the ego's front bumper
    assert not overlap(ego, (L / 2 + W / 2 + 0.3, 0.0, math.pi / 2, L, W))
    assert overlap(ego, (L / 2 + W / 2 - 0.3, 0.0, math.pi / 2, L, W))


def test_vectorised_over_users_and_broadcasts() -> None:
    xy = np.array([[3.0, 0.0], [10.0, 0.0], [0.0, 1.5]])
    hd = np.array([0.0, 0.0, math.pi / 2])
    ln = np.full(3, 4.0)
    wd = np.full(3, 2.0)
    assert boxes_overlap(0.0, 0.0, 0.0, 4.0, 2.0, xy, hd, ln, wd).tolist() == [
        True, False, True]
    # [T, N, 2] centres as time_to_collision uses them
    xyt = np.stack([xy, xy + np.array([20.0, 0.0])])
    got = boxes_overlap(0.0, 0.0, 0.0, 4.0, 2.0, xyt, hd, ln, wd)
    assert got.shape == (2, 3)
    assert got.tolist() == [[True, False, True], [False, False, False]]


# -- boxes_overlap: properties ---------------------------------------------------------------

coord = st.floats(-20.0, 20.0)
angle = st.floats(-math.pi, math.pi)
size = st.floats(0.1, 12.0)
box = st.tuples(coord, coord, angle, size, size)


@settings(deadline=None, max_examples=500)
@given(a=box, b=box)
def test_overlap_is_symmetric(a: tuple[float, ...], b: tuple[float, ...]) -> None:
    assert overlap(a, b) == overlap(b, a)


@settings(deadline=None, max_examples=500)
@given(a=box, b=box)
def test_overlap_matches_polygon_intersection(a: tuple[float, ...],
                                              b: tuple[float, ...]) -> None:
    pa, pb = Polygon(box_corners(*a)), Polygon(box_corners(*b))
    gap = pa.distance(pb)
    area = pa.intersection(pb).area
    assume(gap > 1e-6 or area > 1e-6)  # skip the numerically ambiguous touching cases
    assert overlap(a, b) == (area > 1e-6)


@settings(deadline=None)
@given(a=box, dx=st.floats(-5.0, 5.0), dy=st.floats(-5.0, 5.0), turn=angle)
def test_overlap_invariant_under_rigid_motion(a: tuple[float, ...], dx: float, dy: float,
                                              turn: float) -> None:
    b = (a[0] + 1.7, a[1] - 0.4, 0.3, 3.0, 1.0)
    base = overlap(a, b)
    pa, pb = Polygon(box_corners(*a)), Polygon(box_corners(*b))
    assume(pa.distance(pb) > 1e-6 or pa.intersection(pb).area > 1e-6)
    c, s = math.cos(turn), math.sin(turn)

    def move(p: tuple[float, ...]) -> tuple[float, ...]:
        x, y = p[0] * c - p[1] * s + dx, p[0] * s + p[1] * c + dy
        return (x, y, p[2] + turn, p[3], p[4])

    assert overlap(move(a), move(b)) == base


# -- box_corners -----------------------------------------------------------------------------

def test_box_corners_axis_aligned() -> None:
    got = box_corners(0.0, 0.0, 0.0, 4.0, 2.0)
    assert got.shape == (4, 2)
    np.testing.assert_allclose(got, [[2, 1], [-2, 1], [-2, -1], [2, -1]], atol=1e-12)


def test_box_corners_rotated_and_shifted() -> None:
    # heading north, centre (1, 2): front-left (2, 1) in the box frame -> (-1, 2) + centre
    got = box_corners(1.0, 2.0, math.pi / 2, 4.0, 2.0)
    np.testing.assert_allclose(got, [[0, 4], [0, 0], [2, 0], [2, 4]], atol=1e-12)
    got = box_corners(0.0, 0.0, Q, 2.0, 2.0)
    r = math.sqrt(2.0)
    np.testing.assert_allclose(got, [[0, r], [-r, 0], [0, -r], [r, 0]], atol=1e-12)


@settings(deadline=None)
@given(b=box)
def test_box_corners_counter_clockwise_with_box_area(b: tuple[float, ...]) -> None:
    c = box_corners(*b)
    x, y = c[:, 0], c[:, 1]
    signed_area = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    assert signed_area == pytest.approx(b[3] * b[4], rel=1e-9)  # CCW: positive
    np.testing.assert_allclose(c.mean(axis=0), b[:2], atol=1e-9)
    # first corner is front-left: ahead of and left of the centre
    fwd = np.array([math.cos(b[2]), math.sin(b[2])])
    left = np.array([-fwd[1], fwd[0]])
    assert (c[0] - b[:2]) @ fwd == pytest.approx(b[3] / 2, abs=1e-9)
    assert (c[0] - b[:2]) @ left == pytest.approx(b[4] / 2, abs=1e-9)


# -- time_to_collision ------------------------------------------------------------------------

def test_head_on_known_time() -> None:
    # fronts 50 - 4.6 = 45.4 m apart, closing at 20 m/s: contact at 2.27 s
    t = ttc((0.0, 0.0, 0.0, 10.0, L, W), [(50.0, 0.0, math.pi, 10.0, L, W)])
    exact = (50.0 - L) / 20.0
    assert t == pytest.approx(exact, abs=1e-9)  # continuous, not sampled


def test_rear_end_on_stopped_car_known_time() -> None:
    # 30 m centre to centre, both 4.6 m long: 25.4 m gap at 10 m/s -> 2.54 s
    t = ttc((0.0, 0.0, 0.0, 10.0, L, W), [(30.0, 0.0, 0.0, 0.0, L, W)])
    assert t == pytest.approx(2.54, abs=1e-9)


def test_crossing_path_known_time() -> None:
    # a car coming from the right (heading north) at 10 m/s towards the ego's path
    # while the ego stands still: its front reaches the ego's right side (y = -W/2)
    # when its centre is at y = -W/2 - L/2, i.e. after (30 - W/2 - L/2) / 10 s
    t = ttc((0.0, 0.0, 0.0, 0.0, L, W), [(0.0, -30.0, math.pi / 2, 10.0, L, W)])
    exact = (30.0 - W / 2 - L / 2) / 10.0
    assert t == pytest.approx(exact, abs=1e-9)


def test_parallel_lanes_passing_is_inf() -> None:
    # opposite directions, lane centres 3.5 m apart: 1.65 m clear side to side
    t = ttc((0.0, 0.0, 0.0, 10.0, L, W), [(30.0, 3.5, math.pi, 10.0, L, W)])
    assert t == math.inf
    # same direction, overtaking in the next lane
    t = ttc((0.0, 0.0, 0.0, 15.0, L, W), [(10.0, -3.5, 0.0, 5.0, L, W)])
    assert t == math.inf


def test_already_overlapping_is_zero() -> None:
    t = ttc((0.0, 0.0, 0.0, 10.0, L, W), [(3.0, 0.5, 0.2, 0.0, L, W)])
    assert t == 0.0
    # receding but still overlapping: zero as well
    t = ttc((0.0, 0.0, 0.0, 0.0, L, W), [(3.0, 0.0, 0.0, 20.0, L, W)])
    assert t == 0.0


@pytest.mark.parametrize("other", [
    (20.0, 0.0, 0.0, 15.0, L, W),          # ahead in the same lane, faster
    (-20.0, 0.0, 0.0, 5.0, L, W),          # behind in the same lane, slower
    (-10.0, 0.0, math.pi, 10.0, L, W),     # oncoming car that has already passed
    (5.0, -20.0, -math.pi / 2, 8.0, L, W),  # crossing car driving away to the south
])
def test_receding_is_inf(other: tuple[float, ...]) -> None:
    assert ttc((0.0, 0.0, 0.0, 10.0, L, W), [other]) == math.inf


def test_beyond_horizon_is_inf_and_empty_is_inf() -> None:
    # contact at 7.5 s, horizon 6 s
    assert ttc((0.0, 0.0, 0.0, 10.0, L, W), [(75.0 + L, 0.0, 0.0, 0.0, L, W)]) == math.inf
    assert ttc((0.0, 0.0, 0.0, 10.0, L, W), []) == math.inf


def test_earliest_of_several_users() -> None:
    others = [(60.0, 0.0, math.pi, 10.0, L, W),   # head-on: (60 - 4.6) / 20 = 2.77 s
              (30.0, 3.5, math.pi, 10.0, L, W),   # passing in the next lane: never
              (20.0, 0.0, 0.0, 0.0, L, W)]        # stopped ahead: 15.4 / 10 = 1.54 s
    t = ttc((0.0, 0.0, 0.0, 10.0, L, W), others)
    assert t == pytest.approx(1.54, abs=1e-9)


def _brute_force_ttc(ego: tuple[float, ...], other: tuple[float, ...],
                     horizon: float = 6.0, step: float = TTC_STEP_S) -> float:
    ex, ey, eh, ev, el, ew = ego
    ox, oy, oh, ov, ol, ow = other
    for k in range(int(round(horizon / step)) + 1):
        t = k * step
        a = (ex + ev * math.cos(eh) * t, ey + ev * math.sin(eh) * t, eh, el, ew)
        b = (ox + ov * math.cos(oh) * t, oy + ov * math.sin(oh) * t, oh, ol, ow)
        if overlap(a, b):
            return t
    return math.inf


def _gap_at(ego: tuple[float, ...], other: tuple[float, ...], t: float) -> float:
    ex, ey, eh, ev, el, ew = ego
    ox, oy, oh, ov, ol, ow = other
    pa = Polygon(box_corners(ex + ev * math.cos(eh) * t, ey + ev * math.sin(eh) * t, eh,
                             el, ew))
    pb = Polygon(box_corners(ox + ov * math.cos(oh) * t, oy + ov * math.sin(oh) * t, oh,
                             ol, ow))
    return float(pa.distance(pb)) if not pa.intersects(pb) else -float(
        pa.intersection(pb).area)


def _check_against_sampling(ego: tuple[float, ...], other: tuple[float, ...]) -> None:
    """The exact TTC is a contact time, no sampled time before it shows overlap, and the
    first sampled overlap comes no earlier than it."""
    got = ttc(ego, [other])
    want = _brute_force_ttc(ego, other)
    if math.isfinite(got):
        assert _gap_at(ego, other, got) <= 1e-6  # touching or overlapping at got
        k_first = math.ceil(got / TTC_STEP_S - 1e-9)
        earlier = _brute_force_ttc(ego, other, horizon=(k_first - 1) * TTC_STEP_S) \
            if k_first >= 1 else math.inf
        assert earlier == math.inf
    if math.isfinite(want):
        assert got <= want + 1e-9
    else:
        # no sample saw it: a contact shorter than a sample step, or near the horizon
        assert got == math.inf or got > 6.0 - TTC_STEP_S or _gap_at(
            ego, other, math.ceil(got / TTC_STEP_S) * TTC_STEP_S) > -1e-3


@settings(deadline=None, max_examples=300)
@given(ox=st.floats(-60.0, 60.0), oy=st.floats(-60.0, 60.0), oh=angle,
       ov=st.floats(0.0, 20.0), ev=st.floats(0.0, 20.0), eh=angle,
       ol=st.floats(0.5, 12.0), ow=st.floats(0.5, 3.0))
def test_ttc_agrees_with_brute_force_sampling(ox: float, oy: float, oh: float, ov: float,
                                             ev: float, eh: float, ol: float, ow: float
                                             ) -> None:
    _check_against_sampling((0.0, 0.0, eh, ev, L, W), (ox, oy, oh, ov, ol, ow))


@settings(deadline=None, max_examples=300)
@given(bearing=angle, r=st.floats(3.0, 60.0), aim=st.floats(-0.2, 0.2),
       ov=st.floats(0.0, 20.0), ev=st.floats(0.0, 15.0), eh=angle,
       ol=st.floats(0.5, 12.0), ow=st.floats(0.5, 3.0))
def test_ttc_agrees_with_brute_force_on_converging_users(bearing: float, r: float,
                                                         aim: float, ov: float, ev: float,
                                                         eh: float, ol: float, ow: float
                                                         ) -> None:
    # users heading (roughly) at the ego, so that most examples do collide
    _check_against_sampling((0.0, 0.0, eh, ev, L, W),
                            (r * math.cos(bearing), r * math.sin(bearing),
                             bearing + math.pi + aim, ov, ol, ow))
