"""Dataset storage: shards of memory-mappable ``.npy`` arrays plus Parquet metadata.

Layout of a dataset directory::

    manifest.json                  written last: schema, fields, shards, sources, options
    plan.json                      what is being built (resume checks against it)
    shards/shard-00000/<field>.npy one uncompressed array per field, [n, ...]
    shards/shard-00000/meta.parquet one row per sample
    shards/shard-00000/info.json   sample count and where in the source stream it ends

Each shard is filled in ``shards/.shard-NNNNN.tmp``, every file fsynced, and renamed into
place, so a shard directory that exists is complete. Numpy-only (no torch): the predictor
wraps :class:`Dataset` in its own loader.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa  # type: ignore[import-untyped]
import pyarrow.parquet as pq  # type: ignore[import-untyped]

from testbed.errors import InputError
from testbed.fileio import fsync_dir, write_json_atomic
from testbed.logs.dataset_cut import (
    CAN_FIELDS,
    FUTURE_S,
    IMU_FIELDS,
    N_FUTURE,
    N_PAST,
    PAST_S,
    SAMPLE_STEP_S,
    EpisodeSamples,
)
from testbed.logs.writer import CAMERAS

SCHEMA_VERSION = 1
SHARDS_DIR = "shards"
MANIFEST = "manifest.json"
PLAN = "plan.json"
SPLITS = ("train", "val", "test")

_EGO = "ego frame at prediction time (x forward, y left)"
#: name -> (shape after the sample axis, dtype, units, description)
FIELDS: dict[str, tuple[tuple[int | str, ...], str, str, str]] = {
    "past_xy": ((N_PAST, 2), "float32", "m",
                f"true ego positions at -{PAST_S:g}..0 s every {SAMPLE_STEP_S:g} s, {_EGO};"
                " last row (0, 0)"),
    "future_xy": ((N_FUTURE, 2), "float32", "m",
                  f"true ego positions at +{SAMPLE_STEP_S:g}..+{FUTURE_S:g} s, {_EGO}"),
    "can": ((N_PAST, len(CAN_FIELDS)), "float32", "rad, 1, 1, m/s",
            f"CAN frames over the past window (last row = prediction time): "
            f"{', '.join(CAN_FIELDS)}; NaN where invalid"),
    "can_valid": ((N_PAST,), "bool", "", "CAN frame valid (False: dropout or missing)"),
    "imu": ((N_PAST, len(IMU_FIELDS)), "float32", "rad/s, m/s^2, m/s^2, m/s",
            f"IMU frames over the past window (last row = prediction time): "
            f"{', '.join(IMU_FIELDS)}; NaN where invalid"),
    "imu_valid": ((N_PAST,), "bool", "", "IMU frame valid"),
    "images": ((len(CAMERAS), "H", "W", 3), "uint8", "RGB",
               f"camera images at prediction time, cameras {', '.join(CAMERAS)}"),
    "image_valid": ((len(CAMERAS),), "bool", "", "camera frame present at prediction time"),
}
META_COLUMNS = {
    "sample": "int64: index of the sample in the dataset",
    "episode_id": "string: sha256 of the log file, first 16 hex digits (the split key)",
    "job_id": "string: battery job id ('' when built from logs)",
    "log": "string: the log's path relative to the source (or DIR/logs/<job>/...)",
    "scenario": "string", "intersection": "string", "manoeuvre": "string",
    "driver_profile": "string", "weather": "string", "backend": "string", "mode": "string",
    "seed": "int64", "class_name": "string: intersection/manoeuvre/profile/weather[/faults]",
    "outcome": "string: the episode's outcome (goal, collision, offroad, timeout)",
    "time_s": "float64: prediction time since the ego entered [s]",
    "faults_active": "list<string>: fault kinds active at prediction time",
    "speed_mps": "float64: true ego speed at prediction time [m/s]",
    "yaw_rate_radps": "float64: true yaw rate [rad/s]",
    "accel_long_mps2": "float64: true longitudinal acceleration [m/s^2]",
    "accel_lat_mps2": "float64: true lateral acceleration [m/s^2]",
}


def shard_name(index: int) -> str:
    return f"shard-{index:05d}"


def _meta_table(meta: dict[str, list[Any]], first_sample: int) -> pa.Table:
    n = len(meta["time_s"])
    cols: dict[str, pa.Array] = {"sample": pa.array(range(first_sample, first_sample + n),
                                                    pa.int64())}
    for name in META_COLUMNS:
        if name == "sample":
            continue
        values = meta[name]
        if name == "faults_active":
            cols[name] = pa.array(values, pa.list_(pa.string()))
        elif name == "seed":
            cols[name] = pa.array(values, pa.int64())
        elif name in ("time_s", "speed_mps", "yaw_rate_radps", "accel_long_mps2",
                      "accel_lat_mps2"):
            cols[name] = pa.array(values, pa.float64())
        else:
            cols[name] = pa.array(values, pa.string())
    return pa.table(cols)


def write_shard(root: Path, index: int, samples: EpisodeSamples, first_sample: int,
                end: tuple[int, int]) -> dict[str, Any]:
    """Write one shard atomically; returns its manifest entry.

    Args:
        root: the dataset directory.
        index: shard number.
        samples: the shard's samples.
        first_sample: global index of its first sample.
        end: (log index, sample index in that log) just after its last sample.
    """
    shards = root / SHARDS_DIR
    shards.mkdir(parents=True, exist_ok=True)
    final = shards / shard_name(index)
    tmp = shards / f".{shard_name(index)}.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    files: dict[str, str] = {}
    for name, arr in samples.arrays.items():
        path = tmp / f"{name}.npy"
        with open(path, "wb") as fh:
            np.save(fh, np.ascontiguousarray(arr), allow_pickle=False)
            fh.flush()
            os.fsync(fh.fileno())
        files[name] = file_sha256(path)
    meta_path = tmp / "meta.parquet"
    pq.write_table(_meta_table(samples.meta, first_sample), meta_path, compression="zstd")
    with open(meta_path, "rb") as fh:
        os.fsync(fh.fileno())
    files["meta.parquet"] = file_sha256(meta_path)
    entry = {"name": shard_name(index), "samples": len(samples), "first_sample": first_sample,
             "end": list(end), "sha256": files}
    write_json_atomic(tmp / "info.json", entry)
    fsync_dir(tmp)
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    fsync_dir(shards)
    return entry


def file_sha256(path: Path) -> str:
    """sha256 of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def finished_shards(root: Path) -> list[dict[str, Any]]:
    """Entries of the consecutive finished shards from shard 0 (resume point)."""
    out: list[dict[str, Any]] = []
    while True:
        info = root / SHARDS_DIR / shard_name(len(out)) / "info.json"
        if not info.is_file():
            return out
        out.append(json.loads(info.read_text()))


