"""Run episodes in worker processes, one episode per process.

libsumo allows one simulation per process and a malformed network can kill the
process, so every episode gets a fresh process (``maxtasksperchild=1``); an episode
that raises is reported as failed with its cause and the others go on.
"""

from __future__ import annotations

import multiprocessing as mp
import traceback
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, TypeVar

from testbed.battery.preload import preload_for_workers
from testbed.battery.progress import Progress
from testbed.scenario import DriverConfig, load_scenario


@dataclass(frozen=True, slots=True)
class EpisodeSpec:
    """One episode to run: a scenario file, a seed and optionally a driver profile."""

    scenario: str
    seed: int
    profile: str | None = None


def run_spec(spec: EpisodeSpec) -> dict[str, object]:
    """Run one episode in this process and return its summary (or the failure)."""
    from testbed.loop.episode import run_episode
    from testbed.loop.setup import prepare

    try:
        scenario = load_scenario(Path(spec.scenario))
        if spec.profile is not None:
            scenario = replace(scenario, driver=DriverConfig(profile=spec.profile))
        summary = run_episode(prepare(scenario, seed=spec.seed)).summary
        return {**summary, "scenario_file": spec.scenario, "failed": False}
    except Exception as exc:  # reported per episode; the battery goes on
        return {"scenario_file": spec.scenario, "seed": spec.seed,
                "driver_profile": spec.profile, "failed": True,
                "error": f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc(limit=5)}


T = TypeVar("T")


def _counts(row: dict[str, Any]) -> dict[str, int]:
    return {"hazardous": int(bool(row.get("hazardous"))), "failed": int(bool(row.get("failed")))}


def run_many(specs: Iterable[T], workers: int = 1, desc: str = "episodes",
             fn: Callable[[T], dict[str, object]] | None = None,
             done: Iterable[dict[str, Any]] = ()) -> Iterator[dict[str, object]]:
    """Yield each episode's summary as it finishes (order of completion), with progress
    (a bar on a terminal, a plain line every 15 s otherwise).

    Args:
        specs: the episodes; ``EpisodeSpec`` unless ``fn`` says otherwise.
        workers: worker processes (each runs one episode, then is replaced).
        desc: progress label.
        fn: runs one episode in a worker and returns its summary with ``failed`` (and
            ``hazardous``) keys; a module-level function. Default: :func:`run_spec`.
        done: summaries of episodes finished before (a resumed run): counted in the
            progress, not run and not yielded.
    """
    specs = list(specs)
    done = list(done)
    run: Callable[[Any], dict[str, object]] = fn or run_spec
    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    if specs:
        preload_for_workers()  # the workers start with the parent's imports
    with ctx.Pool(max(1, workers), maxtasksperchild=1) as pool, \
            Progress(len(specs) + len(done), len(done), desc, _counts, done) as progress:
        for res in pool.imap_unordered(run, specs):
            progress.update(res)
            yield res
