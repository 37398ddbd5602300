"""Reading episode logs written by :class:`~testbed.logs.writer.EpisodeLogWriter`.

A finished log is read through its index with the seeking reader. An unfinished one (the
``.partial`` left by a killed writer has no summary or footer) is read front to back with
the streaming reader, which recovers every chunk that was flushed before the kill. CRCs
are validated in both cases, so a flipped bit raises :class:`LogError` instead of
returning a wrong number.
"""

from __future__ import annotations

import base64
import json
import math
import struct
import zlib
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import zstandard
from mcap.exceptions import McapError, RecordLengthLimitExceeded
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import CRCValidationError

from testbed.datatypes import (
    AppliedControl,
    CanFrame,
    DriverInput,
    EgoState,
    FloatArray,
    GnssFrame,
    ImuFrame,
    RoadUsers,
    SensorFrame,
)
from testbed.logs.writer import (
    CAMERAS,
    TOPIC_CAN,
    TOPIC_CONTROL,
    TOPIC_DRIVER,
    TOPIC_EGO_STATE,
    TOPIC_FAULTS,
    TOPIC_GNSS,
    TOPIC_IMU,
    TOPIC_META,
    TOPIC_PAST,
    TOPIC_ROAD_USERS,
    TOPIC_SUMMARY,
    LogError,
    camera_topic,
    partial_path,
)

_PARTIAL_SUFFIX = ".partial"
# What a damaged record can raise from inside mcap (bad lengths, bad UTF-8, bad zstd).
_DECODE_ERRORS = (McapError, CRCValidationError, struct.error, UnicodeDecodeError,
                  ValueError, zlib.error, zstandard.ZstdError, MemoryError)
_MAGIC = b"\x89MCAP0\r\n"
_FOOTER_TAIL = 1 + 8 + 8 + 8 + 4 + len(_MAGIC)  # footer record (opcode, length, 3 fields)
_Record = tuple[Schema | None, Channel, Message]


@dataclass(frozen=True, slots=True)
class ImageFrame:
    """One camera frame: log time, camera frame id and the JPEG bytes."""

    time_s: float
    frame_id: str
    jpeg: bytes

    def decode(self) -> npt.NDArray[np.uint8]:
        """The image as RGB uint8 [H, W, 3]."""
        bgr = cv2.imdecode(np.frombuffer(self.jpeg, dtype=np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise LogError(f"camera frame {self.frame_id} at {self.time_s} s: not a JPEG")
        return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), dtype=np.uint8)


