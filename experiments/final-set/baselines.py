"""The paper's learners and the actor-critic for the headline tables: training runs of what `hybridgrasp reproduce
--scale paper --recipe clutter --sim.scene.layout pile --objects random-train` trains once.

One log of 1200 heuristic rounds in random-train piles of 5 (the paper's protocol: every method learns from the
heuristic's grasps), collected once (seed 0); then, per training seed s, GGCNN (15 epochs, seed s), H-PG (the
clutter recipe: 500 offline iterations on the log, 150 online, seed s + 1), Vanilla-PG (branched from H-PG's
first phase) and the hybrid actor-critic (`train hac --recipe clutter` on the same log's rows, seed s). Run s = 0
is reproduce's own run (the same seeds). Each stage is resumable and skipped once done, so the lanes may run side
by side on separate cores and be rerun after an interruption:

    python experiments/final-set/baselines.py collect                 # both cores, about 18 min
    python experiments/final-set/baselines.py ggcnn --seeds 0 1 2     # one core each lane, from here on
    python experiments/final-set/baselines.py hpg --seeds 0 1 2
    python experiments/final-set/baselines.py vpg --seeds 0
    python experiments/final-set/baselines.py hac --seeds 0

then `bash experiments/final-set/learner.sh ggcnn-s0 runs/base/ggcnn-s0 ggcnn` and so on for the final seeds.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from hybridgrasp.collect.stage import CollectConfig, collect
from hybridgrasp.datasets.ggcnn import GGCNNDatasetConfig, build_ggcnn_dataset
from hybridgrasp.datasets.pg import PGDatasetConfig, build_pg_dataset
from hybridgrasp.evaluate.reproduce import ReproduceConfig, run_stage
from hybridgrasp.sim import SceneConfig, SimConfig
from hybridgrasp.train.ggcnn import TrainGGCNNConfig, train_ggcnn
from hybridgrasp.train.hac import RECIPES as HAC_RECIPES
from hybridgrasp.train.hac import TrainHACConfig, train_hac
from hybridgrasp.train.hpg import train_pg
from hybridgrasp.train.recipes import RECIPES, TrainHPGConfig, TrainVPGConfig

OBJECTS = "random-train"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("lane", choices=("collect", "ggcnn", "hpg", "vpg", "hac"))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--out", type=Path, default=Path("runs/base"))
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    base = ReproduceConfig(scale="paper", recipe="clutter", objects=OBJECTS, out=args.out,
                           sim=SimConfig(scene=SceneConfig(layout="pile")))
    sizes, sim, out = base.sizes(), base.resolved_sim(), args.out
    out.mkdir(parents=True, exist_ok=True)
    log = out / "heuristic.mcap"
    if args.lane == "collect":
        run_stage(out, "collect", lambda: collect(CollectConfig(
            out=log, policy="heuristic", episodes=sizes.collect_episodes, objects=OBJECTS, seed=0,
            workers=max(args.workers, 2), resume=log.exists(), sim=sim)))
        run_stage(out, "dataset", lambda: build_ggcnn_dataset(GGCNNDatasetConfig(
            logs=(log,), out=out / "ggcnn-data", max_successes=sizes.max_successes)))
        run_stage(out, "pg-data", lambda: build_pg_dataset(PGDatasetConfig(logs=(log,), out=out / "pg-data")))
        return
    for s in args.seeds:
        run = out / f"{args.lane}-s{s}"
        if args.lane == "ggcnn":
            config = TrainGGCNNConfig(data=out / "ggcnn-data", out=run, epochs=sizes.ggcnn_epochs, seed=s,
                                      resume=run.exists(), threads=args.threads)
            run_stage(out, run.name, lambda config=config: train_ggcnn(config))
            continue
        if args.lane == "hac":
            config = HAC_RECIPES["clutter"].applied(
                TrainHACConfig, batches=(str(out / "pg-data"),), out=run, objects=OBJECTS, seed=s,
                workers=args.workers, resume=run.exists(), sim=sim, threads=args.threads)
            run_stage(out, run.name, lambda config=config: train_hac(config))
            continue
        settings = {"out": run, **sizes.training_settings(), "objects": OBJECTS, "workers": args.workers,
                    "seed": s + 1, "resume": run.exists(), "sim": sim, "threads": args.threads}
        if args.lane == "hpg":
            settings |= {"pretrain_batches": str(out / "pg-data"), **sizes.pretrain_settings()}
            config = RECIPES["clutter"].applied(TrainHPGConfig, **settings)
        else:
            config = RECIPES["clutter"].applied(TrainVPGConfig, branch_from=out / f"hpg-s{s}", **settings)
        run_stage(out, run.name, lambda config=config: train_pg(config, args.lane))


if __name__ == "__main__":
    main()
