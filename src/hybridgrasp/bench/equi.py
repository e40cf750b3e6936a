"""``hybridgrasp bench equi``: the equivariant learner's speed on this machine: own grasps of online training per
second (simulation, planning and the update included, evaluation rounds excluded) and planned images per second
of the exported planner (q1's map, q2's angle map and the grasp)."""

from __future__ import annotations

import statistics
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from hybridgrasp.config import Validated, require_int
from hybridgrasp.policies.equi import EquiNetConfig


@dataclass(frozen=True)
class BenchEquiConfig(Validated):
    """Time online training (a fresh run of --grasps each repeat) and greedy planning; medians of the repeats."""

    grasps: int = 100
    """Own grasps per timed training run (the first 20 learn nothing yet: ``train equi --train-after``)."""
    images: int = 20
    """Pile images planned per inference timing."""
    repeats: int = 3
    """Timed runs of each; the median is reported."""
    threads: int = 0
    """torch intra-op threads (0: torch's default, one per core)."""
    net: EquiNetConfig = field(default_factory=EquiNetConfig)
    """The networks to time (default: the shipped learner's)."""
    json: bool = False
    """Print the figures as one JSON object on stdout."""

    def validate(self) -> None:
        for name in ("grasps", "images", "repeats"):
            require_int(name, getattr(self, name), 1)
        require_int("threads", self.threads, 0, 256)
        self.net.validate()


def _inference(cfg: BenchEquiConfig) -> list[float]:
    import numpy as np
    import torch

    from hybridgrasp.policies.base import PlannerContext
    from hybridgrasp.policies.equi import EquiModel, EquiPlanner
    from hybridgrasp.sim import GraspEnv, SceneConfig, SimConfig

    env = GraspEnv("random-test", SimConfig(scene=SceneConfig(layout="pile")))
    images = [env.reset(seed=i)[0] for i in range(cfg.images)]
    env.close()
    torch.manual_seed(0)
    planner = EquiPlanner(PlannerContext(env.camera, env.config.gripper), model=EquiModel(cfg.net).export())
    planner.plan(images[0], np.random.default_rng(0))  # warm-up
    out = []
    for _ in range(cfg.repeats):
        start = time.perf_counter()
        for depth in images:
            planner.plan(depth, np.random.default_rng(0))
        out.append(cfg.images / (time.perf_counter() - start))
    return out


def bench_equi(cfg: BenchEquiConfig) -> dict:
    import torch

    from hybridgrasp.train.equi import recipe_config, train_equi

    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    per_second = []
    for repeat in range(cfg.repeats):
        with tempfile.TemporaryDirectory(prefix="hybridgrasp-bench-equi-") as tmp:
            result = train_equi(recipe_config(out=Path(tmp) / "run", grasps=cfg.grasps, seed=repeat, net=cfg.net,
                                              progress=False, threads=cfg.threads or None))
        per_second.append(result["grasps"] / result["train_seconds"])
    median = statistics.median(per_second)
    images = _inference(cfg)
    return {"benchmark": "equi", "threads": torch.get_num_threads(), "grasps": cfg.grasps, "repeats": cfg.repeats,
            "train_grasps_per_second": median, "train_runs_grasps_per_second": per_second,
            "minutes_for_1500_grasps": 1500 / median / 60, "inference_images_per_second": statistics.median(images),
            "inference_runs_images_per_second": images}


def run(cfg: BenchEquiConfig) -> tuple[dict, str]:
    r = bench_equi(cfg)
    text = (f"bench equi: {r['threads']} threads, median of {r['repeats']}\n"
            f"  online training: {r['train_grasps_per_second']:.2f} grasps/s over {r['grasps']} grasps "
            f"(simulation included): 1500 grasps in {r['minutes_for_1500_grasps']:.1f} min\n"
            f"  greedy planning: {r['inference_images_per_second']:.1f} images/s")
    return r, text
