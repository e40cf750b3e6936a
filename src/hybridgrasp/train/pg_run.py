"""The online training loop of ``train hpg|vpg``: collect, record, update, evaluate, checkpoint, resume."""

from __future__ import annotations

import csv
import json
import os
import shutil
import time
from pathlib import Path

import numpy as np

from hybridgrasp.config import to_jsonable, write_config
from hybridgrasp.errors import UserError
from hybridgrasp.train.common import check_same_settings
from hybridgrasp.train.pg import TrainPGConfig, epsilon, offline_batch, sigma, switch_iteration
from hybridgrasp.train.pg_update import (
    FROZEN,
    PRETRAIN,
    AngleTerm,
    Batch,
    JawFootprint,
    augment,
    freeze_encoder,
    pg_step,
)

LIVE = "live"
FIRST_PHASE = "first-phase"


def phase_of(algo: str, cfg: TrainPGConfig, iteration: int) -> str:
    return FROZEN if algo == "hpg" and iteration >= switch_iteration(cfg) else PRETRAIN


def batch_from_records(records) -> Batch:
    steps = [(r.episode, s) for r in records for s in r.steps]
    return Batch(depth=np.stack([s.depth for _, s in steps]), pixel=np.array([s.grasp.index(s.depth.shape[1])
                                                                               for _, s in steps]),
                 angle=np.array([s.grasp.angle for _, s in steps]), reward=np.array([s.reward for _, s in steps]),
                 episode=np.array([e for e, _ in steps]))


class _Logs:
    """The run's MCAP log, one segment per checkpoint interval, so a kill loses at most one interval."""

    def __init__(self, cfg: TrainPGConfig, algo: str, object_source: str) -> None:
        from hybridgrasp.collect.writer import RunInfo
        from hybridgrasp.sim.world import make_camera

        self.cfg, self.algo = cfg, algo
        self.camera = make_camera(cfg.sim)
        self.run = RunInfo(object_source, algo, str(cfg.out), to_jsonable(cfg.sim))
        self.writer = None

    def segment(self, first_iteration: int) -> Path:
        return self.cfg.out / f"rollouts-{first_iteration:05d}.mcap"

    def open(self, first_iteration: int) -> None:
        from hybridgrasp.collect.writer import LogWriter

        mpp = self.camera.metres_per_pixel(self.camera.position[2])
        g = self.cfg.sim.gripper
        self.writer = LogWriter(self.segment(first_iteration), self.camera, g.max_opening / 2 / mpp,
                                g.finger_width / 2 / mpp, {"config": json.dumps(to_jsonable(self.cfg)),
                                                           "command": f"train {self.algo}"})

    def write(self, records, iteration: int, planner: str) -> None:
        from dataclasses import replace

        run = replace(self.run, planner=planner)
        for record in records:
            self.writer.write(record, run, iteration=iteration)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def _evaluate(runner, cfg: TrainPGConfig, version: int) -> tuple[float, list]:
    records = list(runner.run(list(range(cfg.eval_episodes)),
                              {"greedy": True, "version": version, "seed": cfg.eval_seed, "epsilon": 0.0}))
    trials = [s for r in records for s in r.steps]
    return sum(s.success for s in trials) / len(trials), records


