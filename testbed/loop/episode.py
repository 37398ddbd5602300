"""One episode of the closed loop, from its setup to its result.

A tick (0.1 s by default), one :meth:`~testbed.loop.stepper.Stepper.step`:
    world state -> sensors -> predictor -> risk -> gate -> MPC -> world.step(control)
In ``driver-only`` mode the co-pilot is the pass-through and the driver's pedals and
wheel go straight through the powertrain. Other co-pilots plug in through
:class:`testbed.control.base.CoPilot`.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

from testbed.control.base import CoPilot
from testbed.logs.writer import TOPIC_SUMMARY, EpisodeLogWriter
from testbed.loop.assist import make_copilot
from testbed.loop.result import EpisodeResult
from testbed.loop.setup import EpisodeSetup
from testbed.loop.stepper import Stepper


def run_episode(setup: EpisodeSetup, copilot: CoPilot | None = None,
                log_path: Path | None = None) -> EpisodeResult:
    """Run one episode to its outcome (goal, collision, off-road or timeout).

    Args:
        setup: the validated episode.
        copilot: the co-pilot stages; by default the one of ``setup.mode``
            (:func:`testbed.loop.assist.make_copilot`): the pass-through in driver-only
            mode, parallel autonomy in assisted mode.
        log_path: write the episode's MCAP log here (crash-safe: it is a ``.partial``
            beside the path until the episode has finished).
    """
    with contextlib.ExitStack() as stack:
        log = None
        if log_path is not None:
            log = stack.enter_context(EpisodeLogWriter(Path(log_path)))
        if copilot is None:
            copilot = make_copilot(setup)
        with Stepper(setup, copilot, log) as stepper:
            stepper.reset()
            while not stepper.done:
                stepper.step()
        result = stepper.result()
        if log is not None:
            log.write_json(TOPIC_SUMMARY, result.ticks[-1].time_s if result.ticks else 0.0,
                           result.summary)
        return result
