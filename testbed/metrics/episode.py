"""What one episode was, from its own figures.

- **hazardous**: the ego collided, or the time-to-collision fell below
  :data:`HAZARD_TTC_S` at some tick (``min_ttc_s``; the straight-line constant-velocity
  TTC of ``testbed.sim.geometry``).
"""

from __future__ import annotations

#: A driver is "in a hazardous episode" below this time-to-collision (and on collision).
HAZARD_TTC_S = 1.0


def hazardous(collision: bool, min_ttc_s: float) -> bool:
    """Collision, or a min time-to-collision below :data:`HAZARD_TTC_S` (``inf``: none)."""
    return collision or min_ttc_s < HAZARD_TTC_S
