"""The gate: PASS, WARN or INTERVENE per tick, with hysteresis so that interventions do
not chatter.

Onset needs the risk to be high (collision probability or time-to-collision past the
onset thresholds) for ``onset_ticks`` ticks in a row; release needs it to be low (past
the release thresholds, which sit on the safe side of the onset ones) for
``release_ticks`` ticks in a row, and not before
``min_on_ticks`` ticks of the episode's current action. Between the two bands the
current action holds. A WARN turns into INTERVENE as soon as the prediction is trusted;
an INTERVENE is kept until release even if the confidence drops meanwhile (committing
to a correction is safer than dropping it mid-manoeuvre).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from testbed.datatypes import Decision, GateAction, Risk


@dataclass(frozen=True, slots=True)
class GateConfig:
    """Thresholds of the gate.

    Attributes:
        p_on, p_off: collision probability at or above which risk is high / at or below
            which it is low.
        ttc_on_s, ttc_off_s: time-to-collision at or below which risk is high / above
            which it is low (with ``p_off``).
        min_confidence: confidence at or above which the prediction is trusted.
        onset_ticks: consecutive high-risk ticks before an onset (1: the first one). A
            conflict that the prediction shows for one tick and not the next is mostly
            the prediction's flicker; a real one stays.
        min_on_ticks: ticks a WARN or INTERVENE lasts at least.
        release_ticks: consecutive low-risk ticks before going back to PASS.
        require_hold: the collision probability that counts is the smaller of the
            predicted trajectory's and the held input's (``Risk.p_collision_hold``): the
            odometry prediction keeps the speed and so ignores a driver who is already
            braking, which made approaching every queue look like a collision course.
        p_within_ttc_s: a high collision probability raises the risk only once the
            predicted conflict is at most this far ahead (``Risk.min_ttc_s``; None: at
            any horizon). Correcting as late as braking still avoids the conflict leaves
            the drivers who recover on their own alone (a distracted driver often
            does, 1-2 s before the conflict).
    """

    p_on: float = 0.9
    p_off: float = 0.1
    ttc_on_s: float = 1.0
    ttc_off_s: float = 2.0
    min_confidence: float = 0.8
    onset_ticks: int = 1
    min_on_ticks: int = 5
    release_ticks: int = 3
    require_hold: bool = True
    p_within_ttc_s: float | None = 2.0

    def __post_init__(self) -> None:
        if not (0.0 <= self.p_off < self.p_on <= 1.0):
            raise ValueError("GateConfig: need 0 <= p_off < p_on <= 1")
        if not (0.0 <= self.ttc_on_s < self.ttc_off_s):
            raise ValueError("GateConfig: need 0 <= ttc_on_s < ttc_off_s")
        if not (0.0 <= self.min_confidence <= 1.0):
            raise ValueError("GateConfig.min_confidence must be in [0, 1]")
        if self.p_within_ttc_s is not None and not self.p_within_ttc_s > 0:
            raise ValueError("GateConfig.p_within_ttc_s must be > 0 or None")
        if self.min_on_ticks < 1 or self.release_ticks < 1 or self.onset_ticks < 1:
            raise ValueError("GateConfig: onset_ticks, min_on_ticks and release_ticks must "
                             "be >= 1")


def with_onset(base: GateConfig, **changes: Any) -> GateConfig:
    """``base`` with ``changes`` to its fields; the release bands follow an onset moved
    past them, so that release stays on the safe side: ``p_off`` at most ``p_on / 3``
    when ``p_on`` changes, ``ttc_off_s`` at least ``ttc_on_s + 1`` when ``ttc_on_s``
    does."""
    bands: dict[str, Any] = {}
    if "p_on" in changes:
        bands["p_off"] = min(base.p_off, changes["p_on"] / 3.0)
    if "ttc_on_s" in changes:
        bands["ttc_off_s"] = max(base.ttc_off_s, changes["ttc_on_s"] + 1.0)
    return dataclasses.replace(base, **changes, **bands)


#: The gate of the odometry (CTRV) stand-in predictor (``results/assisted/tuning/README.md``).
DEFAULT_GATE = GateConfig()

#: The gate of the trained predictor (``assistance.model``): the probability counts only
#: for a conflict at most 1 s ahead, which equals ``ttc_on_s``, so the onset is a conflict
#: predicted (by the model's path and the held input, or at constant velocity) at most
#: 1 s ahead, whatever its probability. ``testbed tune-gate`` chose it with the shipped
#: model on validation seeds 100-119 (``results/assisted/tuning/gate_val100.md``): nuisance
#: 17 % -> 2 % in replay, 16 of 18 collisions prevented in closed loop against 17 of 18
#: with 2 s. The cost: 1 s is too late for braking alone to clear a car that does not
#: react in a left turn at 8 m/s across one at 10 m/s (tests/control_cases.py); SUMO's
#: traffic reacts to the ego, and the closed-loop figures count on that.
MODEL_GATE = dataclasses.replace(DEFAULT_GATE, p_within_ttc_s=1.0)
#: SHA-256 of the model file ``MODEL_GATE`` was tuned for (``results/models/default.pt``):
#: another model gets a notice that the gate was not tuned for it (``loop.assist``).
MODEL_GATE_TUNED_FOR = "40dac96a11e6d1d0f7c6d770553e1439c88a663a814dbee5dbb56094b6daa01d"


@dataclass
class Gate:
    """Decides per tick (``decide``); holds the hysteresis state of one episode."""

    config: GateConfig = DEFAULT_GATE
    action: GateAction = field(default=GateAction.PASS, init=False)
    _ticks_in_action: int = field(default=0, init=False)
    _low_ticks: int = field(default=0, init=False)
    _high_ticks: int = field(default=0, init=False)

    def reset(self) -> None:
        """Back to PASS (a new episode)."""
        self.action, self._ticks_in_action, self._low_ticks = GateAction.PASS, 0, 0
        self._high_ticks = 0

    def decide(self, risk: Risk) -> Decision:
        """The action for this tick, given the risk monitor's estimate."""
        c = self.config
        p = risk.p_collision if math.isfinite(risk.p_collision) else 1.0
        if c.require_hold and risk.prediction_valid:
            # A driver already reacting (braking, steering away) is not corrected on the
            # prediction alone: the held input must run into trouble too.
            p = min(p, risk.p_collision_hold)
        ttc = risk.min_ttc_s if not math.isnan(risk.min_ttc_s) else 0.0
        soon = c.p_within_ttc_s is None or ttc <= c.p_within_ttc_s
        high = (p >= c.p_on and soon) or ttc <= c.ttc_on_s
        low = p <= c.p_off and ttc > c.ttc_off_s
        confident = risk.prediction_valid and risk.confidence >= c.min_confidence
        self._low_ticks = self._low_ticks + 1 if low else 0
        self._high_ticks = self._high_ticks + 1 if high else 0
        self._ticks_in_action += 1
        prev = self.action
        if prev is GateAction.PASS:
            if self._high_ticks >= c.onset_ticks:
                new, reason = (GateAction.INTERVENE if confident else GateAction.WARN), "onset"
            else:
                new, reason = prev, ""
        elif (self._low_ticks >= c.release_ticks and self._ticks_in_action > c.min_on_ticks):
            new, reason = GateAction.PASS, "release"
        elif prev is GateAction.WARN and high and confident:
            new, reason = GateAction.INTERVENE, "confident"
        else:
            new, reason = prev, "hold"
        if new is not prev:
            self.action, self._ticks_in_action = new, 0
        return Decision(risk.time_s, new, risk, high, low, confident, reason)
