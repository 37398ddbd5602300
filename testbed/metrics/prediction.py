"""The predictor's errors in the loop: each tick's prediction against the path the ego
then really took.

Each prediction whose whole horizon lies inside the episode is compared with the realised
positions at its horizons (linear interpolation of the ego's tick poses):

- ADE: mean L2 error over the prediction's horizons; FDE: L2 error at its last horizon;
- per expert (``variational``, ``odometry``, ...) and for the ``mixture`` (the arbiter's
  choice per horizon, ``Prediction.best_xy``).

In assisted mode the realised path includes the co-pilot's corrections, which the
predictor (a model of the driver) does not foresee: errors there are the predictor's
errors about what the car did, not only about what the driver intended.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from testbed.datatypes import FloatArray


def prediction_errors(times: Sequence[float], poses: Sequence[tuple[float, float, float]],
                      predictions: Sequence[tuple[int, FloatArray, FloatArray,
                                                  tuple[str, ...]]]
                      ) -> dict[str, dict[str, float | int | None]]:
    """``{expert: {"ade_m", "fde_m", "n"}}`` over the scored predictions (rounded to µm so
    that summaries are stable JSON); empty without predictions.

    Args:
        times: every tick's time [T].
        poses: every tick's ego pose (x, y, heading; map frame) [T].
        predictions: (tick index, horizons [H], paths [E, H, 2] in the ego frame of that
            tick, names [E]) per prediction (``testbed.control.track.PredictionTrack``).
    """
    if not predictions:
        return {}
    t = np.asarray(times)
    pose = np.asarray(poses)
    sums: dict[str, list[float]] = {}
    for tick, horizons, paths, names in predictions:
        at = t[tick] + horizons
        if at[-1] > t[-1] + 1e-9:
            continue  # the episode ended before this prediction's horizon
        x0, y0, h0 = pose[tick]
        c, s = math.cos(h0), math.sin(h0)
        gx = np.interp(at, t, pose[:, 0]) - x0
        gy = np.interp(at, t, pose[:, 1]) - y0
        true = np.stack([c * gx + s * gy, -s * gx + c * gy], axis=-1)  # ego frame
        err = np.hypot(*(paths - true[None]).transpose(2, 0, 1))  # [E, H]
        for name, e in zip(names, err, strict=True):
            acc = sums.setdefault(name, [0.0, 0.0, 0.0])
            acc[0] += float(e.mean())
            acc[1] += float(e[-1])
            acc[2] += 1
    return {name: {"ade_m": round(a / n, 6), "fde_m": round(f / n, 6), "n": int(n)}
            for name, (a, f, n) in sorted(sums.items())}
