"""The predictor's errors in the loop: each tick's prediction against the path the ego
then really took.

Every tick the co-pilot hands its prediction (ego frame at that tick) and the ego's pose
to :class:`PredictionScorer`; at the end of the episode each prediction whose whole
horizon lies inside the episode is compared with the realised positions at its horizons
(linear interpolation of the ego's tick poses):

- ADE: mean L2 error over the prediction's horizons; FDE: L2 error at its last horizon;
- per expert (``variational``, ``odometry``, ...) and for the ``mixture`` (the arbiter's
  choice per horizon, ``Prediction.best_xy``).

In assisted mode the realised path includes the co-pilot's corrections, which the
predictor (a model of the driver) does not foresee: errors there are the predictor's
errors about what the car did, not only about what the driver intended.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from testbed.datatypes import FloatArray, Prediction


@dataclass
class PredictionScorer:
    """Collects (pose, prediction) per tick; :meth:`errors` scores them at the end."""

    times: list[float] = field(default_factory=list)
    poses: list[tuple[float, float, float]] = field(default_factory=list)
    predictions: list[tuple[int, FloatArray, FloatArray, tuple[str, ...]]] = field(
        default_factory=list)

    def reset(self) -> None:
        self.times.clear()
        self.poses.clear()
        self.predictions.clear()

    def add(self, time_s: float, x_m: float, y_m: float, heading_rad: float,
            prediction: Prediction | None) -> None:
        """This tick's ego pose (map frame) and prediction (ego frame), if any."""
        self.times.append(time_s)
        self.poses.append((x_m, y_m, heading_rad))
        if prediction is None:
            return
        # [E + 1, H, 2]: each expert's mean, then the mixture (arbiter's choice)
        paths = np.concatenate([prediction.mean_xy, prediction.best_xy[None]], axis=0)
        if not np.all(np.isfinite(paths)):
            return
        self.predictions.append((len(self.times) - 1, prediction.horizons_s.copy(), paths,
                                 (*prediction.experts, "mixture")))

    def errors(self) -> dict[str, dict[str, float | int | None]]:
        """``{expert: {"ade_m", "fde_m", "n"}}`` over the scored predictions (rounded to
        µm so that summaries are stable JSON); empty without predictions."""
        if not self.predictions:
            return {}
        t = np.asarray(self.times)
        pose = np.asarray(self.poses)
        sums: dict[str, list[float]] = {}
        for tick, horizons, paths, names in self.predictions:
            at = t[tick] + horizons
            if at[-1] > t[-1] + 1e-9:
                continue  # the episode ended before this prediction's horizon
            x0, y0, h0 = pose[tick]
            c, s = math.cos(h0), math.sin(h0)
            gx = np.interp(at, t, pose[:, 0]) - x0
            gy = np.interp(at, t, pose[:, 1]) - y0
            true = np.stack([c * gx + s * gy, -s * gx + c * gy], axis=-1)  # ego frame
            err = np.hypot(*(paths - true[None]).transpose(2, 0, 1))  # [E + 1, H]
            for name, e in zip(names, err, strict=True):
                acc = sums.setdefault(name, [0.0, 0.0, 0.0])
                acc[0] += float(e.mean())
                acc[1] += float(e[-1])
                acc[2] += 1
        return {name: {"ade_m": round(a / n, 6), "fde_m": round(f / n, 6), "n": int(n)}
                for name, (a, f, n) in sorted(sums.items())}
