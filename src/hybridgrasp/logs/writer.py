"""Writes episode records to an MCAP file, a zstd chunk at a time, flushed at least once a second."""

from __future__ import annotations

import json
import time
from pathlib import Path

from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from hybridgrasp._version import __version__, library_versions
from hybridgrasp.logs import format as lf
from hybridgrasp.logs.records import WORLD_KEYS, Episode, Step
from hybridgrasp.sim.config import SimConfig
from hybridgrasp.sim.jaws import jaw_pixels
from hybridgrasp.sim.world import make_camera

CHUNK_BYTES = 1 << 20
EPISODE_GAP_NS = 1_000_000
EPISODE_AFTER_NS = 1_000  # /episode follows the episode's last step by 1 us


def _round(record: Episode) -> dict:
    """A clutter round's outcome for ``/episode`` (single-object episodes carry none: their bytes unchanged)."""
    if record.layout == "single":
        return {}
    return {"cleared": list(record.cleared), "lost": list(record.lost), "left_out": list(record.left_out),
            "outside": list(record.outside)}


class LogWriter:
    """Episode-by-episode MCAP writer; whatever it finished survives a kill -9 of the process."""

    def __init__(self, path: Path, sim: SimConfig, metadata: dict, flush_seconds: float = 1.0) -> None:
        """``sim``: the simulator config whose camera took the images (the calibration, the jaw outline)."""
        self.path = Path(path)
        self.camera = make_camera(sim)
        self.half_open_px, self.pad_px = jaw_pixels(self.camera, sim.gripper)
        self.flush_seconds = flush_seconds
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        self._writer.start(profile=lf.PROFILE, library=f"hybridgrasp {__version__}")
        self._channels: dict[str, int] = {}
        for topic, cls in lf.PROTOBUF_TOPICS.items():
            schema = self._writer.register_schema(cls.DESCRIPTOR.full_name, "protobuf",
                                                  build_file_descriptor_set(cls).SerializeToString())
            self._channels[topic] = self._writer.register_channel(topic, "protobuf", schema)
        for topic, spec in lf.JSON_TOPICS.items():
            schema = self._writer.register_schema(spec["title"], "jsonschema", json.dumps(spec).encode())
            self._channels[topic] = self._writer.register_channel(topic, "json", schema)
        self._writer.add_metadata(lf.METADATA_NAME, {
            "version": __version__, "format_version": lf.FORMAT_VERSION, "libraries": json.dumps(library_versions()),
            **{k: str(v) for k, v in metadata.items()}})
        self.clock_ns = 0
        self._last_flush = time.monotonic()
        self.seconds = 0.0
        self.episodes = 0

    def _add(self, topic: str, ns: int, data: bytes) -> None:
        self._writer.add_message(self._channels[topic], log_time=ns, data=data, publish_time=ns)

    def _write_step(self, record: Episode, step: Step, ns: int) -> None:
        if step.depth is not None:
            self._add(lf.DEPTH, ns, lf.raw_image(step.depth, ns).SerializeToString())
        self._add(lf.ANNOTATION, ns, lf.annotation(step.grasp, self.half_open_px, self.pad_px, step.success, ns)
                  .SerializeToString())
        if step.position_probability is not None:
            self._add(lf.POSITION_PROBABILITY, ns, lf.raw_image(step.position_probability, ns).SerializeToString())
        if step.angle is not None:
            self._add(lf.ANGLE, ns, lf.raw_image(step.angle, ns).SerializeToString())
        g = step.grasp
        self._add(lf.GRASP, ns, lf.json_bytes({
            "episode": record.episode, "step": step.step, "u": g.u, "v": g.v, "index": g.index(self.camera.shape[1]),
            "angle": g.angle, **dict(zip(WORLD_KEYS, step.world, strict=True)), "source": step.source,
            "reward": step.reward, "success": step.success, "failure": step.failure, "object": step.object_name,
            "objects": list(step.objects), "sim_time": step.sim_time,
            **({"tried": [{"u": t.grasp.u, "v": t.grasp.v, "angle": t.grasp.angle, "success": t.success}
                          for t in step.tried]} if step.tried else {})}))

    def write(self, record: Episode) -> None:
        """Append one finished episode; flushes a chunk to disk once ``flush_seconds`` have passed."""
        start = time.perf_counter()
        base = self.clock_ns
        self._add(lf.CALIBRATION, base, lf.calibration(self.camera, base).SerializeToString())
        end = base
        for step in record.steps:
            end = base + round(step.sim_time * 1e9)
            self._write_step(record, step, end)
        self._add(lf.EPISODE, end + EPISODE_AFTER_NS, lf.json_bytes({
            "episode": record.episode, "seed": record.seed, "object_set": record.object_set,
            "objects": list(record.objects), "planner": record.planner, "checkpoint": record.checkpoint,
            "steps": len(record.steps), "successes": record.successes, "iteration": record.iteration,
            "env": record.env, **_round(record)}))
        self.clock_ns = end + EPISODE_GAP_NS
        self.episodes += 1
        if time.monotonic() - self._last_flush >= self.flush_seconds:
            self.flush()
        self.seconds += time.perf_counter() - start

    def flush(self) -> None:
        self._writer.flush()
        self._last_flush = time.monotonic()

    def add_raw(self, topic: str, log_time: int, data: bytes) -> None:
        """Copy a message verbatim from another log of this format (used when resuming)."""
        self._add(topic, log_time, data)
        if topic == lf.EPISODE:
            self.clock_ns = max(self.clock_ns, log_time - EPISODE_AFTER_NS + EPISODE_GAP_NS)

    def close(self) -> None:
        start = time.perf_counter()
        self._writer.finish()
        self._file.close()
        self.seconds += time.perf_counter() - start

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
