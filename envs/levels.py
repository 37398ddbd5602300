"""Assistance levels of the environments: ``off``, ``warn`` and ``full``.

``full`` is ``testbed run --mode assisted``'s co-pilot as is. ``warn`` runs the same
predictor, risk monitor and gate but never corrects: a tick the gate would intervene on is
recorded as a warning, and the policy's control goes through (clipped to the car's
limits, as the co-pilot clips any control it passes). ``off`` is the pass-through.
"""

from __future__ import annotations

import dataclasses
import enum

from testbed.control.base import CoPilot, PassThrough
from testbed.control.fallback import to_limits
from testbed.control.track import PredictionTrack
from testbed.datatypes import (
    AppliedControl,
    Decision,
    DriverInput,
    GateAction,
    SensorFrame,
    WorldState,
)
from testbed.loop.assist import make_copilot
from testbed.loop.setup import EpisodeSetup
from testbed.scenario import Mode


class AssistanceLevel(enum.StrEnum):
    """How much the co-pilot may do."""

    OFF = "off"  # no co-pilot: the policy drives alone
    WARN = "warn"  # the gate runs and warns, never corrects
    FULL = "full"  # the co-pilot corrects, as in ``testbed run --mode assisted``

    @property
    def mode(self) -> Mode:
        """The episode mode of the level (warn and full run the co-pilot's stages)."""
        return Mode.DRIVER_ONLY if self is AssistanceLevel.OFF else Mode.ASSISTED


class WarnOnly(CoPilot):
    """The co-pilot's predictor, risk monitor and gate; INTERVENE becomes WARN (the
    co-pilot in shadow mode, ``ParallelAutonomy.shadow``)."""

    def __init__(self, inner: CoPilot) -> None:
        # lazy: casadi (the co-pilot's MPC) loads only for a level that has the co-pilot
        from testbed.control.copilot import ParallelAutonomy

        if not isinstance(inner, ParallelAutonomy):
            raise TypeError("WarnOnly wraps a ParallelAutonomy co-pilot")
        inner.shadow = True
        self.inner = inner

    @property
    def decisions(self) -> list[Decision]:
        return self.inner.decisions

    def reset(self) -> None:
        self.inner.reset()

    def observe(self, frame: SensorFrame) -> None:
        self.inner.observe(frame)

    def correct(self, world: WorldState, driver: DriverInput, control: AppliedControl
                ) -> AppliedControl:
        inner = self.inner
        inner.correct(world, driver, control)  # shadow: decides, corrects nothing
        decision = inner.decisions[-1]
        if decision.action is GateAction.INTERVENE:
            inner.decisions[-1] = dataclasses.replace(
                decision, action=GateAction.WARN,
                reason=f"warn-only {decision.reason}".strip())
        return to_limits(control, world.ego.speed_mps, inner.vehicle)

    def log_records(self) -> list[tuple[str, dict[str, object]]]:
        return self.inner.log_records()

    def summary(self) -> dict[str, object]:
        return self.inner.summary()

    def last_decision(self) -> Decision | None:
        return self.inner.last_decision()

    def prediction_track(self) -> PredictionTrack | None:
        return self.inner.prediction_track()

    def timing(self) -> dict[str, object]:
        return self.inner.timing()


def copilot_for(setup: EpisodeSetup, level: AssistanceLevel) -> CoPilot:
    """The co-pilot of ``level`` for an episode prepared in ``level.mode``."""
    if level is AssistanceLevel.OFF:
        return PassThrough()
    copilot = make_copilot(setup)
    return WarnOnly(copilot) if level is AssistanceLevel.WARN else copilot
