"""The co-pilot protocol the closed loop drives, and its simplest implementation.

The loop calls, per episode, ``reset`` once, then per tick ``observe`` (the tick's sensor
frame) and ``correct``, and writes ``log_records`` into the log; at the end ``summary``
goes into the episode summary (deterministic), ``prediction_track`` is scored
(``testbed.metrics.prediction``) and ``timing`` goes into timing.json (wall clock).
"""

from __future__ import annotations

import abc

from testbed.control.track import PredictionTrack
from testbed.datatypes import AppliedControl, Decision, DriverInput, SensorFrame, WorldState

#: Log topics of the co-pilot (JSON): every tick, and the ticks it corrects the driver.
TOPIC_DECISION = "/copilot/decision"
TOPIC_INTERVENTION = "/copilot/intervention"


class CoPilot(abc.ABC):
    """Predictor, risk monitor, gate and MPC, behind one verb (``correct``).

    The defaults are those of a co-pilot that keeps no state, reads no sensors, predicts
    nothing and logs nothing (the pass-through).

    Attributes:
        last_stage_s: wall-clock seconds of the last ``correct``'s stages by name
            (benchmarks only; never in a summary).
    """

    last_stage_s: dict[str, float] = {}  # noqa: RUF012 (read-only default; set per tick)

    def reset(self) -> None:
        """A new episode starts (the default keeps nothing between episodes)."""
        return None

    def observe(self, frame: SensorFrame) -> None:
        """This tick's sensor frame, before ``correct`` (the default reads none)."""
        return None

    def log_records(self) -> list[tuple[str, dict[str, object]]]:
        """(topic, JSON object) messages of this tick, after ``correct`` (default none)."""
        return []

    def summary(self) -> dict[str, object]:
        """Deterministic figures merged into the episode summary (default none)."""
        return {}

    def last_decision(self) -> Decision | None:
        """The gate's decision this tick (default: none, the driver's input goes through)."""
        return None

    def prediction_track(self) -> PredictionTrack | None:
        """What the co-pilot predicted along the episode, to score (default: nothing)."""
        return None

    def timing(self) -> dict[str, object]:
        """Wall-clock figures for timing.json (default none)."""
        return {}

    @abc.abstractmethod
    def correct(self, world: WorldState, driver: DriverInput, control: AppliedControl
                ) -> AppliedControl:
        """The control actually applied this tick, given what the driver asked for."""


class PassThrough(CoPilot):
    """``driver-only`` mode: the driver's control goes through unchanged."""

    def correct(self, world: WorldState, driver: DriverInput, control: AppliedControl
                ) -> AppliedControl:
        return control
