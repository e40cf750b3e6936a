"""``hybridgrasp dataset ggcnn``: a GGCNN training set (Parquet) from the successful grasps in MCAP logs."""

from __future__ import annotations

import hashlib
import math
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hybridgrasp import storage
from hybridgrasp.config import require_int, to_jsonable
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
from hybridgrasp.sim.jaws import Footprint

SCHEMA_VERSION = 1
MAPS = ("quality", "cos2", "sin2", "gripper_width")
COLUMNS = ["source", "episode", "step", "object", "u", "v", "angle", "image_height", "image_width", "depth", *MAPS]


def footprint_maps(shape: tuple[int, int], u: int, v: int, angle: float, footprint: Footprint,
                   width_value: float = 1.0) -> dict[str, np.ndarray]:
    """GGCNN target maps for one grasp: quality 1 on the jaw footprint (a rectangle oriented by phi), and
    cos 2phi, sin 2phi and the (normalised) gripper width on it; zero elsewhere."""
    on = footprint.mask(shape, u, v, angle).astype(np.float32)
    return {"quality": on, "cos2": on * math.cos(2 * angle), "sin2": on * math.sin(2 * angle),
            "gripper_width": on * width_value}


def in_validation(scene_seed: int, fraction: float) -> bool:
    """The 80/20 (or other) split by episode, decided by the episode's scene seed alone: the same answer in
    every run and on every machine, and one scene recorded in two logs never lands in both splits."""
    digest = hashlib.sha256(f"hybridgrasp-split:{scene_seed}".encode()).digest()
    return int.from_bytes(digest[:8], "big") / 2**64 < fraction


@dataclass(frozen=True)
class GGCNNDatasetConfig(FromLogs):
    """Build a GGCNN training set from the successful grasps in MCAP logs."""

    out: Path = Path("runs/ggcnn-data")
    """Output directory: train-*.parquet, val-*.parquet and dataset.json."""
    val_fraction: float = 0.2
    """Fraction of episodes held out for validation (paper: 80/20)."""
    max_successes: int = 7000
    """Use at most this many successful grasps, in log order (paper: 7000); the command says when it stopped
    there, and the card records it (``stopped_at_max_successes``)."""
    footprint_fraction: float = 1 / 3
    """Length of the positive quality footprint along the closing line, as a fraction of the jaw span
    (Morrison et al.: the centre third); across it, the pad width."""

    def validate(self) -> None:
        super().validate()
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in [0, 1), got {self.val_fraction}")
        require_int("max_successes", self.max_successes, 1)
        if not 0.0 < self.footprint_fraction <= 1.0:
            raise ValueError(f"footprint_fraction must be in (0, 1], got {self.footprint_fraction}")


def _camera_for(env: dict):
    from hybridgrasp.sim.config import sim_config_from_dict
    from hybridgrasp.sim.world import make_camera

    config = sim_config_from_dict(env)
    return make_camera(config), config.gripper


def build_ggcnn_dataset(cfg: GGCNNDatasetConfig) -> dict:
    """Write the Parquet files and dataset.json into --out (refused where it holds a dataset, unless --overwrite:
    ``new_dataset``); returns the dataset card."""
    with new_dataset(cfg.out, cfg.overwrite) as out:
        return _build_ggcnn_dataset(cfg, out)


def _build_ggcnn_dataset(cfg: GGCNNDatasetConfig, out: Path) -> dict:
    """Write the Parquet files and dataset.json; returns the dataset card."""
    start = time.perf_counter()
    sources, seen = sources_of(cfg.logs), {}
    shards = {k: ShardWriter(out, k, cfg.rows_per_file) for k in ("train", "val")}
    counts: dict[str, Counter] = {"train": Counter(), "val": Counter()}
    shape, episodes, taken, capped, relabelled = None, 0, 0, False, 0
    for source, episode in logged_episodes(sources, cfg.progress, "dataset ggcnn", seen, cfg.max_episodes,
                                              cfg.probe_labels):
        if taken >= cfg.max_successes:
            capped = True
            break  # the rest of the logs would be read for nothing
        episodes += 1
        split = "val" if in_validation(episode.seed, cfg.val_fraction) else "train"
        camera, gripper = _camera_for(episode.env)
        for step in episode.steps:
            if not step.success:
                continue
            if taken >= cfg.max_successes:
                capped = True
                continue
            if step.depth is None:
                raise UserError(f"{source['path']} episode {episode.episode} has no depth image")
            if shape is None:
                shape = step.depth.shape
            elif step.depth.shape != shape:
                raise UserError(f"{source['path']} episode {episode.episode}: depth image is {step.depth.shape}, "
                                f"but earlier ones are {shape}; build one dataset per image size")
            g = step.grasp
            footprint = Footprint.of_jaws(camera, gripper, float(step.depth[g.v, g.u]), cfg.footprint_fraction)
            maps = footprint_maps(shape, g.u, g.v, g.angle, footprint)
            shards[split].append({"source": storage.name(source["path"]), "episode": episode.episode,
                                    "step": step.step, "object": step.object_name or "", "u": g.u, "v": g.v,
                                    "angle": g.angle, "image_height": shape[0], "image_width": shape[1],
                                    "depth": step.depth.reshape(-1), **{k: maps[k].reshape(-1) for k in MAPS}})
            counts[split][step.object_name or ""] += 1
            taken += 1
            relabelled += step.source == "probe"
    if taken == 0:
        raise UserError(f"the logs hold no successful grasps ({episodes} episodes read): nothing to learn from")
    for shard in shards.values():
        shard.close()
    card = {"kind": "ggcnn", "schema_version": SCHEMA_VERSION, "sources": sources, "episodes_read": episodes,
            "probe_labelled": relabelled if cfg.probe_labels else None,
            "successes": taken, "stopped_at_max_successes": capped, "image_size": list(shape),
            "split": {k: sum(v.values()) for k, v in counts.items()},
            "files": {k: s.files for k, s in shards.items()},
            "per_object": {k: dict(sorted(v.items())) for k, v in counts.items()},
            "columns": COLUMNS,
            "config": to_jsonable(cfg)}
    return write_card(out, card, start, seen)


