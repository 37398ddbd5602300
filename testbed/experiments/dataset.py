"""``testbed dataset``: predictor training samples from episode logs or a battery.

SOURCE is a directory (every finished ``*.mcap`` under it, recursively; unfinished
``.partial`` logs are skipped and reported), one ``.mcap`` file, or a battery ``.yaml``
whose jobs are first run driver-only into ``DIR/logs/<job id>/episode.mcap`` (jobs whose
log exists are not rerun). Samples are cut (:mod:`testbed.logs.dataset_cut`) and stored
in shards (:mod:`testbed.logs.dataset_store`); the schema is in the README's
"Training dataset" section and in every ``manifest.json``.

Resume: ``plan.json`` records the options, the source and the logs with their hashes.
A rerun with the same plan keeps the finished shards and goes on after the last one; a
rerun whose logs changed (a battery job that failed before now succeeded) rebuilds the
shards; a different source or different options are refused unless ``overwrite``.
Same logs and options give byte-identical shards.
"""

from __future__ import annotations

import json
import multiprocessing as mp
from collections import Counter
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from testbed.battery.executor import DEFAULT_TIMEOUT_S, LocalExecutor
from testbed.battery.progress import Progress
from testbed.battery.spec import EpisodeJob, plan
from testbed.errors import InputError
from testbed.experiments.journal import episode_counts
from testbed.fileio import write_json_atomic
from testbed.logs import dataset_store as store
from testbed.logs.dataset_cut import (
    CAN_FIELDS,
    CUT_TOPICS,
    IMU_FIELDS,
    N_FUTURE,
    N_PAST,
    SAMPLE_STEP_S,
    CutOptions,
    EpisodeSamples,
    cut_episode,
    image_shape,
)
from testbed.logs.reader import read_log
from testbed.logs.writer import CAMERAS, LogError
from testbed.loop.episode import run_episode
from testbed.loop.setup import prepare
from testbed.scenario import Mode

LOGS_DIR = "logs"
LOG_NAME = "episode.mcap"
_BATTERY_SUFFIXES = (".yaml", ".yml")


@dataclass(frozen=True, slots=True)
class LogSource:
    """One log to cut: its path, the name the dataset records, its hash and job id."""

    path: str
    name: str
    sha256: str
    job_id: str = ""

    @property
    def episode_id(self) -> str:
        return self.sha256[:16]


def find_logs(root: Path) -> tuple[list[Path], list[Path]]:
    """Finished logs (sorted by relative path) and unfinished ``.partial`` ones under root."""
    finished = sorted((p for p in root.rglob("*.mcap")
                       if p.is_file() and not p.name.startswith(".")),
                      key=lambda p: p.relative_to(root).as_posix())
    partial = sorted(p for p in root.rglob(".*.mcap.partial") if p.is_file())
    return finished, partial


def _log_sources(paths: list[Path], root: Path) -> list[LogSource]:
    return [LogSource(str(p), p.relative_to(root).as_posix(), store.file_sha256(p)) for p in paths]


# --- battery: run the jobs into logs ------------------------------------------------------

@dataclass(frozen=True, slots=True)
class _LogJob:
    """A battery job to run driver-only into its log (a task of the battery's executor)."""

    job: EpisodeJob
    log_path: str

    @property
    def key(self) -> str:
        return self.job.id

    @property
    def timeout_s(self) -> float:
        return DEFAULT_TIMEOUT_S

    def failed_row(self, cause: str, detail: str = "") -> dict[str, Any]:
        return {"job_id": self.job.id, "class_name": self.job.class_name,
                "seed": self.job.seed, "failed": True, "error": cause,
                "traceback": detail[-4000:]}