@dataclass(frozen=True, slots=True)
class EpisodeLog:
    """An episode log read back as the loop's value types, each list in file order.

    Attributes:
        path: the file read.
        complete: True for a finished log; False for a recovered unfinished one.
        ego, driver, control, road_users: (time_s, value) per tick.
        can, imu, gnss: (time_s, frame) per tick, as the sensors delivered them.
        past: (time_s, past_xy_ego [N, 2], past_times_s [N]) per tick.
        faults: (time_s, active fault kinds) per tick.
        messages: every other JSON topic: (time_s from the log time, payload).
        images: image topics: frames in file order.
    """

    path: Path
    complete: bool
    ego: list[tuple[float, EgoState]] = field(default_factory=list)
    driver: list[tuple[float, DriverInput]] = field(default_factory=list)
    control: list[tuple[float, AppliedControl]] = field(default_factory=list)
    road_users: list[tuple[float, RoadUsers]] = field(default_factory=list)
    can: list[tuple[float, CanFrame]] = field(default_factory=list)
    imu: list[tuple[float, ImuFrame]] = field(default_factory=list)
    gnss: list[tuple[float, GnssFrame]] = field(default_factory=list)
    past: list[tuple[float, FloatArray, FloatArray]] = field(default_factory=list)
    faults: list[tuple[float, tuple[str, ...]]] = field(default_factory=list)
    messages: dict[str, list[tuple[float, dict[str, Any]]]] = field(default_factory=dict)
    images: dict[str, list[ImageFrame]] = field(default_factory=dict)


    @property
    def meta(self) -> dict[str, Any]:
        """The episode's metadata (/episode/meta); empty if the log has none."""
        got = self.messages.get(TOPIC_META, [])
        return dict(got[0][1]) if got else {}

    @property
    def summary(self) -> dict[str, Any] | None:
        """The episode summary (/episode/summary); None for an unfinished episode."""
        got = self.messages.get(TOPIC_SUMMARY, [])
        return dict(got[0][1]) if got else None

    def sensor_frames(self, *, images: bool = True) -> list[SensorFrame]:
        """The sensor frames of every tick, as the loop saw them.

        Args:
            images: decode the camera images into ``SensorFrame.images`` (slower).

        Raises:
            LogError: the sensor topics disagree on the ticks they hold.
        """
        n = len(self.can)
        if not (len(self.imu) == len(self.gnss) == len(self.past) == len(self.faults) == n):
            raise LogError(f"{self.path}: sensor topics hold different numbers of ticks: "
                           f"can {n}, imu {len(self.imu)}, gnss {len(self.gnss)}, "
                           f"past {len(self.past)}, faults {len(self.faults)}")
        cams: dict[str, dict[float, ImageFrame]] = {}
        if images:
            for name in CAMERAS:
                frames = self.images.get(camera_topic(name), [])
                cams[name] = {f.time_s: f for f in frames}
        out = []
        for k in range(n):
            t = self.can[k][0]
            if not (self.imu[k][0] == self.gnss[k][0] == self.past[k][0]
                    == self.faults[k][0] == t):
                raise LogError(f"{self.path}: sensor topics out of step at message {k}")
            imgs = {name: by_t[t].decode() for name, by_t in cams.items() if t in by_t}
            out.append(SensorFrame(t, self.can[k][1], self.imu[k][1], self.gnss[k][1],
                                   self.past[k][1], self.past[k][2], imgs or None,
                                   self.faults[k][1]))
        return out


def _is_partial(path: Path) -> bool:
    return path.name.startswith(".") and path.name.endswith(_PARTIAL_SUFFIX)


def _check_summary_crc(path: Path, stream: Any) -> None:
    # The mcap reader ignores the footer's summary CRC; the summary holds the chunk index.
    size = stream.seek(0, 2)
    if size < 2 * len(_MAGIC) + _FOOTER_TAIL:
        raise McapError("file too short for a footer")
    stream.seek(size - _FOOTER_TAIL)
    tail = stream.read(_FOOTER_TAIL)
    if tail[-len(_MAGIC):] != _MAGIC:
        raise McapError("no closing magic")
    summary_start, _offsets, summary_crc = struct.unpack("<QQI", tail[9:9 + 20])
    if summary_start and summary_crc:
        stream.seek(summary_start)
        covered = stream.read(size - len(_MAGIC) - 4 - summary_start)
        if zlib.crc32(covered) != summary_crc:
            raise LogError(f"{path}: corrupt log: summary CRC mismatch")
    stream.seek(0)


#: MCAP's magic, and the Header record's opcode.
_MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER = 0x01


def _check_header(path: Path, stream: Any) -> None:
    """The file opens with the magic and a Header record whose length is exactly its two
    strings (profile, library): the seeking reader starts from the footer and would read
    a file whose header is damaged as fine."""
    stream.seek(0)
    head = stream.read(len(_MAGIC) + 9)
    try:
        if head[:len(_MAGIC)] != _MAGIC or head[len(_MAGIC)] != _OP_HEADER:
            raise ValueError("it does not open with the MCAP magic and a Header record")
        (length,) = struct.unpack_from("<Q", head, len(_MAGIC) + 1)
        body = stream.read(min(length, 1 << 16))
        (n_profile,) = struct.unpack_from("<I", body, 0)
        (n_library,) = struct.unpack_from("<I", body, 4 + n_profile)
        if length != 8 + n_profile + n_library:
            raise ValueError(f"the Header record says {length} bytes, its fields "
                             f"{8 + n_profile + n_library}")
    except (ValueError, struct.error, IndexError) as err:
        raise LogError(f"{path}: corrupt log: header: {err}") from err
    finally:
        stream.seek(0)


