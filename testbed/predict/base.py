"""The predictor protocol the co-pilot consumes, and the adapter of a trained model to it.

Implementations: :class:`testbed.predict.odometry.OdometryPredictor` (the CTRV stand-in,
numpy only) and :class:`ModelPredictor` (the trained ``TrajectoryModel``). Numpy only:
the model is handed in, so nothing here imports torch.
"""

from __future__ import annotations

from typing import Protocol

from testbed.datatypes import Prediction, SensorFrame, WorldState


class Predictor(Protocol):
    """Anything with ``predict(world, frame) -> Prediction``; a ValueError means no
    usable prediction this tick."""

    def predict(self, world: WorldState, frame: SensorFrame | None) -> Prediction: ...


class FramePredictor(Protocol):
    """A model that predicts from the sensor frame alone (``TrajectoryModel``)."""

    def predict(self, frame: SensorFrame) -> Prediction: ...


class ModelPredictor:
    """The trained predictor behind the co-pilot's ``predict(world, frame)``; its
    trajectory samples are seeded by the episode's seed (``testbed.loop.assist``)."""

    def __init__(self, model: FramePredictor) -> None:
        self.model = model

    def predict(self, world: WorldState, frame: SensorFrame | None) -> Prediction:
        if frame is None:
            raise ValueError("the trained predictor needs the tick's sensor frame")
        return self.model.predict(frame)
