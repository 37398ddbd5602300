"""Cutting one episode log into predictor training samples.

A sample is cut at every logged tick whose tick number is a multiple of ``every_s``
(rounded to whole ticks) and that has a full past and a full future window of true ego
states in the log. Everything is taken at whole ticks: no interpolation, so a sample
holds exactly what the loop logged.

Frames and windows (``SAMPLE_STEP_S`` = 0.1 s, the loop's tick; ``PAST_S`` = ``FUTURE_S``
= 3 s, the paper's horizons):
    past_xy [31, 2]: true ego box centres at -3.0, -2.9, ..., 0 s, in the ego frame at
        prediction time (x forward, y left); the last row is (0, 0).
    future_xy [30, 2]: the same at +0.1, ..., +3.0 s.
    can [31, 4], can_valid [31]: the CAN frames over the past window (last row = now):
        steering wheel angle [rad], gas [0-1], brake [0-1], wheel speed [m/s]; NaN while
        invalid (faults) or missing.
    imu [31, 4], imu_valid [31]: yaw rate [rad/s], accel long / lat [m/s^2], speed [m/s].
    images [3, H, W, 3], image_valid [3]: front, left, right RGB uint8 at prediction time
        (zeros and False where the log has no frame at that tick).
The true past comes from the ego states, which is what the sensor suite's past trajectory
is made of (true poses), so both agree at every tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from testbed.logs.reader import EpisodeLog, ImageFrame
from testbed.logs.writer import (
    CAMERAS,
    TOPIC_CAN,
    TOPIC_EGO_STATE,
    TOPIC_FAULTS,
    TOPIC_IMU,
    TOPIC_META,
    TOPIC_SUMMARY,
    LogError,
    camera_topic,
)

SAMPLE_STEP_S = 0.1
PAST_S = 3.0
FUTURE_S = 3.0
CAN_FIELDS = ("steering_wheel_angle_rad", "gas", "brake", "wheel_speed_mps")
IMU_FIELDS = ("yaw_rate_radps", "accel_long_mps2", "accel_lat_mps2", "speed_mps")
#: The log topics cutting reads (the others, road users above all, are never parsed).
CUT_TOPICS = (TOPIC_EGO_STATE, TOPIC_CAN, TOPIC_IMU, TOPIC_FAULTS, TOPIC_META, TOPIC_SUMMARY,
              *(camera_topic(c) for c in CAMERAS))
#: Metadata columns copied from /episode/meta (string columns; seed is an integer).
META_KEYS = ("scenario", "intersection", "manoeuvre", "driver_profile", "weather",
             "backend", "mode")


@dataclass(frozen=True, slots=True)
class CutOptions:
    """How samples are cut.

    Attributes:
        every_s: time between prediction times (rounded to whole ticks).
        images: cut the three camera images (a log without them is an error).
        image_size: (width, height) to resize every image to; None keeps the logged size
            (the first image seen sets it for the whole dataset).
    """

    every_s: float = 0.5
    images: bool = True
    image_size: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.every_s) and self.every_s > 0):
            raise ValueError(f"every_s must be positive, got {self.every_s}")
        if self.image_size is not None and min(self.image_size) < 1:
            raise ValueError(f"image_size must be positive, got {self.image_size}")


def past_ticks(step_s: float) -> int:
    """Ticks between samples of the past/future windows, checked to be whole."""
    ratio = SAMPLE_STEP_S / step_s
    if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
        raise LogError(f"tick length {step_s} s does not divide the sampling step "
                       f"{SAMPLE_STEP_S} s")
    return round(ratio)


N_PAST = round(PAST_S / SAMPLE_STEP_S) + 1
N_FUTURE = round(FUTURE_S / SAMPLE_STEP_S)


@dataclass(frozen=True, slots=True)
class EpisodeSamples:
    """The samples of one episode: arrays [n, ...] by field and metadata columns."""

    arrays: dict[str, npt.NDArray[Any]]
    meta: dict[str, list[Any]]

    def __len__(self) -> int:
        return len(self.meta["time_s"])

    def take(self, start: int, stop: int) -> EpisodeSamples:
        return EpisodeSamples({k: v[start:stop] for k, v in self.arrays.items()},
                              {k: v[start:stop] for k, v in self.meta.items()})


def _step_s(log: EpisodeLog) -> float:
    step = log.meta.get("step_s")
    if isinstance(step, int | float) and step > 0:
        return float(step)
    times = np.array([t for t, _ in log.ego])
    if len(times) < 2:
        raise LogError(f"{log.path}: fewer than two ego states")
    return float(np.median(np.diff(times)))


def _sensor_table(frames: list[tuple[float, Any]], fields: tuple[str, ...], step: float
                  ) -> dict[int, tuple[tuple[float, ...], bool]]:
    return {round(t / step): (tuple(float(getattr(f, n)) for n in fields), bool(f.valid))
            for t, f in frames}


def _window(table: dict[int, tuple[tuple[float, ...], bool]], ticks: npt.NDArray[np.int64],
            width: int) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_]]:
    values = np.full((len(ticks), width), np.nan, dtype=np.float32)
    valid = np.zeros(len(ticks), dtype=np.bool_)
    for j, n in enumerate(ticks.tolist()):
        got = table.get(n)
        if got is not None:
            values[j] = got[0]
            valid[j] = got[1]
    # An invalid frame carries NaN by contract; force it so that no stale value survives.
    values[~valid] = np.nan
    return values, valid


def image_shape(log: EpisodeLog) -> tuple[int, int] | None:
    """(height, width) of the log's first camera frame, or None without images."""
    for name in CAMERAS:
        frames = log.images.get(camera_topic(name))
        if frames:
            h, w = frames[0].decode().shape[:2]
            return h, w
    return None