def _finished_records(path: Path, stream: Any) -> list[_Record]:
    _check_header(path, stream)
    _check_summary_crc(path, stream)
    reader = SeekingReader(stream, validate_crcs=True, record_size_limit=_size(stream))
    summary = reader.get_summary()
    if summary is None or summary.statistics is None:
        raise LogError(f"{path}: finished log without summary statistics")
    # Without chunk indexes mcap would fall back to streaming with CRCs off: refuse.
    if summary.statistics.message_count and not summary.chunk_indexes:
        raise LogError(f"{path}: finished log without chunk indexes")
    return list(reader.iter_messages(log_time_order=False))


class _TailWatch:
    """A read-only stream that notes whether a read ever came back short (end of file).

    An error after a short read is the unflushed tail of a killed writer; an error
    before one is damage inside the file.
    """

    def __init__(self, stream: Any) -> None:
        self._stream = stream
        self.hit_end = False

    def read(self, size: int = -1) -> bytes:
        data: bytes = self._stream.read(size)
        if size < 0 or len(data) < size:
            self.hit_end = True
        return data


def _size(stream: Any) -> int:
    # No record is longer than the file: a flipped length must not allocate gigabytes.
    here = stream.tell()
    size: int = stream.seek(0, 2)
    stream.seek(here)
    return max(size, 1)


def _has_closing_magic(stream: Any) -> bool:
    # A writer that got as far as the closing magic was not killed: errors are damage.
    stream.seek(max(0, _size(stream) - len(_MAGIC)))
    closed: bool = stream.read(len(_MAGIC)) == _MAGIC
    stream.seek(0)
    return closed


def _recovered_records(stream: Any) -> list[_Record]:
    size = _size(stream)
    finished = _has_closing_magic(stream)  # then a short read is damage, not a kill
    watch = _TailWatch(stream)
    out: list[_Record] = []
    # mcap reads the stream only through .read, which _TailWatch provides.
    reader = NonSeekingReader(watch, validate_crcs=True,  # type: ignore[arg-type]
                              record_size_limit=size)
    # log_time_order=False: the default (True) returns nothing from a truncated file.
    try:
        for record in reader.iter_messages(log_time_order=False):
            out.append(record)
    except RecordLengthLimitExceeded:
        if finished:
            raise
        # A record longer than the rest of an unfinished file was cut off by the kill.
    except _DECODE_ERRORS:
        if finished or not watch.hit_end:
            raise
        # The unflushed tail: every complete chunk before it is already in `out`.
    return out


def _records(path: Path, allow_partial: bool) -> tuple[list[_Record], bool]:
    if _is_partial(path) and not allow_partial:
        raise LogError(f"{path}: unfinished log; pass allow_partial=True to recover it")
    with open(path, "rb") as stream:
        if not _is_partial(path):
            try:
                return _finished_records(path, stream), True
            except CRCValidationError as err:
                raise LogError(f"{path}: corrupt log: {err}") from err
            except LogError:
                raise
            except _DECODE_ERRORS as err:
                if _has_closing_magic(stream):
                    raise LogError(f"{path}: corrupt log: {err}") from err
                if not allow_partial:
                    raise LogError(f"{path}: not a finished log ({err}); pass"
                                   " allow_partial=True to recover it") from err
            stream.seek(0)
        try:
            return _recovered_records(stream), False
        except _DECODE_ERRORS as err:
            raise LogError(f"{path}: corrupt log: {err}") from err


_SENSOR_TYPES: dict[str, type[CanFrame | ImuFrame | GnssFrame]] = {
    TOPIC_CAN: CanFrame, TOPIC_IMU: ImuFrame, TOPIC_GNSS: GnssFrame}
_SENSOR_FIELD = {TOPIC_CAN: "can", TOPIC_IMU: "imu", TOPIC_GNSS: "gnss"}


