"""Known-answer tests for the Legendre trajectory basis."""

from __future__ import annotations

import numpy as np
import pytest

from testbed.predict.basis import PolynomialBasis


def _random_poly_trajectory(basis: PolynomialBasis, rng: np.random.Generator,
                            n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    coeffs = rng.normal(scale=5.0, size=(basis.size, 2))
    times = np.sort(rng.uniform(basis.start_s, basis.start_s + basis.horizon_s, size=n))
    return coeffs, times, basis.reconstruct(coeffs, times)


@pytest.mark.parametrize("degree", [0, 1, 2, 3, 5, 6])
def test_round_trip_at_irregular_times(degree: int) -> None:
    rng = np.random.default_rng(degree)
    basis = PolynomialBasis(degree, horizon_s=3.0)
    for n in (degree + 1, degree + 4, 57):
        coeffs, times, xy = _random_poly_trajectory(basis, rng, n)
        fitted = basis.project(times, xy)
        assert np.max(np.abs(fitted - coeffs)) < 1e-6
        assert np.max(np.abs(basis.reconstruct(fitted, times) - xy)) < 1e-6


def test_degree_two_past_window_captures_mean_velocity_and_acceleration() -> None:
    # Constant acceleration over a past window of 2 s ending now: t in [-2, 0].
    past_s = 2.0
    basis = PolynomialBasis(2, horizon_s=past_s, start_s=-past_s)
    p0, v0, acc = np.array([1.0, -2.0]), np.array([12.0, 0.5]), np.array([-1.5, 0.8])
    times = np.linspace(-past_s, 0.0, 21)
    xy = p0 + np.outer(times, v0) + 0.5 * np.outer(times**2, acc)
    coeffs = basis.project(times, xy)
    # With t = start + h (u + 1) / 2: c1 = h / 2 * (mean velocity), c2 = a h^2 / 12.
    mean_velocity = v0 + acc * (-past_s / 2.0)  # velocity at the window's midpoint
    np.testing.assert_allclose(coeffs[1], mean_velocity * past_s / 2.0, atol=1e-9)
    np.testing.assert_allclose(coeffs[2], acc * past_s**2 / 12.0, atol=1e-9)
    np.testing.assert_allclose(basis.derivative(coeffs, [-1.0], order=1)[0], mean_velocity,
                               atol=1e-9)
    np.testing.assert_allclose(basis.derivative(coeffs, times, order=2),
                               np.broadcast_to(acc, (21, 2)), atol=1e-9)
    np.testing.assert_allclose(basis.derivative(coeffs, [0.0], order=1)[0], v0, atol=1e-9)


@pytest.mark.parametrize("degree", range(7))
def test_condition_number_stays_small(degree: int) -> None:
    # Measured at 31 uniform samples: 1.00, 1.68, 2.10, 2.44, 2.76, 3.07, 3.38 for degree 0..6
    # (a monomial basis in t over [0, 3] s reaches 6.7e4 at degree 6).
    basis = PolynomialBasis(degree, horizon_s=3.0)
    cond = np.linalg.cond(basis.matrix(np.linspace(0.0, 3.0, 31)))
    assert cond < 5.0


def test_batched_matches_per_sample() -> None:
    rng = np.random.default_rng(7)
    basis = PolynomialBasis(3, horizon_s=3.0)
    times = np.linspace(0.0, 3.0, 13)
    coeffs = rng.normal(size=(5, basis.size, 2))
    xy = basis.reconstruct_batch(coeffs, times)
    assert xy.shape == (5, 13, 2)
    for b in range(5):
        np.testing.assert_allclose(xy[b], basis.reconstruct(coeffs[b], times), atol=1e-12)
    np.testing.assert_allclose(basis.project_batch(times, xy), coeffs, atol=1e-9)
    per_sample_times = np.sort(rng.uniform(0.0, 3.0, size=(5, 9)), axis=1)
    xy_irregular = np.stack([basis.reconstruct(coeffs[b], per_sample_times[b])
                             for b in range(5)])
    np.testing.assert_allclose(basis.project_batch(per_sample_times, xy_irregular), coeffs,
                               atol=1e-8)


def test_too_few_samples_raises() -> None:
    basis = PolynomialBasis(2, horizon_s=3.0)
    with pytest.raises(ValueError, match="at least degree"):
        basis.project([0.0, 1.0], np.zeros((2, 2)))


def test_repeated_times_raise() -> None:
    basis = PolynomialBasis(2, horizon_s=3.0)
    with pytest.raises(ValueError, match="degenerate"):
        basis.project([1.0, 1.0, 2.0, 2.0], np.zeros((4, 2)))


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_input_raises(bad: float) -> None:
    basis = PolynomialBasis(2, horizon_s=3.0)
    xy = np.zeros((5, 2))
    xy[2, 1] = bad
    with pytest.raises(ValueError, match="xy must be finite"):
        basis.project(np.linspace(0, 3, 5), xy)
    with pytest.raises(ValueError, match="times must be finite"):
        basis.project([0.0, 1.0, bad, 2.0, 3.0], np.zeros((5, 2)))
    with pytest.raises(ValueError, match="xy must be finite"):
        basis.project_batch(np.linspace(0, 3, 5), xy[None])


def test_shape_mismatch_raises() -> None:
    basis = PolynomialBasis(2, horizon_s=3.0)
    with pytest.raises(ValueError, match="xy: expected shape"):
        basis.project(np.linspace(0, 3, 5), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="coeffs: expected shape"):
        basis.reconstruct(np.zeros((2, 2)), [0.0])


@pytest.mark.parametrize(("degree", "horizon"), [(-1, 3.0), (2, 0.0), (2, float("nan"))])
def test_invalid_basis_raises(degree: int, horizon: float) -> None:
    with pytest.raises(ValueError, match="PolynomialBasis"):
        PolynomialBasis(degree, horizon_s=horizon)
