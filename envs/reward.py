"""The environments' reward: progress, collision, comfort and intervention terms.

Each term is reported unweighted in ``info["reward_terms"]``; the reward is their sum
weighted by :class:`RewardWeights`:

- ``progress``: metres gained along the ego's route this tick (negative when it goes
  back, e.g. a reversal of the projection in a tight turn);
- ``collision``: -1 on the tick the ego collides or leaves the road, else 0;
- ``comfort``: -(a_long^2 + a_lat^2) * dt, the tick's share of the integral of the
  squared acceleration (m^2/s^3);
- ``intervention``: -1 on each tick the co-pilot corrects the policy, else 0 (at the
  ``warn`` level it never does).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

TERMS = ("progress", "collision", "comfort", "intervention")


@dataclass(frozen=True, slots=True)
class RewardWeights:
    """Weights of the reward terms (variants with ``dataclasses.replace``).

    The defaults make 10 m of progress worth one collision's tenth, and a tick of
    intervention cost about what 5 m of progress earns.
    """

    progress: float = 0.1
    collision: float = 10.0
    comfort: float = 0.01
    intervention: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, int | float) and math.isfinite(v)):
                raise ValueError(f"RewardWeights.{f.name} must be a finite number, got {v!r}")

    @staticmethod
    def of(value: RewardWeights | dict[str, float] | None) -> RewardWeights:
        """Weights from a mapping (unknown names refused) or the defaults."""
        if value is None:
            return RewardWeights()
        if isinstance(value, RewardWeights):
            return value
        unknown = sorted(set(value) - set(TERMS))
        if unknown:
            raise ValueError(f"reward_weights: unknown term(s) {', '.join(unknown)}; "
                             f"known: {', '.join(TERMS)}")
        return RewardWeights(**{k: float(v) for k, v in value.items()})

    def total(self, terms: dict[str, float]) -> float:
        """The weighted sum of ``terms``."""
        return float(sum(getattr(self, k) * terms[k] for k in TERMS))


def reward_terms(progress_m: float, crashed: bool, accel_long_mps2: float,
                 accel_lat_mps2: float, step_s: float, intervened: bool) -> dict[str, float]:
    """The unweighted terms of one tick (see the module docstring)."""
    return {"progress": float(progress_m),
            "collision": -1.0 if crashed else 0.0,
            "comfort": -float(accel_long_mps2 ** 2 + accel_lat_mps2 ** 2) * step_s,
            "intervention": -1.0 if intervened else 0.0}