def _road_users(p: dict[str, Any]) -> RoadUsers:
    def arr(name: str) -> FloatArray:
        return np.asarray(p[name], dtype=np.float64)

    return RoadUsers(tuple(p["ids"]), arr("xy_m").reshape(-1, 2), arr("heading_rad"),
                     arr("speed_mps"), arr("accel_mps2"), arr("length_m"), arr("width_m"),
                     np.asarray(p["signals"], dtype=np.int64), tuple(p["lane_ids"]),
                     arr("lane_pos_m"), tuple(p["kinds"]))


def read_log(path: Path, *, allow_partial: bool = False,
             topics: Iterable[str] | None = None) -> EpisodeLog:
    """Read an episode log back into value types.

    Args:
        path: a finished ``.mcap`` or, with ``allow_partial``, its ``.partial``.
        allow_partial: recover an unfinished log (``complete=False``) instead of raising.
        topics: decode only these topics (the others are still CRC-checked, not parsed);
            parsing the road users and the images is most of the cost of a read.

    Raises:
        LogError: the file is corrupt, or unfinished and ``allow_partial`` is False.
    """
    path = Path(path)
    records, complete = _records(path, allow_partial)
    log = EpisodeLog(path, complete)
    wanted = None if topics is None else frozenset(topics)
    for _schema, channel, message in records:
        if wanted is not None and channel.topic not in wanted:
            continue
        try:
            payload = json.loads(message.data)
            topic = channel.topic
            if topic == TOPIC_EGO_STATE:
                t = payload.pop("time_s")
                log.ego.append((t, EgoState(**payload)))
            elif topic == TOPIC_DRIVER:
                t = payload.pop("time_s")
                log.driver.append((t, DriverInput(**payload)))
            elif topic == TOPIC_CONTROL:
                t = payload.pop("time_s")
                log.control.append((t, AppliedControl(**payload)))
            elif topic in _SENSOR_TYPES:
                t = payload.pop("time_s")
                cls = _SENSOR_TYPES[topic]
                values: dict[str, Any] = {k: math.nan if v is None else v
                                          for k, v in payload.items()}
                value = cls(**values)
                getattr(log, _SENSOR_FIELD[topic]).append((t, value))
            elif topic == TOPIC_PAST:
                log.past.append((payload["time_s"],
                                 np.stack([np.asarray(payload["x_m"], dtype=np.float64),
                                           np.asarray(payload["y_m"], dtype=np.float64)],
                                          axis=1),
                                 np.asarray(payload["t_s"], dtype=np.float64)))
            elif topic == TOPIC_FAULTS:
                log.faults.append((payload["time_s"], tuple(payload["active"])))
            elif topic == TOPIC_ROAD_USERS:
                log.road_users.append((payload["time_s"], _road_users(payload)))
            elif _schema is not None and _schema.name == "foxglove.CompressedImage":
                log.images.setdefault(topic, []).append(ImageFrame(
                    message.log_time / 1e9, payload["frame_id"],
                    base64.b64decode(payload["data"], validate=True)))
            else:
                log.messages.setdefault(topic, []).append((message.log_time / 1e9, payload))
        except (ValueError, KeyError, TypeError) as err:
            raise LogError(f"{path}: bad message on {channel.topic} at log time"
                           f" {message.log_time} ns: {err}") from err
    return log


def find_log(directory: Path, name: str = "episode.mcap") -> EpisodeLog:
    """The log ``name`` in ``directory``: the finished one, else its recovered partial.

    Raises:
        LogError: neither the finished log nor its partial exists.
    """
    final = Path(directory) / name
    if final.exists():
        return read_log(final)
    partial = partial_path(final)
    if partial.exists():
        return read_log(partial, allow_partial=True)
    raise LogError(f"{final}: no episode log (finished or partial) in {directory}")


def channel_counts(path: Path, *, allow_partial: bool = False) -> dict[str, int]:
    """Number of messages per topic in the log at ``path``."""
    records, _ = _records(Path(path), allow_partial)
    return dict(Counter(channel.topic for _s, channel, _m in records))
