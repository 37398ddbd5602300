"""What the co-pilot predicted along an episode, kept for scoring at its end.

Every tick the co-pilot adds its prediction (ego frame at that tick) and the ego's pose
to a :class:`PredictionTrack`; ``testbed.metrics.prediction.prediction_errors`` scores
the track against the path the ego really took once the episode is over.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from testbed.datatypes import FloatArray, Prediction


@dataclass
class PredictionTrack:
    """Per tick: the time and the ego's pose (map frame); per usable prediction: its
    tick index, horizons [H] and paths [E + 1, H, 2] (each expert's mean, then the
    mixture, the arbiter's choice per horizon) with their names."""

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
