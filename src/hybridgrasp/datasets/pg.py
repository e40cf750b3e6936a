"""``hybridgrasp dataset pg``: H-PG batches (Parquet) from MCAP logs, for offline policy-gradient training."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from hybridgrasp import storage
from hybridgrasp.config import to_jsonable
from hybridgrasp.datasets.parquet import (
    FromLogs,
    ShardWriter,
    listed_files,
    logged_episodes,
    new_dataset,
    probe_label_text,
    sources_of,
    write_card,
)
from hybridgrasp.errors import UserError
from hybridgrasp.logs.records import reward_to_go

SCHEMA_VERSION = 1
COLUMNS = ["source", "episode", "step", "iteration", "object", "image_height", "image_width", "depth", "pixel", "angle",
           "reward", "reward_to_go", "exploration"]


@dataclass(frozen=True)
class PGDatasetConfig(FromLogs):
    """Build H-PG batches from MCAP logs: depth, action (pixel, angle), reward, reward-to-go, exploration flag."""

    out: Path = Path("runs/pg-data")
    """Output directory: batch-*.parquet and dataset.json."""


def build_pg_dataset(cfg: PGDatasetConfig) -> dict:
    """Write the Parquet files and dataset.json into --out (refused where it holds a dataset, unless --overwrite:
    ``new_dataset``); returns the dataset card."""
    with new_dataset(cfg.out, cfg.overwrite) as out:
        return _build_pg_dataset(cfg, out)


def _build_pg_dataset(cfg: PGDatasetConfig, out: Path) -> dict:
    start = time.perf_counter()
    sources, seen = sources_of(cfg.logs), {}
    shard, shape, episodes, relabelled = ShardWriter(out, "batch", cfg.rows_per_file), None, 0, 0
    for source, episode in logged_episodes(sources, cfg.progress, "dataset pg", seen, cfg.max_episodes,
                                              cfg.probe_labels):
        episodes += 1
        togo = reward_to_go([s.reward for s in episode.steps])
        for step, ret in zip(episode.steps, togo, strict=True):
            if step.depth is None:
                raise UserError(f"{source['path']} episode {episode.episode} has no depth image")
            shape = shape or step.depth.shape
            relabelled += step.source == "probe"
            if step.depth.shape != shape:
                raise UserError(f"{source['path']} episode {episode.episode}: depth image is {step.depth.shape}, "
                                f"but earlier ones are {shape}; build one dataset per image size")
            shard.append({"source": storage.name(source["path"]), "episode": episode.episode, "step": step.step,
                            "iteration": -1 if episode.iteration is None else episode.iteration,
                            "object": step.object_name or "", "image_height": shape[0], "image_width": shape[1],
                            "depth": step.depth.reshape(-1), "pixel": step.grasp.index(shape[1]),
                            "angle": step.grasp.angle, "reward": step.reward, "reward_to_go": float(ret),
                            "exploration": step.source == "exploration"})
    if shard.rows == 0:
        raise UserError(f"the logs hold no grasp steps ({episodes} episodes read)")
    shard.close()
    card = {"kind": "pg", "schema_version": SCHEMA_VERSION, "sources": sources, "episodes_read": episodes,
            "probe_labelled": relabelled if cfg.probe_labels else None,
            "rows": shard.rows, "image_size": list(shape), "files": shard.files, "columns": COLUMNS,
            "config": to_jsonable(cfg)}
    return write_card(out, card, start, seen)


def read_pg_rows(directory: str | Path, columns: tuple[str, ...] = ("pixel", "angle", "reward", "episode")) -> dict:
    """A `dataset pg` directory in memory: "depth" (N, H, W) float32 and the named columns as arrays."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = listed_files(directory, "batch-*.parquet")
    if not files:
        raise UserError(f"{directory} holds no batch-*.parquet files (build them with `dataset pg`)")
    try:
        parts = []
        for file in files:  # a local folder or a URL's, each file streamed
            with storage.open_binary(file) as f:
                # pre_buffer reads a Python file from Arrow's I/O threads, which can outlive the read and abort the
                # interpreter at exit ("terminate called without an active exception", apache/arrow#34314)
                parts.append(pq.read_table(f, columns=["image_height", "image_width", "depth", *columns],
                                           pre_buffer=False))
        table = pa.concat_tables(parts)
    except (OSError, ValueError, KeyError, pa.ArrowInvalid) as exc:
        raise UserError(f"cannot read the batches in {directory}: {str(exc).splitlines()[0]}") from None
    h, w = table.column("image_height")[0].as_py(), table.column("image_width")[0].as_py()
    out = {k: table.column(k).to_numpy() for k in columns}
    out["depth"] = table.column("depth").combine_chunks().flatten().to_numpy().reshape(-1, h, w)
    return out


def run(cfg: PGDatasetConfig) -> tuple[dict, str]:
    card = build_pg_dataset(cfg)
    text = (f"dataset pg: {card['rows']} steps from {card['episodes_read']} episodes -> {cfg.out}; "
            f"{card['episodes_per_second']:.0f} episodes/s")
    return card, text + probe_label_text(card)
