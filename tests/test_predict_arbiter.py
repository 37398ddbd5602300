"""Hand-made cases for the mixture-of-experts arbiter."""

from __future__ import annotations

import numpy as np
import pytest

from testbed.predict.arbiter import (
    UNCERTAIN_THRESHOLD_M,
    ArbiterChoice,
    choose_experts,
    combine_trajectories,
    error_curves,
)

# A: 0.25 + 0.5 t, B: 0.75 + 0.25 t; they cross at t = 2 s, exactly in binary (1.25 m).
A_THEN_B = np.array([[0.25, 0.5, 0.0], [0.75, 0.25, 0.0]])


def test_switches_at_the_crossing_horizon() -> None:
    horizons = np.array([0.5, 1.0, 1.99, 2.01, 2.5, 3.0])
    choice = choose_experts(A_THEN_B, horizons, threshold_m=10.0)
    np.testing.assert_array_equal(choice.expert_index, [0, 0, 0, 1, 1, 1])
    np.testing.assert_allclose(choice.estimate_m,
                               np.minimum(0.25 + 0.5 * horizons, 0.75 + 0.25 * horizons))
    assert not choice.uncertain.any()


def test_quadratic_term_and_clipping_at_zero() -> None:
    err = error_curves([[1.0, -2.0, 0.5]], [0.0, 1.0, 2.0, 4.0])
    # 1 - 2t + t^2 / 2 is -1 at t = 2: clipped to 0.
    np.testing.assert_allclose(err[:, 0], [1.0, 0.0, 0.0, 1.0])


def test_tie_goes_to_lowest_index() -> None:
    same = np.array([[1.0, 0.1, 0.0]] * 3)
    assert (choose_experts(same, [0.0, 1.0, 3.0]).expert_index == 0).all()
    # At the crossing itself, A (index 0) wins.
    assert choose_experts(A_THEN_B, [2.0]).estimate_m[0] == 1.25
    assert choose_experts(A_THEN_B, [2.0]).expert_index[0] == 0
    assert choose_experts(A_THEN_B[::-1], [2.0]).expert_index[0] == 0


def test_uncertain_exactly_at_and_above_threshold() -> None:
    coeffs = np.array([[UNCERTAIN_THRESHOLD_M, 0.0, 0.0], [5.0, 0.0, 0.0]])
    assert choose_experts(coeffs, [1.0]).uncertain[0]
    below = np.array([[np.nextafter(UNCERTAIN_THRESHOLD_M, 0.0), 0.0, 0.0]])
    assert not choose_experts(below, [1.0]).uncertain[0]
    growing = np.array([[0.0, 1.0, 0.0]])  # error = t
    choice = choose_experts(growing, [1.0, 2.0, 3.0], threshold_m=2.0)
    np.testing.assert_array_equal(choice.uncertain, [False, True, True])


def test_nan_estimates_are_never_chosen() -> None:
    coeffs = np.array([[np.nan, 0.0, 0.0], [9.0, 0.0, 0.0], [0.5, np.nan, 0.0]])
    choice = choose_experts(coeffs, [0.0, 1.0])
    np.testing.assert_array_equal(choice.expert_index, [1, 1])
    np.testing.assert_allclose(choice.estimate_m, [9.0, 9.0])
    assert choice.uncertain.all()


def test_all_nan_is_uncertain() -> None:
    choice = choose_experts(np.full((2, 3), np.nan), [0.5, 3.0])
    assert choice.uncertain.all()
    assert np.isposinf(choice.estimate_m).all()
    np.testing.assert_array_equal(choice.expert_index, [0, 0])


def test_batched_matches_per_sample() -> None:
    rng = np.random.default_rng(3)
    coeffs = rng.uniform(0.0, 2.0, size=(6, 3, 3))
    horizons = np.linspace(0.1, 3.0, 30)
    batched = choose_experts(coeffs, horizons)
    assert batched.expert_index.shape == (6, 30)
    for b in range(6):
        single = choose_experts(coeffs[b], horizons)
        np.testing.assert_array_equal(batched.expert_index[b], single.expert_index)
        np.testing.assert_array_equal(batched.estimate_m[b], single.estimate_m)
        np.testing.assert_array_equal(batched.uncertain[b], single.uncertain)


def test_combine_picks_the_chosen_expert_per_horizon() -> None:
    horizons = np.array([0.5, 1.0, 2.5, 3.0])
    choice = choose_experts(A_THEN_B, horizons)
    xy = np.stack([np.stack([horizons, np.zeros(4)], axis=-1),  # expert A
                   np.stack([horizons, np.ones(4)], axis=-1)])  # expert B: 1 m left
    combined = combine_trajectories(xy, choice)
    np.testing.assert_allclose(combined, [[0.5, 0.0], [1.0, 0.0], [2.5, 1.0], [3.0, 1.0]])
    batch = choose_experts(np.stack([A_THEN_B, A_THEN_B[::-1]]), horizons)
    combined_b = combine_trajectories(np.stack([xy, xy[::-1]]), batch)
    np.testing.assert_allclose(combined_b[0], combined)
    np.testing.assert_allclose(combined_b[1], combined)


def test_combine_rejects_mismatched_shapes() -> None:
    choice = choose_experts(A_THEN_B, [1.0, 3.0])
    with pytest.raises(ValueError, match="does not match"):
        combine_trajectories(np.zeros((2, 3, 2)), choice)
    with pytest.raises(ValueError, match="only 1 trajectories"):
        combine_trajectories(np.zeros((1, 2, 2)), choice)


def test_invalid_inputs_raise() -> None:
    with pytest.raises(ValueError, match="coeffs"):
        choose_experts(np.zeros((2, 2)), [1.0])
    with pytest.raises(ValueError, match="horizons_s"):
        choose_experts(A_THEN_B, [np.nan])
    with pytest.raises(ValueError, match="threshold_m"):
        choose_experts(A_THEN_B, [1.0], threshold_m=0.0)


def test_choice_is_read_only() -> None:
    choice = choose_experts(A_THEN_B, [1.0])
    assert isinstance(choice, ArbiterChoice)
    with pytest.raises(ValueError, match="read-only"):
        choice.expert_index[0] = 1