def _curves(run: Path, rows: list[dict]) -> None:
    with open(run / "eval.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["iteration", "eval_success", "train_success", "epsilon", "sigma", "phase", "loss"])
        for r in rows:
            if r.get("eval_success") is not None:
                w.writerow([r["iteration"], r["eval_success"], r["train_success"], r["epsilon"], r["sigma"],
                            r["phase"], r["loss"]])
    from hybridgrasp.train.curves import plot_runs

    plot_runs([run], run / "curve.png")


def _start(cfg: TrainPGConfig, algo: str, model, optimizer) -> int:
    """The first iteration to run: 0, the switch when branching, or the last checkpoint's when resuming
    (dropping what came after it)."""
    from hybridgrasp.policies.checkpoint import load_weights
    from hybridgrasp.train.common import load_training_state, read_metrics, rewrite_metrics

    if cfg.resume and (cfg.out / "state.json").is_file():
        state = load_training_state(cfg.out, optimizer)
        if state.get("algo") != algo:
            raise UserError(f"cannot resume {cfg.out} as {algo}: it is a {state.get('algo')} run")
        check_same_settings(cfg, state.get("config", {}), RESUME_MAY_CHANGE, f"resume {cfg.out}")
        load_weights(cfg.out, model)
        start = int(state["iteration"])
        for seg in cfg.out.glob("rollouts-*.mcap"):
            if int(seg.stem.split("-")[1]) >= start:
                seg.unlink()
        rewrite_metrics(cfg.out, read_metrics(cfg.out, upto=start, key="iteration"))
        return start
    if cfg.out.exists() and any(cfg.out.iterdir()):
        raise UserError(f"{cfg.out} is not empty: pass --resume to continue it, or choose another --out")
    if cfg.branch_from is None:
        return 0
    return _branch(cfg, model, optimizer)


def _branch(cfg: TrainPGConfig, model, optimizer) -> int:
    """Start at RUN's switch from its first-phase checkpoint; its metrics and logs so far become this run's."""
    from hybridgrasp.policies.checkpoint import load_weights
    from hybridgrasp.train.common import STATE, load_training_state, read_metrics, rewrite_metrics

    source = cfg.branch_from / FIRST_PHASE
    if not (source / STATE).is_file():
        raise UserError(f"cannot branch from {cfg.branch_from}: it has no {FIRST_PHASE}/ checkpoint (a run "
                        "keeps one when it reaches its switch)")
    state = load_training_state(source, optimizer)
    check_same_settings(cfg, state.get("config", {}), BRANCH_MAY_CHANGE, f"branch from {cfg.branch_from}")
    load_weights(source, model)
    start = int(state["iteration"])
    cfg.out.mkdir(parents=True, exist_ok=True)
    rewrite_metrics(cfg.out, read_metrics(source, key="iteration"))
    for seg in sorted(cfg.branch_from.glob("rollouts-*.mcap")):
        if int(seg.stem.split("-")[1]) < start:
            shutil.copy2(seg, cfg.out / seg.name)
    return start


def _keep_first_phase(cfg: TrainPGConfig) -> None:
    """Copy the checkpoint at the switch to out/first-phase/, for --branch-from (replaced whole, atomically)."""
    from hybridgrasp.policies.checkpoint import CONFIG, WEIGHTS
    from hybridgrasp.train.common import METRICS, OPTIMIZER, STATE

    tmp, kept = cfg.out / f".{FIRST_PHASE}.tmp", cfg.out / FIRST_PHASE
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    for name in (WEIGHTS, CONFIG, OPTIMIZER, STATE, METRICS):
        shutil.copy2(cfg.out / name, tmp / name)
    shutil.rmtree(kept, ignore_errors=True)
    os.replace(tmp, kept)


RESUME_MAY_CHANGE = ("out", "resume", "branch_from", "stop_after", "workers", "progress", "json", "rerun")
"""Settings a resumed (or branched) run may give anew: none of them changes what the run computes."""
BRANCH_MAY_CHANGE = (*RESUME_MAY_CHANGE, "frozen_lr")
"""A branch may also set --frozen-lr: it acts only after the switch, so the first phase never saw it (and
Vanilla-PG ignores it)."""


def _checkpoint(cfg: TrainPGConfig, algo: str, model, optimizer, iteration: int, meta: dict) -> None:
    from hybridgrasp.policies.checkpoint import save_weights
    from hybridgrasp.train.common import save_training_state

    save_weights(cfg.out, model.state_dict(), {**meta, "iteration": iteration})
    save_training_state(cfg.out, optimizer, {"iteration": iteration, "algo": algo, "config": to_jsonable(cfg)})


def _offline_batches(cfg: TrainPGConfig, directory: Path, size: int):
    """Batches of `dataset pg` rows, `size` at a time, each pass in its own seeded order: (iteration) -> Batch."""
    from hybridgrasp.datasets.pg import read_pg_rows

    rows = read_pg_rows(directory)
    h, w = rows["depth"].shape[1:]
    size_px = cfg.sim.scene.image_size
    if (h, w) != (size_px, size_px):
        raise UserError(f"{directory} holds {h}x{w} depth images, but the simulator renders {size_px}x{size_px}")
    n = len(rows["depth"])

    def batch(iteration: int) -> Batch:
        # Each pass over the rows is its own seeded permutation: a function of the iteration alone (resumable).
        pos = np.arange(size) + iteration * size
        orders = {p: np.random.default_rng([cfg.seed, int(p)]).permutation(n) for p in np.unique(pos // n)}
        idx = np.array([orders[q][r] for q, r in zip(pos // n, pos % n, strict=True)])
        return Batch(*(rows[k][idx] for k in ("depth", "pixel", "angle", "reward", "episode")))

    return batch


def _second_phase(cfg: TrainPGConfig, model, optimizer) -> None:
    """H-PG from the switch on (also when resuming past it): the encoder frozen, the heads at --frozen-lr."""
    freeze_encoder(model)
    for group in optimizer.param_groups:
        group["lr"] = cfg.lr if cfg.frozen_lr is None else cfg.frozen_lr


def train_pg(cfg: TrainPGConfig, algo: str) -> dict:
    import torch
    from tqdm import tqdm

    from hybridgrasp.collect.rollout import EpisodeRunner, RolloutSpec
    from hybridgrasp.policies.checkpoint import save_weights
    from hybridgrasp.policies.hpg import ARCHITECTURE, HybridActor
    from hybridgrasp.sim.objects import load_object_set
    from hybridgrasp.sim.world import check_robot
    from hybridgrasp.train.common import append_metrics, read_metrics

    object_set = load_object_set(cfg.objects)
    check_robot(cfg.sim)
    source = cfg.from_batches if cfg.from_batches is not None else cfg.pretrain_batches
    offline = None if source is None else _offline_batches(cfg, source, offline_batch(cfg))
    torch.manual_seed(cfg.seed)
    model = HybridActor(upsample=cfg.upsample, angle=cfg.angle)
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    start = _start(cfg, algo, model, optimizer)
    cfg.out.mkdir(parents=True, exist_ok=True)
    write_config(cfg, cfg.out / "train_config.json")
    meta = {"architecture": ARCHITECTURE, "algo": algo, "hidden": 64, "sigma": cfg.sigma_end,
            "upsample": cfg.upsample, "angle": cfg.angle}
    if not (cfg.out / "state.json").is_file():  # a new or branched run: resumable before its first interval
        _checkpoint(cfg, algo, model, optimizer, start, meta)
    live = cfg.out / LIVE
    save_weights(live, model.state_dict(), {**meta, "version": start})
    if algo == "hpg" and start >= switch_iteration(cfg):
        _second_phase(cfg, model, optimizer)
    logs = _Logs(cfg, algo, object_set.source)
    angle_term = AngleTerm(cfg.angle_step, cfg.angle_weight, JawFootprint(logs.camera, cfg.sim.gripper)
                           if cfg.angle_target == "footprint" else None)
    spec = RolloutSpec("hpg-explore", cfg.objects, cfg.sim, cfg.seed, checkpoint=live)
    t0 = time.perf_counter()
    stream = None
    if cfg.rerun:
        from hybridgrasp.viz.training import TrainingStream

        stream = TrainingStream(algo, cfg.out / "training.rrd", "iteration")
    with EpisodeRunner(spec, cfg.workers) as runner:
        logs.open(start)
        try:
            end = cfg.iterations if cfg.stop_after is None else min(cfg.iterations, cfg.stop_after)
            for it in tqdm(range(start, end), desc=f"train {algo}", unit="it", initial=start,
                           total=cfg.iterations, disable=not cfg.progress, mininterval=1.0):
                phase = phase_of(algo, cfg, it)
                if algo == "hpg" and it == switch_iteration(cfg):
                    _second_phase(cfg, model, optimizer)
                settings = {"epsilon": epsilon(cfg, it), "sigma": sigma(cfg, it), "version": it}
                if offline is None or (cfg.from_batches is None and it >= switch_iteration(cfg)):
                    records = list(runner.run(list(range(it * cfg.batch, (it + 1) * cfg.batch)), settings))
                    logs.write(records, it, algo)
                    batch = batch_from_records(records)
                else:
                    batch = offline(it)
                if cfg.augment:  # seeded by the iteration alone, so a resumed run draws the same
                    batch = augment(batch, np.random.default_rng([cfg.seed, it, 5]))
                stats = pg_step(model, optimizer, batch, phase, sigma(cfg, it), angle_term)
                save_weights(live, model.state_dict(), {**meta, "version": it + 1})
                row = {"iteration": it, "phase": phase, "epsilon": settings["epsilon"], "sigma": settings["sigma"],
                       "train_success": float(batch.reward.mean()), **stats, "eval_success": None}
                if (it + 1) % cfg.eval_every == 0 or it + 1 == cfg.iterations:
                    row["eval_success"], eval_records = _evaluate(runner, cfg, it + 1)
                    logs.write(eval_records, it, f"{algo}-eval")
                    if stream is not None:
                        first = eval_records[0].steps[0]
                        stream.maps(it, first.depth, first.position_probability, first.angle_map)
                if stream is not None:
                    stream.scalars(it, row)
                append_metrics(cfg.out, row)
                at_switch = it + 1 == switch_iteration(cfg) < cfg.iterations
                if (it + 1) % cfg.checkpoint_every == 0 or it + 1 == end or at_switch:
                    logs.close()
                    _checkpoint(cfg, algo, model, optimizer, it + 1, meta)
                    if at_switch:
                        _keep_first_phase(cfg)
                    if it + 1 < end:
                        logs.open(it + 1)
        finally:
            logs.close()
            if stream is not None:
                stream.close()
    rows = read_metrics(cfg.out, key="iteration")
    _curves(cfg.out, rows)
    evals = [r for r in rows if r["eval_success"] is not None]
    return {"out": str(cfg.out), "algo": algo, "iterations": cfg.iterations, "seconds": time.perf_counter() - t0,
            "final_eval_success": evals[-1]["eval_success"] if evals else None,
            "switch_iteration": switch_iteration(cfg) if algo == "hpg" else None,
            "eval_seed": cfg.eval_seed, "train_seed": cfg.seed}


def _text(result: dict) -> str:
    final = result["final_eval_success"]
    return (f"train {result['algo']}: {result['iterations']} iterations -> {result['out']} in "
            f"{result['seconds']:.0f} s; last evaluation success "
            f"{'-' if final is None else f'{final:.1%}'}")


def run_hpg(cfg: TrainPGConfig) -> tuple[dict, str]:
    result = train_pg(cfg, "hpg")
    return result, _text(result)


def run_vpg(cfg: TrainPGConfig) -> tuple[dict, str]:
    result = train_pg(cfg, "vpg")
    return result, _text(result)
