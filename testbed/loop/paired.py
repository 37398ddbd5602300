"""Paired runs: the same scenario and seed driven by the driver alone and with the co-pilot.

Both episodes share every random stream (world, driver, sensors), so up to the first tick
at which the co-pilot changes the applied control they are the same episode; what differs
afterwards is the co-pilot's doing. The comparison (``pair_record``):

- ``prevented``: the driver alone collided and the assisted run did not;
- ``induced``: the assisted run collided and the driver alone did not
  (``induced_offroad``: the assisted run left the road and the driver alone did not);
- ``made_safe``: the driver-only episode was hazardous (collision or min TTC < 1 s) and
  the assisted one was not (no collision and min TTC >= 1 s): the stricter success;
- ``lead_time_s``: the driver-only collision's time minus the assisted run's first
  intervention (None without both, or when the intervention came after it).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from testbed.loop.episode import run_episode
from testbed.loop.outputs import write_outputs
from testbed.loop.setup import EpisodeSetup

#: Summary fields copied into each side of a pair record.
_SIDE_FIELDS = ("outcome", "collision", "collision_with", "hazardous", "min_ttc_s",
                "duration_s")


def lead_time_s(driver_only: dict[str, Any], assisted: dict[str, Any]) -> float | None:
    """The driver-only collision time minus the assisted run's first intervention (None
    without both, or when the intervention came after it)."""
    first = assisted.get("first_intervention_s")
    if not driver_only.get("collision") or first is None:
        return None
    collision_s = float(driver_only["duration_s"])
    return round(collision_s - float(first), 3) if first <= collision_s else None


def pair_record(driver_only: dict[str, Any], assisted: dict[str, Any]) -> dict[str, Any]:
    """The comparison of a driver-only and an assisted summary of one scenario and seed."""
    d_coll, a_coll = bool(driver_only["collision"]), bool(assisted["collision"])
    d_haz, a_haz = bool(driver_only["hazardous"]), bool(assisted["hazardous"])
    first = assisted.get("first_intervention_s")
    collision_s = float(driver_only["duration_s"]) if d_coll else None
    lead = lead_time_s(driver_only, assisted)
    return {
        "scenario": driver_only["scenario"], "seed": driver_only["seed"],
        "driver_profile": driver_only["driver_profile"],
        "intersection": driver_only["intersection"], "manoeuvre": driver_only["manoeuvre"],
        "driver_only_collision": d_coll, "assisted_collision": a_coll,
        "driver_only_hazardous": d_haz, "assisted_hazardous": a_haz,
        "prevented": d_coll and not a_coll, "induced": a_coll and not d_coll,
        "made_safe": d_haz and not a_haz,
        "induced_offroad": assisted.get("outcome") == "offroad"
        and driver_only.get("outcome") != "offroad",
        "lead_time_s": lead, "driver_only_collision_s": collision_s,
        "first_intervention_s": first,
        "interventions": assisted.get("interventions", 0),
        "intervention_s": assisted.get("intervention_s", 0.0),
        "intervention_magnitude": assisted.get("intervention_magnitude", 0.0),
        "warnings": assisted.get("warnings", 0),
        "predictor": assisted.get("predictor"),
        "driver_only": {k: driver_only.get(k) for k in _SIDE_FIELDS},
        "assisted": {k: assisted.get(k) for k in _SIDE_FIELDS},
    }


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
    tmp = out / ".paired.json.partial"
    with tmp.open("w") as fh:
        fh.write(json.dumps(record, indent=2) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, out / "paired.json")
    return record
