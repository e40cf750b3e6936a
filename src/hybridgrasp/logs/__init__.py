"""The MCAP log: its format, the writer, the reader, and the one Step / Episode type everything shares."""

from hybridgrasp.logs.reader import LogScan, TruncatedLogWarning, read_episodes, scan_log
from hybridgrasp.logs.records import Episode, Step, reward_to_go, summarize
from hybridgrasp.logs.writer import LogWriter

__all__ = ["Episode", "LogScan", "LogWriter", "Step", "TruncatedLogWarning", "read_episodes", "reward_to_go",
           "scan_log", "summarize"]