@dataclass(frozen=True)
class SparseTargets:
    """GGCNN's four target maps of N rows, kept as the pixels where any map is non-zero (one grasp's jaw
    footprint, ~60 of the 16 384 pixels at 128 px): about 1/200 of the dense maps' memory. Indexing gives the
    rows back dense, value for value."""

    shape: tuple[int, int]
    """(H, W) of each map."""
    offsets: np.ndarray
    """(N + 1,) int64: row i's pixels are ``pixels[offsets[i]:offsets[i + 1]]``."""
    pixels: np.ndarray
    """(M,) int32 flat pixel indices."""
    values: np.ndarray
    """(M, 4) float32: the maps' values at those pixels."""

    @classmethod
    def from_dense(cls, dense: np.ndarray) -> SparseTargets:
        n, c, h, w = dense.shape
        flat = dense.reshape(n, c, h * w)
        nonzero = (flat != 0).any(axis=1)
        rows, pixels = np.nonzero(nonzero)
        offsets = np.concatenate([[0], np.cumsum(nonzero.sum(axis=1))]).astype(np.int64)
        return cls((h, w), offsets, pixels.astype(np.int32), flat[rows, :, pixels].astype(np.float32))

    @classmethod
    def concatenate(cls, parts: list[SparseTargets]) -> SparseTargets:
        shapes = {p.shape for p in parts}
        if len(shapes) != 1:
            raise UserError(f"the dataset's files hold maps of different sizes: {sorted(shapes)}")
        ends = np.cumsum([0] + [p.offsets[-1] for p in parts[:-1]])
        offsets = np.concatenate([[0]] + [p.offsets[1:] + e for p, e in zip(parts, ends, strict=True)])
        return cls(parts[0].shape, offsets.astype(np.int64), np.concatenate([p.pixels for p in parts]),
                   np.concatenate([p.values for p in parts]))

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def __getitem__(self, idx) -> np.ndarray:
        """(len(idx), 4, H, W) float32: the dense maps of rows ``idx``."""
        idx = np.atleast_1d(np.asarray(idx))
        h, w = self.shape
        out = np.zeros((len(idx), 4, h * w), np.float32)
        starts, counts = self.offsets[idx], self.offsets[idx + 1] - self.offsets[idx]
        row = np.repeat(np.arange(len(idx)), counts)
        take = np.repeat(starts - (np.cumsum(counts) - counts), counts) + np.arange(counts.sum())
        out[row, :, self.pixels[take]] = self.values[take]
        return out.reshape(len(idx), 4, h, w)


def read_ggcnn_split(data: Path, split: str) -> tuple[np.ndarray, SparseTargets]:
    """Depth (N, H, W) and targets (N rows of 4 maps, H x W, kept sparse) of one split, from every
    ``<split>-*.parquet`` file."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = listed_files(data, f"{split}-*.parquet")
    if not files:
        return np.zeros((0, 1, 1), np.float32), SparseTargets.from_dense(np.zeros((0, 4, 1, 1), np.float32))
    depth, targets = [], []
    for f in files:
        try:
            table = pq.read_table(f, columns=["image_height", "image_width", "depth", *MAPS])
            h, w = table.column("image_height")[0].as_py(), table.column("image_width")[0].as_py()

            def column(name: str, table=table, h=h, w=w) -> np.ndarray:
                return table.column(name).combine_chunks().flatten().to_numpy().reshape(-1, h, w)

            depth.append(column("depth").astype(np.float32))
            targets.append(SparseTargets.from_dense(np.stack([column(k) for k in MAPS], axis=1)))
        except (OSError, KeyError, IndexError, ValueError, pa.ArrowException) as exc:
            raise UserError(f"{f} is not a GGCNN dataset file ({str(exc).splitlines()[0]}): build it with "
                            "`dataset ggcnn`") from None
    return np.concatenate(depth), SparseTargets.concatenate(targets)


def run(cfg: GGCNNDatasetConfig) -> tuple[dict, str]:
    card = build_ggcnn_dataset(cfg)
    text = (f"dataset ggcnn: {card['successes']} successes from {card['episodes_read']} episodes -> {cfg.out} "
            f"(train {card['split']['train']}, val {card['split']['val']}); "
            f"{card['episodes_per_second']:.0f} episodes/s")
    if card["stopped_at_max_successes"]:
        text += (f"\n  stopped at --max-successes {cfg.max_successes}: the rest of the logs was not used "
                 "(raise it to use them)")
    return card, text + probe_label_text(card)