def clear_shards(root: Path, keep: int = 0) -> None:
    """Remove temp shards and every shard from index ``keep`` on."""
    shards = root / SHARDS_DIR
    if not shards.is_dir():
        return
    for p in sorted(shards.iterdir()):
        idx = p.name.removeprefix(".").removesuffix(".tmp").removeprefix("shard-")
        if p.name.startswith(".") or not idx.isdigit() or int(idx) >= keep:
            shutil.rmtree(p) if p.is_dir() else p.unlink()


def split_of(episode_id: str, fractions: tuple[float, float, float] = (0.8, 0.1, 0.1),
             salt: str = "") -> str:
    """The split (train, val, test) of an episode: a hash of its id, so never by sample."""
    h = int.from_bytes(hashlib.sha256(f"{salt}{episode_id}".encode()).digest()[:8], "big")
    u = h / 2.0**64
    edge = 0.0
    for name, frac in zip(SPLITS, fractions, strict=True):
        edge += frac
        if u < edge:
            return name
    return SPLITS[-1]


class Dataset:
    """A dataset written by ``testbed dataset``: shards of memory-mapped arrays.

    Example::

        ds = Dataset("out/data")
        train = ds.split("train")                 # global sample indices
        batch = ds.take(["past_xy", "future_xy"], train[:64])
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        path = self.root / MANIFEST
        if not path.is_file():
            raise InputError(self.root, "", "not a finished dataset (no manifest.json)")
        self.manifest: dict[str, Any] = json.loads(path.read_text())
        if self.manifest.get("schema_version") != SCHEMA_VERSION:
            raise InputError(path, "schema_version", f"expected {SCHEMA_VERSION}, got "
                                                     f"{self.manifest.get('schema_version')}")
        self.shards: list[dict[str, Any]] = self.manifest["shards"]
        counts = [s["samples"] for s in self.shards]
        self._starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self._meta: pa.Table | None = None

    def __len__(self) -> int:
        return int(self._starts[-1])

    @property
    def fields(self) -> tuple[str, ...]:
        return tuple(self.manifest["fields"])

    def shard(self, i: int, fields: list[str] | None = None) -> dict[str, npt.NDArray[Any]]:
        """Shard ``i``'s arrays, memory-mapped read-only."""
        names = fields or list(self.fields)
        unknown = sorted(set(names) - set(self.fields))
        if unknown:
            raise KeyError(f"no such field(s) {unknown}; fields: {list(self.fields)}")
        d = self.root / SHARDS_DIR / self.shards[i]["name"]
        return {n: np.load(d / f"{n}.npy", mmap_mode="r") for n in names}

    def arrays(self, fields: list[str]) -> list[dict[str, npt.NDArray[Any]]]:
        """Every shard's memory-mapped arrays for ``fields``."""
        return [self.shard(i, fields) for i in range(len(self.shards))]

    def shard_meta(self, i: int) -> pa.Table:
        return pq.read_table(self.root / SHARDS_DIR / self.shards[i]["name"] / "meta.parquet")

    def metadata(self) -> pa.Table:
        """All samples' metadata, in sample order."""
        if self._meta is None:
            tables = [self.shard_meta(i) for i in range(len(self.shards))]
            self._meta = pa.concat_tables(tables) if tables else pa.table(
                {"sample": pa.array([], pa.int64()), "episode_id": pa.array([], pa.string())})
        return self._meta

    def locate(self, indices: npt.ArrayLike) -> tuple[npt.NDArray[np.int64],
                                                      npt.NDArray[np.int64]]:
        """(shard, row) of global sample indices."""
        idx = np.asarray(indices, dtype=np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= len(self)):
            raise IndexError(f"sample index out of range [0, {len(self)})")
        shard = np.searchsorted(self._starts, idx, side="right") - 1
        return shard, idx - self._starts[shard]

    def take(self, fields: list[str], indices: npt.ArrayLike) -> dict[str, npt.NDArray[Any]]:
        """Copies of ``fields`` for the given global sample indices, in that order."""
        idx = np.asarray(indices, dtype=np.int64)
        shard, row = self.locate(idx)
        out: dict[str, npt.NDArray[Any]] = {}
        maps = {int(s): self.shard(int(s), fields) for s in np.unique(shard)}
        for name in fields:
            if not maps:
                shape = self.manifest["fields"][name]["shape"]
                out[name] = np.zeros((0, *shape), dtype=self.manifest["fields"][name]["dtype"])
                continue
            first = next(iter(maps.values()))[name]
            arr = np.empty((len(idx), *first.shape[1:]), dtype=first.dtype)
            for s, m in maps.items():
                sel = shard == s
                arr[sel] = m[name][row[sel]]
            out[name] = arr
        return out

    def split(self, name: str, fractions: tuple[float, float, float] = (0.8, 0.1, 0.1),
              salt: str = "") -> npt.NDArray[np.int64]:
        """Global indices of the samples in split ``name``, assigned per episode."""
        if name not in SPLITS:
            raise KeyError(f"split must be one of {SPLITS}, got {name!r}")
        meta = self.metadata()
        episodes = meta.column("episode_id").to_pylist()
        which = {e: split_of(e, fractions, salt) for e in set(episodes)}
        samples = np.asarray(meta.column("sample").to_numpy(), dtype=np.int64)
        mask = np.array([which[e] == name for e in episodes], dtype=bool)
        return samples[mask] if len(samples) else samples