def _image(frame: ImageFrame, hw: tuple[int, int]) -> npt.NDArray[np.uint8]:
    img = frame.decode()
    if img.shape[:2] == hw:
        return img
    resized = cv2.resize(img, (hw[1], hw[0]), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(resized, dtype=np.uint8)


def cut_episode(log: EpisodeLog, options: CutOptions, *, episode_id: str, log_name: str,
                job_id: str = "", image_hw: tuple[int, int] | None = None
                ) -> EpisodeSamples:
    """Every sample of one episode log.

    Args:
        log: the episode, read with :func:`testbed.logs.read_log`.
        options: cutting options.
        episode_id: the episode's id in the dataset (split key).
        log_name: the log's path as the dataset records it.
        job_id: the battery job id, '' for logs given directly.
        image_hw: (height, width) of the stored images (required with images).

    Raises:
        LogError: no ego states or sensor frames, or images asked for and missing.
    """
    if not log.ego:
        raise LogError(f"{log.path}: no ego states")
    if not log.can or not log.imu:
        raise LogError(f"{log.path}: no CAN/IMU frames (a log from before the sensor suite?)")
    step = _step_s(log)
    stride_w = past_ticks(step)
    times = np.array([t for t, _ in log.ego], dtype=np.float64)
    ticks = np.round(times / step).astype(np.int64)
    cols = np.array([(e.x_m, e.y_m, e.heading_rad, e.speed_mps, e.yaw_rate_radps,
                      e.accel_long_mps2, e.accel_lat_mps2) for _, e in log.ego],
                    dtype=np.float64)  # [K, 7]
    by_tick = {int(n): k for k, n in enumerate(ticks.tolist())}
    every = max(1, round(options.every_s / step))
    past_off = np.arange(-(N_PAST - 1), 1, dtype=np.int64) * stride_w      # [31]
    fut_off = np.arange(1, N_FUTURE + 1, dtype=np.int64) * stride_w        # [30]
    chosen: list[tuple[int, npt.NDArray[np.int64], npt.NDArray[np.int64]]] = []
    for k, n in enumerate(ticks.tolist()):
        if n % every:
            continue
        idx = [by_tick.get(n + int(o)) for o in (*past_off, *fut_off)]
        if any(i is None for i in idx):
            continue
        ids = np.array(idx, dtype=np.int64)
        chosen.append((k, ids[:N_PAST], ids[N_PAST:]))
    can_t = _sensor_table(log.can, CAN_FIELDS, step)
    imu_t = _sensor_table(log.imu, IMU_FIELDS, step)
    faults = {round(t / step): active for t, active in log.faults}
    cams: dict[str, dict[int, ImageFrame]] = {}
    if options.images:
        if image_hw is None:
            raise LogError(f"{log.path}: image size unknown")
        for name in CAMERAS:
            cams[name] = {round(f.time_s / step): f for f in log.images.get(camera_topic(name),
                                                                             [])}
        if not any(cams.values()):
            raise LogError(f"{log.path}: no camera images in this log (use --no-images)")
    n_s = len(chosen)
    past = np.zeros((n_s, N_PAST, 2), dtype=np.float32)
    future = np.zeros((n_s, N_FUTURE, 2), dtype=np.float32)
    can = np.zeros((n_s, N_PAST, len(CAN_FIELDS)), dtype=np.float32)
    can_valid = np.zeros((n_s, N_PAST), dtype=np.bool_)
    imu = np.zeros((n_s, N_PAST, len(IMU_FIELDS)), dtype=np.float32)
    imu_valid = np.zeros((n_s, N_PAST), dtype=np.bool_)
    arrays: dict[str, npt.NDArray[Any]] = {
        "past_xy": past, "future_xy": future, "can": can, "can_valid": can_valid,
        "imu": imu, "imu_valid": imu_valid}
    if options.images:
        assert image_hw is not None
        images = np.zeros((n_s, len(CAMERAS), *image_hw, 3), dtype=np.uint8)
        image_valid = np.zeros((n_s, len(CAMERAS)), dtype=np.bool_)
        arrays["images"] = images
        arrays["image_valid"] = image_valid
    meta = log.meta
    summary = log.summary or {}
    columns: dict[str, list[Any]] = {c: [] for c in (
        "episode_id", "job_id", "log", *META_KEYS, "seed", "class_name", "outcome", "time_s",
        "faults_active", "speed_mps", "yaw_rate_radps", "accel_long_mps2",
        "accel_lat_mps2")}
    cls = "/".join(str(meta.get(k, "")) for k in ("intersection", "manoeuvre",
                                                   "driver_profile", "weather"))
    if meta.get("faults"):
        cls += "/faults"
    for j, (k, ip, ifut) in enumerate(chosen):
        x0, y0, h0 = cols[k, 0], cols[k, 1], cols[k, 2]
        c, s = math.cos(h0), math.sin(h0)
        for out, ids in ((past, ip), (future, ifut)):
            dx, dy = cols[ids, 0] - x0, cols[ids, 1] - y0
            out[j, :, 0] = c * dx + s * dy
            out[j, :, 1] = -s * dx + c * dy
        n = int(ticks[k])
        window = n + past_off
        can[j], can_valid[j] = _window(can_t, window, len(CAN_FIELDS))
        imu[j], imu_valid[j] = _window(imu_t, window, len(IMU_FIELDS))
        if options.images:
            assert image_hw is not None
            for ci, name in enumerate(CAMERAS):
                frame = cams[name].get(n)
                if frame is not None:
                    images[j, ci] = _image(frame, image_hw)
                    image_valid[j, ci] = True
        columns["episode_id"].append(episode_id)
        columns["job_id"].append(job_id)
        columns["log"].append(log_name)
        for key in META_KEYS:
            columns[key].append(str(meta.get(key, "")))
        columns["seed"].append(int(meta.get("seed", -1)))
        columns["class_name"].append(cls)
        columns["outcome"].append(str(summary.get("outcome", "")))
        columns["time_s"].append(float(times[k]))
        columns["faults_active"].append(list(faults.get(n, ())))
        for name, col in (("speed_mps", 3), ("yaw_rate_radps", 4), ("accel_long_mps2", 5),
                          ("accel_lat_mps2", 6)):
            columns[name].append(float(cols[k, col]))
    return EpisodeSamples(arrays, columns)
