"""``hybridgrasp logs info``: what a set of logs holds, and whether each file was finished cleanly."""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tyro.conf import Positional

from hybridgrasp import storage
from hybridgrasp.config import Validated
from hybridgrasp.logs.reader import LogScan, TruncatedLogWarning, scan_log
from hybridgrasp.logs.records import clutter_metrics, per_object_lines, retry_text, summarize


@dataclass(frozen=True)
class LogsInfoConfig(Validated):
    """Summarise MCAP logs: episodes, planners, success overall and per object, size, clean finish."""

    paths: Positional[tuple[str, ...]]
    """Log files to summarise: paths or URLs (anything fsspec opens), globs expanded."""
    digest: bool = False
    """Print per-topic SHA-256 digests of every message's log time and payload instead (metadata left out): two
    logs with equal digests hold the same messages, whatever wrote them."""
    json: bool = False
    """Print the figures as one JSON object on stdout."""

    def validate(self) -> None:
        if not self.paths:
            raise ValueError("paths must name at least one log file")


ANGLE_BIN_DEG = 15
"""Width of the jaw-angle histogram's bins, from -90 degrees."""


def angle_histogram(angles: list[float]) -> list[int]:
    """Grasps per ANGLE_BIN_DEG-degree bin of the jaw angle over [-90, 90) degrees."""
    edges = np.arange(-90, 90 + ANGLE_BIN_DEG, ANGLE_BIN_DEG)
    return np.histogram(np.degrees(np.asarray(angles, dtype=np.float64)), bins=edges)[0].tolist()


def file_info(path: str | Path) -> tuple[dict, list[tuple[str, bool]]]:
    """One file's figures, and its (object, success) outcomes."""
    scan = LogScan(path)
    outcomes, planners, episodes, angles, rounds = [], set(), 0, [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TruncatedLogWarning)
        for episode in scan_log(path, images=False, scan=scan):
            episodes += 1
            planners.add(episode.planner)
            outcomes += episode.outcomes()
            angles += [s.grasp.angle for s in episode.steps]
            if episode.layout != "single":
                rounds.append(episode)  # only clutter rounds are kept: a long single-object log stays small
    size = storage.size(path)
    return {"path": str(path), "finished": scan.finished, "episodes": episodes, "planners": sorted(planners),
            "bytes": size, "bytes_per_episode": size / episodes if episodes else None,
            "lost_messages": scan.lost_messages, "version": scan.metadata.get("version"),
            "libraries": json.loads(scan.metadata["libraries"]) if "libraries" in scan.metadata else None,
            "angle_histogram": angle_histogram(angles), "clutter": clutter_metrics(rounds), **summarize(outcomes)}, \
        outcomes


def logs_info(cfg: LogsInfoConfig) -> dict:
    files, outcomes = [], []
    for path in storage.expand(cfg.paths):
        info, pairs = file_info(path)
        files.append(info)
        outcomes += pairs
    histogram = np.sum([f["angle_histogram"] for f in files], axis=0).tolist()
    return {"files": files, "episodes": sum(f["episodes"] for f in files), "angle_histogram": histogram,
            **summarize(outcomes)}


def format_info(result: dict) -> str:
    lines = []
    for f in result["files"]:
        state = "finished cleanly" if f["finished"] else f"NOT finished (lost {f['lost_messages']} messages)"
        per_ep = f"{f['bytes_per_episode'] / 1000:.1f} kB/episode" if f["bytes_per_episode"] else "-"
        rate = f"{f['success_rate']:.1%}" if f["trials"] else "-"
        lines.append(f"{f['path']}: {f['episodes']} episodes, planner(s) {', '.join(f['planners']) or '-'}, "
                     f"success {rate}, {f['bytes'] / 1e6:.2f} MB ({per_ep}), {state}")
        if f["libraries"]:
            lines.append("  written with " + ", ".join(f"{k} {v}" for k, v in f["libraries"].items()))
        if f["clutter"]:
            c = f["clutter"]
            lines.append(f"  clutter: {c['rounds']} rounds, GSR {c['gsr']:.1%} ({c['attempts']} attempts), DR "
                         f"{c['dr']:.1%} ({c['cleared']} of {c['placed']} placed cleared, {c['lost']} lost, "
                         f"{c['outside']} started outside the grasp area), "
                         f"{c['attempts_per_cleared']:.2f} attempts per cleared object; {retry_text(c)}")
    if result["trials"]:
        lines.append(f"overall: {result['episodes']} episodes, {result['trials']} trials, "
                     f"success {result['success_rate']:.1%}")
        lines += per_object_lines(result["per_object"])
        lines.append(f"jaw angles, grasps per {ANGLE_BIN_DEG} degrees from -90 to 90: "
                     + " ".join(str(c) for c in result["angle_histogram"]))
    return "\n".join(lines)


def run(cfg: LogsInfoConfig) -> tuple[dict, str]:
    if cfg.digest:
        from hybridgrasp.logs.digest import digests

        return digests(cfg.paths)
    result = logs_info(cfg)
    return result, format_info(result)