def _run_log_job(task: _LogJob) -> dict[str, Any]:
    """Run one battery job driver-only into its log (in a fresh worker process)."""
    path = Path(task.log_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    setup = prepare(task.job.scenario, seed=task.job.seed, mode=Mode.DRIVER_ONLY)
    summary = run_episode(setup, log_path=path).summary
    return {**summary, "job_id": task.job.id, "failed": False}


def _battery_logs(jobs: list[EpisodeJob], out: Path, workers: int
                  ) -> tuple[list[LogSource], list[dict[str, object]]]:
    def log_of(job_id: str) -> Path:
        return out / LOGS_DIR / job_id / LOG_NAME

    todo = [_LogJob(j, str(log_of(j.id))) for j in jobs if not log_of(j.id).is_file()]
    failed = []
    if todo:
        executor: LocalExecutor[_LogJob] = LocalExecutor(workers, fn=_run_log_job)
        with Progress(len(todo), 0, "episodes", episode_counts) as progress:
            for _, res in executor.run(todo):
                progress.update(res)
                if res.get("failed"):
                    failed.append({k: res[k] for k in ("job_id", "class_name", "seed",
                                                       "error")})
    failed.sort(key=lambda r: str(r["job_id"]))
    logs = [LogSource(str(log_of(j.id)), f"{LOGS_DIR}/{j.id}/{LOG_NAME}",
                      store.file_sha256(log_of(j.id)), j.id)
            for j in jobs if log_of(j.id).is_file()]
    return logs, failed


# --- out directory: claim, resume ---------------------------------------------------------

def _claim(out: Path, head: dict[str, Any], overwrite: bool) -> dict[str, Any] | None:
    """Check --out against what is being built; returns the old plan when compatible."""
    if out.exists() and not out.is_dir():
        raise InputError("--out", "", f"{out} exists and is not a directory")
    plan_path = out / store.PLAN
    old: dict[str, Any] | None = None
    if plan_path.is_file():
        try:
            old = json.loads(plan_path.read_text())
        except ValueError:
            old = None
    if old is not None and old.get("head") == head:
        return old
    busy = out.is_dir() and any(p.name != LOGS_DIR for p in out.iterdir())
    if busy and not overwrite:
        what = "a different dataset (other source or options)" if old is not None else \
            "files that are not this dataset"
        raise InputError("--out", "", f"{out} already holds {what}; pass --overwrite to"
                                      " replace it, or choose another directory")
    if busy:
        store.clear_shards(out)
        for name in (store.MANIFEST, store.PLAN):
            (out / name).unlink(missing_ok=True)
    return None


# --- cutting ------------------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class _CutTask:
    log: LogSource
    options: CutOptions
    image_hw: tuple[int, int] | None


def _cut_one(task: _CutTask) -> EpisodeSamples | str:
    try:
        log = read_log(Path(task.log.path), topics=CUT_TOPICS)
        return cut_episode(log, task.options, episode_id=task.log.episode_id,
                           log_name=task.log.name, job_id=task.log.job_id,
                           image_hw=task.image_hw)
    except LogError as exc:
        return str(exc)


def _cut_stream(tasks: list[_CutTask], workers: int) -> Iterator[EpisodeSamples | str]:
    if workers <= 1 or len(tasks) <= 1:
        yield from map(_cut_one, tasks)
        return
    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    with ctx.Pool(workers) as pool:
        yield from pool.imap(_cut_one, tasks)  # ordered: shards stay deterministic


def _concat(chunks: list[EpisodeSamples]) -> EpisodeSamples:
    arrays = {k: np.concatenate([c.arrays[k] for c in chunks]) for k in chunks[0].arrays}
    meta = {k: [v for c in chunks for v in c.meta[k]] for k in chunks[0].meta}
    return EpisodeSamples(arrays, meta)


def _image_hw(options: CutOptions, logs: list[LogSource]) -> tuple[int, int] | None:
    if not options.images:
        return None
    if options.image_size is not None:
        w, h = options.image_size
        return h, w
    try:
        hw = image_shape(read_log(Path(logs[0].path), topics=CUT_TOPICS))
    except LogError as exc:
        raise InputError(logs[0].path, "", f"corrupt log: {exc}") from None
    if hw is None:
        raise InputError(logs[0].path, "", "the log has no camera images; pass --no-images"
                                           " to build a dataset without them")
    return hw


def build_dataset(source: str | Path, out: str | Path, *, options: CutOptions | None = None,
                  shard_size: int = 1024, workers: int = 1, overwrite: bool = False
                  ) -> dict[str, Any]:
    """Build (or resume) a dataset in ``out`` from ``source``; returns the manifest.

    Raises:
        InputError: a missing or unrecognised source, a corrupt log (named), a source
            without logs, images asked for and missing, or an ``out`` that holds another
            dataset (without ``overwrite``).
    """
    options = options or CutOptions()
    src, out = Path(source), Path(out)
    if shard_size < 1:
        raise InputError("--shard-size", "", f"must be >= 1, got {shard_size}")
    if workers < 1:
        raise InputError("--workers", "", f"must be >= 1, got {workers}")
    if not src.exists():
        raise InputError(src, "", "source not found (a directory of logs, an .mcap log or a"
                                  " battery .yaml)")
    opts = {**asdict(options), "shard_size": shard_size}
    opts["image_size"] = list(options.image_size) if options.image_size else None
    skipped: list[str] = []
    failed: list[dict[str, object]] = []
    if src.is_file() and src.suffix in _BATTERY_SUFFIXES:
        _battery, jobs = plan(src)
        head_source: dict[str, Any] = {
            "kind": "battery", "battery": src.name, "battery_sha256": store.file_sha256(src),
            "jobs": [j.id for j in jobs]}
        head = {"schema_version": store.SCHEMA_VERSION, "options": opts, "source": head_source}
        old = _claim(out, head, overwrite)
        out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(out / store.PLAN, {"head": head, "logs": None}
                                if old is None else old)
        logs, failed = _battery_logs(jobs, out, workers)
    else:
        if src.is_dir():
            paths, partial = find_logs(src)
            skipped = [p.relative_to(src).as_posix() for p in partial]
            root = src
        elif src.suffix == ".mcap" or src.name.endswith(".mcap.partial"):
            if src.name.endswith(".partial"):
                raise InputError(src, "", "unfinished log (.partial): nothing to cut")
            paths, root = [src], src.parent
        else:
            raise InputError(src, "", "not an episode log (.mcap), a directory of logs or a"
                                      " battery (.yaml)")
        logs = _log_sources(paths, root)
        head_source = {"kind": "logs", "logs": [[s.name, s.sha256] for s in logs]}
        head = {"schema_version": store.SCHEMA_VERSION, "options": opts, "source": head_source}
        old = _claim(out, head, overwrite)
    if not logs:
        raise InputError(src, "", "no finished episode logs to cut"
                         + (f" ({len(skipped)} unfinished .partial skipped)" if skipped else "")
                         + (f" ({len(failed)} battery jobs failed: {failed[0]['error']})"
                            if failed else ""))
    for p in skipped:
        print(f"testbed dataset: skipped unfinished log {p}")
    for f in failed:
        print(f"testbed dataset: job {f['job_id']} ({f['class_name']}, seed {f['seed']})"
              f" failed: {f['error']}")
    image_hw = _image_hw(options, logs)  # before anything is written to --out
    log_list = [[s.name, s.sha256, s.job_id] for s in logs]
    plan_doc = {"head": head, "logs": log_list}
    done: list[dict[str, Any]] = []
    if old is not None and old.get("logs") == log_list and (out / store.MANIFEST).is_file():
        manifest: dict[str, Any] = json.loads((out / store.MANIFEST).read_text())
        print(f"testbed dataset: {out} is up to date ({manifest['samples']} samples)")
        return manifest
    out.mkdir(parents=True, exist_ok=True)
    (out / store.MANIFEST).unlink(missing_ok=True)
    if old is not None and old.get("logs") == log_list:
        done = store.finished_shards(out)
    store.clear_shards(out, keep=len(done))
    write_json_atomic(out / store.PLAN, plan_doc)
    shards = list(done)
    first = sum(s["samples"] for s in done)
    start_log, start_sample = done[-1]["end"] if done else (0, 0)
    pending: list[EpisodeSamples] = []
    n_pending = 0
    tasks = [_CutTask(s, options, image_hw) for s in logs[start_log:]]
    bar = tqdm(total=len(logs), initial=start_log, desc="cutting", unit="log",
               dynamic_ncols=True, disable=None)
    with bar:
        for i, got in enumerate(_cut_stream(tasks, workers), start=start_log):
            if isinstance(got, str):
                raise InputError(logs[i].path, "", f"corrupt log: {got}")
            if i == start_log and start_sample:
                got = got.take(start_sample, len(got))
            offset = start_sample if i == start_log else 0
            pending.append(got)
            n_pending += len(got)
            while n_pending >= shard_size:
                chunk = _concat(pending)
                # Where the shard ends in the stream: log i, after its sample `end`.
                end = (i, offset + len(got) - (n_pending - shard_size))
                shards.append(store.write_shard(out, len(shards), chunk.take(0, shard_size),
                                                first, end))
                first += shard_size
                rest = chunk.take(shard_size, n_pending)
                pending, n_pending = ([rest], len(rest)) if len(rest) else ([], 0)
            bar.update()
            bar.set_postfix(samples=first + n_pending)
    if n_pending:
        chunk = _concat(pending)
        shards.append(store.write_shard(out, len(shards), chunk, first, (len(logs), 0)))
        first += n_pending
    manifest = _manifest(out, head, logs, shards, first, image_hw, skipped, failed)
    write_json_atomic(out / store.MANIFEST, manifest)
    return manifest


def _manifest(out: Path, head: dict[str, Any], logs: list[LogSource],
              shards: list[dict[str, Any]], samples: int, image_hw: tuple[int, int] | None,
              skipped: list[str], failed: list[dict[str, object]]) -> dict[str, Any]:
    per_log: Counter[str] = Counter()
    ds_fields: dict[str, Any] = {}
    for name, (shape, dtype, units, desc) in store.FIELDS.items():
        if name in ("images", "image_valid") and image_hw is None:
            continue
        dims = [image_hw[0] if d == "H" else image_hw[1] if d == "W" else d for d in shape] \
            if image_hw else list(shape)
        ds_fields[name] = {"shape": dims, "dtype": dtype, "units": units, "description": desc}
    for s in shards:
        table = store.pq.read_table(out / store.SHARDS_DIR / s["name"] / "meta.parquet",
                                    columns=["log"])
        per_log.update(table.column("log").to_pylist())
    step = SAMPLE_STEP_S
    return {
        "schema_version": store.SCHEMA_VERSION,
        "samples": samples,
        "fields": ds_fields,
        "meta_columns": store.META_COLUMNS,
        "cameras": list(CAMERAS),
        "can_fields": list(CAN_FIELDS),
        "imu_fields": list(IMU_FIELDS),
        "past_times_s": [round(step * (k - (N_PAST - 1)), 6) for k in range(N_PAST)],
        "future_times_s": [round(step * (k + 1), 6) for k in range(N_FUTURE)],
        "frame": "ego frame at prediction time: x forward along the heading, y to the left",
        "split": "by episode: sha256(salt + episode_id) -> train/val/test (0.8/0.1/0.1)",
        "shards": shards,
        "sources": [{"log": s.name, "sha256": s.sha256, "job_id": s.job_id,
                     "samples": per_log.get(s.name, 0)} for s in logs],
        "skipped_partial": skipped,
        "failed_jobs": failed,
        "options": head["options"],
        "source": head["source"],
    }
