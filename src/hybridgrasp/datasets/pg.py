"""``hybridgrasp dataset pg``: H-PG batches (Parquet) from MCAP logs, for offline policy-gradient training."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hybridgrasp import storage
from hybridgrasp.config import to_jsonable
from hybridgrasp.datasets.parquet import FromLogs, ShardWriter, logged_episodes, sources_of, write_card
from hybridgrasp.errors import UserError
from hybridgrasp.logs.records import reward_to_go

SCHEMA_VERSION = 1
COLUMNS = ["source", "episode", "step", "iteration", "object", "image_height", "image_width", "depth", "pixel", "angle",
           "reward", "reward_to_go", "exploration", "probe"]


@dataclass(frozen=True)
class PGDatasetConfig(FromLogs):
    """Build H-PG batches from MCAP logs: depth, action (pixel, angle), reward, reward-to-go, exploration flag."""

    out: Path = Path("runs/pg-data")
    """Output directory: batch-*.parquet and dataset.json."""
    probes: bool = False
    """Also write a row for each grasp a look-ahead planner (``search``) probed and saw fail before it chose
    (the step's ``tried``), at the step's depth image, with reward 0 and the flag ``probe``: a known bad action
    at a state whose executed grasp is known too. Its reward-to-go is 0 plus the executed step's (a failed
    probe leaves the bin as it was)."""


def build_pg_dataset(cfg: PGDatasetConfig) -> dict:
    start = time.perf_counter()
    cfg.out.mkdir(parents=True, exist_ok=True)
    sources, seen = sources_of(cfg.logs), {}
    shard, shape, episodes, probes = ShardWriter(cfg.out, "batch", cfg.rows_per_file), None, 0, 0
    for source, episode in logged_episodes(sources, cfg.progress, "dataset pg", seen, cfg.max_episodes):
        episodes += 1
        togo = reward_to_go([s.reward for s in episode.steps])
        for step, ret in zip(episode.steps, togo, strict=True):
            if step.depth is None:
                raise UserError(f"{source['path']} episode {episode.episode} has no depth image")
            shape = shape or step.depth.shape
            if step.depth.shape != shape:
                raise UserError(f"{source['path']} episode {episode.episode}: depth image is {step.depth.shape}, "
                                f"but earlier ones are {shape}; build one dataset per image size")
            row = {"source": storage.name(source["path"]), "episode": episode.episode, "step": step.step,
                   "iteration": -1 if episode.iteration is None else episode.iteration,
                   "image_height": shape[0], "image_width": shape[1], "depth": step.depth.reshape(-1),
                   "reward_to_go": float(ret)}
            shard.append({**row, "object": step.object_name or "", "pixel": step.grasp.index(shape[1]),
                          "angle": step.grasp.angle, "reward": step.reward,
                          "exploration": step.source == "exploration", "probe": False})
            failed = [t.grasp for t in step.tried if not t.success and t.grasp != step.grasp] if cfg.probes else []
            for grasp in failed:  # the executed grasp has its row above
                shard.append({**row, "object": "", "pixel": grasp.index(shape[1]), "angle": grasp.angle,
                              "reward": 0.0, "exploration": False, "probe": True})
            probes += len(failed)
    if shard.rows == 0:
        raise UserError(f"the logs hold no grasp steps ({episodes} episodes read)")
    shard.close()
    card = {"kind": "pg", "schema_version": SCHEMA_VERSION, "sources": sources, "episodes_read": episodes,
            "rows": shard.rows, "probes": probes, "image_size": list(shape), "files": shard.files, "columns": COLUMNS,
            "config": to_jsonable(cfg)}
    return write_card(cfg.out, card, start, seen)


def read_pg_rows(directory: str | Path, columns: tuple[str, ...] = ("pixel", "angle", "reward", "episode")) -> dict:
    """A `dataset pg` directory in memory: "depth" (N, H, W) float32 and the named columns as arrays."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = storage.list_files(directory, "batch-*.parquet")
    if not files:
        raise UserError(f"{directory} holds no batch-*.parquet files (build them with `dataset pg`)")
    try:
        parts = []
        for file in files:  # a local folder or a URL's, each file streamed
            with storage.open_binary(file) as f:
                parquet = pq.ParquetFile(f)
                have = set(parquet.schema_arrow.names)  # "probe" came with --probes: older datasets have no probe rows
                table = parquet.read(columns=["image_height", "image_width", "depth",
                                              *(c for c in columns if c != "probe" or c in have)])
                if "probe" in columns and "probe" not in have:
                    table = table.append_column("probe", pa.array(np.zeros(len(table), bool)))
                parts.append(table.select(["image_height", "image_width", "depth", *columns]))
        table = pa.concat_tables(parts)
    except (OSError, ValueError, KeyError, pa.ArrowInvalid) as exc:
        raise UserError(f"cannot read the batches in {directory}: {str(exc).splitlines()[0]}") from None
    h, w = table.column("image_height")[0].as_py(), table.column("image_width")[0].as_py()
    out = {k: table.column(k).to_numpy() for k in columns}
    out["depth"] = table.column("depth").combine_chunks().flatten().to_numpy().reshape(-1, h, w)
    return out


def run(cfg: PGDatasetConfig) -> tuple[dict, str]:
    card = build_pg_dataset(cfg)
    probes = f" (and {card['probes']} failed probes)" if cfg.probes else ""
    return card, (f"dataset pg: {card['rows'] - card['probes']} steps{probes} from {card['episodes_read']} episodes "
                  f"-> {cfg.out}; "
                  f"{card['episodes_per_second']:.0f} episodes/s")
