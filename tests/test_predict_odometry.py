"""Known-answer and property tests for the CTRV odometry expert."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from testbed.predict.basis import PolynomialBasis
from testbed.predict.odometry import OdometryExpert, ctrv_headings, ctrv_positions


def test_straight_line_two_seconds_at_20_mps_is_40_m() -> None:
    xy = ctrv_positions(20.0, 0.0, [2.0])
    np.testing.assert_allclose(xy[0, 0], [40.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("yaw_rate", [0.3, -0.5, 1.2])
def test_full_circle_returns_to_origin_with_radius_v_over_w(yaw_rate: float) -> None:
    speed = 8.0
    period = 2.0 * math.pi / abs(yaw_rate)
    times = np.linspace(0.0, period, 101)
    xy = ctrv_positions(speed, yaw_rate, times)[0]
    np.testing.assert_allclose(xy[-1], [0.0, 0.0], atol=1e-9)
    radius = speed / abs(yaw_rate)
    centre = np.array([0.0, speed / yaw_rate])  # to the left for a left turn
    np.testing.assert_allclose(np.linalg.norm(xy - centre, axis=1), radius, rtol=1e-12)
    # Half way round, the car is one diameter to the side it turns to.
    np.testing.assert_allclose(ctrv_positions(speed, yaw_rate, [period / 2])[0, 0],
                               [0.0, 2 * speed / yaw_rate], atol=1e-9)


def test_matches_textbook_formula_away_from_zero() -> None:
    v, w = np.array([5.0, 12.0]), np.array([0.4, -0.9])
    t = np.linspace(0.0, 3.0, 7)
    xy = ctrv_positions(v, w, t)
    ref_x = (v / w)[:, None] * np.sin(np.outer(w, t))
    ref_y = (v / w)[:, None] * (1.0 - np.cos(np.outer(w, t)))
    np.testing.assert_allclose(xy[..., 0], ref_x, atol=1e-12)
    np.testing.assert_allclose(xy[..., 1], ref_y, atol=1e-12)
    np.testing.assert_allclose(ctrv_headings(w, t), np.outer(w, t))


@settings(max_examples=200, deadline=None)
@given(speed=st.floats(0.0, 40.0), yaw_rate=st.floats(-1e-6, 1e-6),
       t=st.floats(0.0, 3.0))
def test_continuous_through_zero_yaw_rate(speed: float, yaw_rate: float, t: float) -> None:
    xy = ctrv_positions(speed, yaw_rate, [t])[0, 0]
    straight = ctrv_positions(speed, 0.0, [t])[0, 0]
    assert np.all(np.isfinite(xy))
    # |dy/dw| = v t^2 / 2 at w = 0, so the gap is bounded by that slope times |w|.
    assert np.max(np.abs(xy - straight)) <= 0.5 * speed * t**2 * abs(yaw_rate) + 1e-12


def test_tiny_yaw_rate_has_no_blow_up() -> None:
    xy = ctrv_positions(20.0, np.array([1e-300, -1e-300, 5e-324]), [2.0])
    np.testing.assert_allclose(xy[:, 0], [[40.0, 0.0]] * 3, atol=1e-12)


def test_vectorised_over_batch() -> None:
    xy = ctrv_positions([10.0, 20.0, 5.0], [0.0, 0.2, -0.4], np.linspace(0, 3, 4))
    assert xy.shape == (3, 4, 2)
    for b, (v, w) in enumerate([(10.0, 0.0), (20.0, 0.2), (5.0, -0.4)]):
        np.testing.assert_allclose(xy[b], ctrv_positions(v, w, np.linspace(0, 3, 4))[0])
    assert ctrv_positions([10.0, 20.0], 0.1, [1.0]).shape == (2, 1, 2)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_inputs_raise(bad: float) -> None:
    with pytest.raises(ValueError, match="speed_mps must be finite"):
        ctrv_positions([1.0, bad], 0.0, [1.0])
    with pytest.raises(ValueError, match="yaw_rate_radps must be finite"):
        ctrv_positions(1.0, bad, [1.0])
    with pytest.raises(ValueError, match="times_s must be finite"):
        ctrv_positions(1.0, 0.0, [bad])


def test_mismatched_batches_raise() -> None:
    with pytest.raises(ValueError, match="do not broadcast"):
        ctrv_positions([1.0, 2.0], [0.1, 0.2, 0.3], [1.0])


def test_expert_predicts_coefficients_of_the_ctrv_path() -> None:
    basis = PolynomialBasis(5, horizon_s=3.0)
    expert = OdometryExpert(basis)
    coeffs = expert.predict([15.0, 10.0], [0.0, 0.3])
    assert coeffs.shape == (2, 6, 2)
    times = np.linspace(0.0, 3.0, 13)
    truth = ctrv_positions([15.0, 10.0], [0.0, 0.3], times)
    # A quintic fits a 0.9 rad arc of 30 m to well under a centimetre.
    assert np.max(np.abs(basis.reconstruct_batch(coeffs, times) - truth)) < 1e-2
    with pytest.raises(ValueError, match="samples"):
        OdometryExpert(basis, samples=3)
