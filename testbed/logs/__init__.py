"""Episode logs: crash-safe MCAP files that Foxglove can open."""

from testbed.logs.reader import EpisodeLog, ImageFrame, channel_counts, find_log, read_log
from testbed.logs.writer import SCHEMAS, EpisodeLogWriter, LogError, partial_path

__all__ = ["SCHEMAS", "EpisodeLog", "EpisodeLogWriter", "ImageFrame", "LogError",
           "channel_counts", "find_log", "partial_path", "read_log"]
