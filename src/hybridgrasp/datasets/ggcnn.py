"""``hybridgrasp dataset ggcnn``: a GGCNN training set (Parquet) from the successful grasps in MCAP logs."""

from __future__ import annotations

import hashlib
import math
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tyro.conf import Positional

from hybridgrasp.config import Validated, require_int, to_jsonable
from hybridgrasp.datasets.parquet import ShardWriter, logged_episodes, sources_of, write_card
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
class GGCNNDatasetConfig(Validated):
    """Build a GGCNN training set from the successful grasps in MCAP logs."""

    logs: Positional[tuple[Path, ...]]
    """MCAP logs (e.g. heuristic rollouts from `hybridgrasp collect`)."""
    out: Path = Path("runs/ggcnn-data")
    """Output directory: train-*.parquet, val-*.parquet and dataset.json."""
    val_fraction: float = 0.2
    """Fraction of episodes held out for validation (paper: 80/20)."""
    max_successes: int = 7000
    """Use at most this many successful grasps, in log order (paper: 7000)."""
    footprint_fraction: float = 1 / 3
    """Length of the positive quality footprint along the closing line, as a fraction of the jaw span
    (Morrison et al.: the centre third); across it, the pad width."""
    rows_per_file: int = 512
    """Rows per Parquet file; each file is written and closed on its own."""
    progress: bool = True
    """Show a progress bar on stderr."""
    json: bool = False
    """Print the figures as one JSON object on stdout."""

    def validate(self) -> None:
        if not self.logs:
            raise ValueError("logs must name at least one MCAP file")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in [0, 1), got {self.val_fraction}")
        require_int("max_successes", self.max_successes, 1)
        if not 0.0 < self.footprint_fraction <= 1.0:
            raise ValueError(f"footprint_fraction must be in (0, 1], got {self.footprint_fraction}")
        require_int("rows_per_file", self.rows_per_file, 1)


def _camera_for(env: dict):
    from hybridgrasp.sim.config import sim_config_from_dict
    from hybridgrasp.sim.world import make_camera

    config = sim_config_from_dict(env)
    return make_camera(config), config.gripper


def build_ggcnn_dataset(cfg: GGCNNDatasetConfig) -> dict:
    """Write the Parquet files and dataset.json; returns the dataset card."""
    start = time.perf_counter()
    cfg.out.mkdir(parents=True, exist_ok=True)
    sources = sources_of(cfg.logs)
    shards = {k: ShardWriter(cfg.out, k, cfg.rows_per_file) for k in ("train", "val")}
    counts: dict[str, Counter] = {"train": Counter(), "val": Counter()}
    shape, episodes, taken = None, 0, 0
    for source, episode in logged_episodes(sources, cfg.progress, "dataset ggcnn"):
        if taken >= cfg.max_successes:
            break  # the rest of the logs would be read for nothing
        episodes += 1
        split = "val" if in_validation(episode.seed, cfg.val_fraction) else "train"
        camera, gripper = _camera_for(episode.env)
        for step in episode.steps:
            if not step.success or taken >= cfg.max_successes:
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
            shards[split].append({"source": Path(source["path"]).name, "episode": episode.episode,
                                    "step": step.step, "object": step.object_name or "", "u": g.u, "v": g.v,
                                    "angle": g.angle, "image_height": shape[0], "image_width": shape[1],
                                    "depth": step.depth.reshape(-1), **{k: maps[k].reshape(-1) for k in MAPS}})
            counts[split][step.object_name or ""] += 1
            taken += 1
    if taken == 0:
        raise UserError(f"the logs hold no successful grasps ({episodes} episodes read): nothing to learn from")
    for shard in shards.values():
        shard.close()
    card = {"kind": "ggcnn", "schema_version": SCHEMA_VERSION, "sources": sources, "episodes_read": episodes,
            "successes": taken, "image_size": list(shape), "split": {k: sum(v.values()) for k, v in counts.items()},
            "files": {k: s.files for k, s in shards.items()},
            "per_object": {k: dict(sorted(v.items())) for k, v in counts.items()},
            "columns": COLUMNS,
            "config": to_jsonable(cfg)}
    return write_card(cfg.out, card, start)


def run(cfg: GGCNNDatasetConfig) -> tuple[dict, str]:
    card = build_ggcnn_dataset(cfg)
    text = (f"dataset ggcnn: {card['successes']} successes from {card['episodes_read']} episodes -> {cfg.out} "
            f"(train {card['split']['train']}, val {card['split']['val']}); "
            f"{card['episodes_per_second']:.0f} episodes/s")
    return card, text
