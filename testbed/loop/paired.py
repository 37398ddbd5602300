"""Paired runs: the same scenario and seed driven by the driver alone and with the co-pilot.

Both episodes share every random stream (world, driver, sensors), so up to the first tick
at which the co-pilot changes the applied control they are the same episode; what differs
afterwards is the co-pilot's doing. The verdicts are ``testbed.metrics.pairs``'.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from testbed.fileio import write_atomic
from testbed.loop.episode import run_episode
from testbed.loop.outputs import write_outputs
from testbed.loop.setup import EpisodeSetup
from testbed.metrics.pairs import pair_record


def run_paired(driver_only: EpisodeSetup, assisted: EpisodeSetup, out: Path
               ) -> dict[str, Any]:
    """Run both episodes (one after the other, in this process) into ``out/driver-only/``
    and ``out/assisted/`` (each as ``testbed run`` writes it), then ``out/paired.json``
    (written last, atomically). Both setups are prepared before anything runs."""
    out = Path(out)
    summaries = {}
    for name, setup in (("driver-only", driver_only), ("assisted", assisted)):
        (out / name).mkdir(parents=True, exist_ok=True)
        result = run_episode(setup, log_path=out / name / "episode.mcap")
        write_outputs(setup, result, out / name)
        summaries[name] = result.summary
    record = pair_record(summaries["driver-only"], summaries["assisted"])
    write_atomic(out / "paired.json", json.dumps(record, indent=2) + "\n")
    return record
