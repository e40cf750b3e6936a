"""Reads hybridgrasp MCAP logs back into typed episodes, tolerating files whose writer was killed."""

from __future__ import annotations

import json
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from hybridgrasp.errors import UserError
from hybridgrasp.logs import format as lf
from hybridgrasp.logs.records import WORLD_KEYS, Episode, Step
from hybridgrasp.sim.grasp import Grasp, Tried
from hybridgrasp.storage import expand, is_url, open_binary

MAGIC = b"\x89MCAP0\r\n"
IMAGE_TOPICS = (lf.DEPTH, lf.POSITION_PROBABILITY, lf.ANGLE)


class TruncatedLogWarning(UserWarning):
    """A log ended mid-record (its writer was killed): the complete episodes were still read."""


@dataclass
class LogScan:
    """What reading one file found, besides its episodes."""

    path: Path | str
    metadata: dict[str, str] = field(default_factory=dict)
    finished: bool = False
    """The file ends with an MCAP footer: its writer closed it cleanly."""
    episodes: int = 0
    lost_messages: int = 0
    error: str | None = None


def _decode_image(data: bytes) -> np.ndarray:
    msg = RawImage.FromString(data)
    if msg.encoding != "32FC1":
        raise UserError(f"unexpected image encoding {msg.encoding!r} (expected 32FC1)")
    return np.frombuffer(msg.data, dtype="<f4").reshape(msg.height, msg.width).astype(np.float32)


def _step(payload: dict, log_time: int, images: dict[str, bytes], decode: frozenset[str]) -> tuple[int, Step]:
    def image(topic: str) -> np.ndarray | None:
        return _decode_image(images[topic]) if topic in decode and topic in images else None

    return payload["episode"], Step(
        step=payload["step"], grasp=Grasp(payload["u"], payload["v"], payload["angle"]),
        source=payload["source"], reward=float(payload["reward"]), success=bool(payload["success"]),
        failure=payload.get("failure"), object_name=payload.get("object"), objects=tuple(payload.get("objects", ())),
        world=tuple(float(payload.get(k, float("nan"))) for k in WORLD_KEYS),
        sim_time=float(payload.get("sim_time", 0.0)), log_time=log_time,
        depth=image(lf.DEPTH), position_probability=image(lf.POSITION_PROBABILITY), angle=image(lf.ANGLE),
        tried=tuple(Tried(Grasp(t["u"], t["v"], t["angle"]), bool(t["success"])) for t in payload.get("tried", ())))


def _location(path: str | Path) -> str | Path:
    """A local path as a Path; a URL (``s3://``, ``https://``, ``memory://``, ...) left as the string it is."""
    return str(path) if is_url(path) else Path(path)


def _check_magic(path: str | Path) -> None:
    try:
        with open_binary(path) as f:
            head = f.read(len(MAGIC))
    except FileNotFoundError:
        raise UserError(f"log file {path} does not exist") from None
    except IsADirectoryError:
        raise UserError(f"log file {path} is a directory, not an MCAP file") from None
    if head != MAGIC:
        raise UserError(f"{path} is not an MCAP file (bad magic bytes)")


def _image_topics(images: bool | Iterable[str]) -> frozenset[str]:
    if images is True:
        return frozenset(IMAGE_TOPICS)
    if images is False:
        return frozenset()
    return frozenset(images)


def _records(f, scan: LogScan) -> Iterator:
    """The file's MCAP records; a truncated or corrupt tail ends them, noted in ``scan.error``."""
    records = iter(StreamReader(f, record_size_limit=1 << 30).records)
    while True:
        try:
            yield next(records)
        except StopIteration:
            return
        except Exception as exc:  # truncated or corrupt tail: keep what was complete
            scan.error = f"{type(exc).__name__}: {exc}"
            return


