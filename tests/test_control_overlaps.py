"""The risk monitor's pruned overlap test equals the full separating-axis test."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from testbed.control.risk import overlaps
from testbed.sim.geometry import boxes_overlap


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 5), st.integers(1, 7), st.integers(0, 5),
       st.booleans())
def test_pruned_overlaps_equal_the_full_test(seed: int, k: int, h: int, m: int,
                                             touching: bool) -> None:
    rng = np.random.default_rng(seed)
    xy, heading = rng.uniform(-15, 15, (k, h, 2)), rng.uniform(-4, 4, (k, h))
    length, width = rng.uniform(1, 6), rng.uniform(0.5, 3)
    uxy, uh = rng.uniform(-15, 15, (m, h, 2)), rng.uniform(-4, 4, (m, h))
    ul, uw = rng.uniform(1, 6, m), rng.uniform(0.5, 3, m)
    if touching and m:  # a user right on the first trajectory: overlaps at every horizon
        uxy[0] = xy[0] + rng.uniform(-0.01, 0.01, (h, 2))
    got = overlaps(xy, heading, length, width, uxy, uh, ul, uw)
    want = (boxes_overlap(xy[..., 0, None], xy[..., 1, None], heading[..., None],  # type: ignore[arg-type]
                          length, width, np.swapaxes(uxy, 0, 1), np.swapaxes(uh, 0, 1), ul, uw)
            if m else np.zeros((k, h, 0), dtype=bool))
    assert got.shape == (k, h, m)
    np.testing.assert_array_equal(got, want)
    if touching and m:
        assert got[0, :, 0].all()