class _Assembler:
    """Gathers one file's messages into episodes: each step's images by log time, each episode's steps
    until its ``/episode`` message completes it."""

    def __init__(self, path: Path, decode: frozenset[str], raw: list | None) -> None:
        self.path, self.decode, self.raw = path, decode, raw
        self.topics: dict[int, str] = {}
        self.pending: dict[int, dict[str, bytes]] = {}
        self.steps: list[tuple[int, Step]] = []
        self.held: list[tuple[str, int, bytes]] = []

    def message(self, record: Message) -> Episode | None:
        topic = self.topics.get(record.channel_id)
        if self.raw is not None:
            self.held.append((topic, record.log_time, record.data))
        if topic in IMAGE_TOPICS or topic == lf.ANNOTATION:
            self.pending.setdefault(record.log_time, {})[topic] = record.data
        elif topic == lf.GRASP:
            images_at = self.pending.pop(record.log_time, {})
            self.steps.append(_step(json.loads(record.data), record.log_time, images_at, self.decode))
        elif topic == lf.EPISODE:
            return self._episode(json.loads(record.data))
        return None

    def _episode(self, meta: dict) -> Episode:
        steps = tuple(s for e, s in self.steps if e == meta["episode"])
        self.steps = [(e, s) for e, s in self.steps if e != meta["episode"]]
        self.pending.clear()
        if self.raw is not None:
            self.raw.extend(self.held)
            self.held = []
        return Episode(episode=meta["episode"], seed=meta["seed"], object_set=meta["object_set"],
                       objects=tuple(meta["objects"]), planner=meta["planner"], checkpoint=meta.get("checkpoint"),
                       iteration=meta.get("iteration"), env=meta.get("env", {}), steps=steps, path=self.path,
                       cleared=tuple(meta.get("cleared", ())), lost=tuple(meta.get("lost", ())),
                       left_out=tuple(meta.get("left_out", ())), outside=tuple(meta.get("outside", ())))

    def lost(self) -> int:
        """Messages of an unfinished episode."""
        return len(self.held) if self.raw is not None else sum(map(len, self.pending.values())) + len(self.steps)


def scan_log(path: Path, images: bool | Iterable[str] = True, scan: LogScan | None = None,
             raw: list | None = None) -> Iterator[Episode]:
    """Episodes of one log file, in file order; ``scan`` collects what else was found.

    ``images``: decode every image topic (True), none (False), or only the named ones.
    ``raw``, when given, receives ``(topic, log_time, data)`` of every message of each complete episode.
    """
    path = _location(path)
    _check_magic(path)
    scan = scan if scan is not None else LogScan(path)
    assembler, schemas, saw_grasp_channel = _Assembler(path, _image_topics(images), raw), {}, False
    with open_binary(path) as f:
        for record in _records(f, scan):
            if isinstance(record, Schema):
                schemas[record.id] = record.name
            elif isinstance(record, Channel):
                assembler.topics[record.id] = record.topic
                saw_grasp_channel |= (record.topic == lf.GRASP
                                      and schemas.get(record.schema_id) == lf.GRASP_SCHEMA["title"])
            elif isinstance(record, Metadata) and record.name == lf.METADATA_NAME:
                scan.metadata = dict(record.metadata)
            elif isinstance(record, Footer):
                scan.finished = True
            elif isinstance(record, Message) and (episode := assembler.message(record)) is not None:
                scan.episodes += 1
                yield episode
    if not saw_grasp_channel and (scan.finished or assembler.topics):
        raise UserError(f"{path} is an MCAP file but not a hybridgrasp log (no {lf.GRASP} channel with schema "
                        f"{lf.GRASP_SCHEMA['title']})")
    scan.lost_messages = assembler.lost()
    if not scan.finished:
        warnings.warn(f"{path} was not finished cleanly ({scan.error or 'no footer'}): read {scan.episodes} "
                      f"complete episodes, dropped {scan.lost_messages} messages of an unfinished one",
                      TruncatedLogWarning, stacklevel=2)


def command_config(path: Path | str) -> dict:
    """The resolved config of the command that wrote a log (its ``config`` metadata; {} if it has none)."""
    import json

    scan = LogScan(path)
    for _ in scan_log(path, images=False, scan=scan):
        break
    return json.loads(scan.metadata.get("config", "{}"))


def read_episodes(paths: Path | str | Iterable[Path | str],
                  images: bool | Iterable[str] = True) -> Iterator[Episode]:
    """Every complete episode of the given logs, file by file: paths or URLs (``s3://``, ``https://``,
    ``memory://``: anything fsspec opens, streamed), globs expanded; a truncated file warns how much was lost.

    ``images`` names the image topics to decode (all by default; False for none)."""
    for path in expand(paths):
        yield from scan_log(path, images=images)
