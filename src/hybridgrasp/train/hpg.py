"""Hybrid Policy Gradient (the paper's sections 3-4) and its Vanilla-PG baseline, top to bottom.

- the schedules (section 3) are ``train.schedule``; the batch, its advantages and the update (Eqs. 4-7) are
  ``train.objective``; the network and the sampling policy ``policies.hpg``; the run machinery ``train.run``;
- here: the two phases (section 4.2: all weights learn, then the encoder freezes and only the heads learn) and
  the loop (collect, or read the logged first phase; update; evaluate; checkpoint).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from hybridgrasp.config import to_jsonable
from hybridgrasp.errors import UserError
from hybridgrasp.policies.base import PlannerSettings
from hybridgrasp.policies.hpg import HybridActor
from hybridgrasp.train.curves import write_eval_curve
from hybridgrasp.train.objective import AngleTerm, Batch, JawFootprint, advantages, episode_returns, pg_step
from hybridgrasp.train.recipes import PGConfig, TrainHPGConfig
from hybridgrasp.train.run import (
    STATE,
    RunDir,
    SegmentLogs,
    evaluate_greedy,
    run_loop,
    training_stream,
)
from hybridgrasp.train.schedule import (
    FIRST_PHASE,
    FROZEN,
    branch_may_change,
    branched_schedule,
    discount,
    epsilon,
    phase_of,
    resume_may_change,
    sigma,
    sized_first_phase,
    switch_iteration,
)

# The two phases -----------------------------------------------------------------------------------------

def freeze_encoder(model: HybridActor) -> None:
    """Section 4.2: after the switch only the two actor heads learn."""
    for p in model.encoder.parameters():
        p.requires_grad_(False)
        p.grad = None  # a stale gradient would let Adam keep moving it


def second_phase(cfg: TrainHPGConfig, model: HybridActor, optimizer: torch.optim.Optimizer) -> None:
    """H-PG from the switch on (also when resuming past it): the encoder frozen, the heads at --frozen-lr."""
    freeze_encoder(model)
    for group in optimizer.param_groups:
        group["lr"] = cfg.lr if cfg.frozen_lr is None else cfg.frozen_lr


def offline_batches(cfg: TrainHPGConfig, directory: Path):
    """The logged first phase: `dataset pg` rows, --pretrain-batch at a time, each pass over them in its own
    seeded order, so that a batch is a function of the iteration alone (resumable); and how many rows."""
    from hybridgrasp.datasets.pg import read_pg_rows

    rows = read_pg_rows(directory, ("pixel", "angle", "reward", "episode", "source", "step"))
    rows["returns"] = episode_returns(rows["source"], rows["episode"], rows["step"], rows["reward"], cfg.gamma)
    size = cfg.pretrain_batch or cfg.batch
    h, w = rows["depth"].shape[1:]
    image = cfg.sim.scene.image_size
    if (h, w) != (image, image):
        raise UserError(f"{directory} holds {h}x{w} depth images, but the simulator renders {image}x{image}")
    n = len(rows["depth"])

    def batch(iteration: int) -> Batch:
        pos = np.arange(size) + iteration * size
        orders = {p: np.random.default_rng([cfg.seed, int(p)]).permutation(n) for p in np.unique(pos // n)}
        idx = np.array([orders[q][r] for q, r in zip(pos // n, pos % n, strict=True)])
        return Batch(*(rows[k][idx] for k in ("depth", "pixel", "angle", "reward", "episode", "returns")))

    return batch, n


# The loop -----------------------------------------------------------------------------------------------

class Trainer:
    """One ``train hpg|vpg`` run: the network, its optimizer, the run directory and the rollouts."""

    def __init__(self, cfg: PGConfig, algo: str) -> None:
        from hybridgrasp.policies.hpg import ARCHITECTURE
        from hybridgrasp.sim.world import check_robot, make_camera

        check_robot(cfg.sim)
        if (branched := branched_schedule(cfg)) != cfg:
            print(f"train {algo}: {cfg.branch_from}'s first phase was lengthened: going on with its schedule, "
                  f"--iterations {branched.iterations} --explore-fraction {branched.explore_fraction!r}",
                  file=sys.stderr)
            cfg = branched
        source = getattr(cfg, "pretrain_batches", None)
        self.offline, rows = (None, 0) if source is None else offline_batches(cfg, source)
        if (sized := sized_first_phase(cfg, rows)) != cfg:
            print(f"train {algo}: the first phase runs {switch_iteration(sized)} iterations, about "
                  f"{cfg.first_phase_passes:g} passes over {rows} rows (--first-phase-passes), then "
                  f"{sized.iterations - switch_iteration(sized)} online", file=sys.stderr)
            cfg = sized
        self.cfg, self.algo, self.switch = cfg, algo, switch_iteration(cfg)
        torch.manual_seed(cfg.seed)
        self.model = HybridActor(upsample=cfg.upsample, angle=cfg.angle)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=cfg.lr)
        self.run = RunDir(cfg, algo, "iteration", resume_may_change(cfg))
        self.meta = {"architecture": ARCHITECTURE, "algo": algo, "hidden": 64, "sigma": cfg.sigma_end,
                     "upsample": cfg.upsample, "angle": cfg.angle}
        footprint = JawFootprint(make_camera(cfg.sim), cfg.sim.gripper) if cfg.angle_target == "footprint" else None
        self.angle_term = AngleTerm(cfg.angle_step, footprint)
        self.logs = SegmentLogs(cfg.out, cfg.sim, {"config": json.dumps(to_jsonable(cfg)), "command": f"train {algo}"})
        self.stream = None
        self.pending: list[tuple[int, Batch]] = []
        """--trust-kl: the online batches since the last checkpoint (their segment is still being written)."""

    def start(self) -> int:
        """The first iteration to run: 0, the last checkpoint's when resuming, the switch when branching."""
        start = self.run.start(self.model, self.optimizer)
        if start is None and self.cfg.branch_from is not None:
            source = self.cfg.branch_from / FIRST_PHASE
            if not (source / STATE).is_file():
                raise UserError(f"cannot branch from {self.cfg.branch_from}: it has no {FIRST_PHASE}/ checkpoint "
                                "(a run keeps one when it reaches its switch)")
            start = self.run.branch(source, self.model, self.optimizer, branch_may_change(self.cfg))
        start = start or 0
        kept = self.cfg.out / FIRST_PHASE / STATE
        at = json.loads(kept.read_text())["iteration"] if kept.is_file() else self.switch
        if self.switch is not None and at != self.switch:  # a lengthened first phase: the one kept at the old switch
            kept.parent.rename(kept.parent.with_name(f"{FIRST_PHASE}-{at}"))
        self.run.prepare()
        if not self.run.checkpointed:  # a new or branched run: resumable before its first interval
            self.run.checkpoint(self.model, self.optimizer, start, self.meta)
        if self.switch is not None and start >= self.switch:
            second_phase(self.cfg, self.model, self.optimizer)
        self.stream = training_stream(self.cfg.rerun, self.algo, self.cfg.out, "iteration")
        return start

    def batch(self, runner, it: int) -> Batch:
        """Iteration ``it``'s grasps: the logged first phase, or collected with the current policy (and logged)."""
        if self.offline is not None and it < self.switch:
            return self.offline(it)
        weights = runner.publish(self.model.state_dict(), it)
        settings = PlannerSettings(epsilon=epsilon(self.cfg, it), sigma=sigma(self.cfg, it), weights=weights)
        episodes = list(runner.run(list(range(it * self.cfg.batch, (it + 1) * self.cfg.batch)), settings))
        self.logs.write(episodes, planner=self.algo, checkpoint=str(self.cfg.out), iteration=it)
        return Batch.of(episodes)

    def evaluate(self, runner, it: int) -> dict:
        """The greedy policy after iteration ``it`` on the fixed evaluation scenes (logged too): success, and in
        clutter DR."""
        return evaluate_greedy(runner, self.model.state_dict(), it, self.cfg.eval_episodes, self.cfg.eval_seed,
                               self.logs, f"{self.algo}-eval", self.cfg.out, self.stream)

    def iteration(self, runner, it: int) -> dict:
        cfg = self.cfg
        if it == self.switch:
            second_phase(cfg, self.model, self.optimizer)
        phase = phase_of(cfg, it)
        batch = self.batch(runner, it)
        if phase == FROZEN and getattr(cfg, "trust_kl", None) is not None:
            # the heads held: the rounds kept for one step at the end
            self.pending.append((it, batch))
            stats = self.trust_step(it) if it + 1 == cfg.iterations else {}
        else:
            stats = pg_step(self.model, self.optimizer, batch, phase, sigma(cfg, it), self.angle_term,
                            discount(cfg, phase), getattr(cfg, "baseline", "batch"))
        row = {"iteration": it, "phase": phase, "epsilon": epsilon(cfg, it), "sigma": sigma(cfg, it),
               "train_success": float(batch.reward.mean()), **stats, "eval_success": None}
        if (it + 1) % cfg.eval_every == 0 or it + 1 == cfg.iterations:
            row.update(self.evaluate(runner, it))
        self.stream.scalars(it, row)
        self.run.append(row)
        return row

    def trust_step(self, it: int) -> dict:
        """--trust-kl: the position head moved once along the mean gradient of Eq. 5 over every online batch (those
        logged in closed segments, read back, and those since the last checkpoint, still held: a resumed run
        collects those again), at the held heads; the step's figures for the metrics row."""
        from hybridgrasp.train import trust

        cfg = self.cfg
        first = self.pending[0][0]
        batches = trust.logged_batches(cfg.out, self.algo, self.switch, first) + self.pending
        gamma, baseline = discount(cfg, FROZEN), cfg.baseline
        gradients = [trust.batch_gradients(self.model, b, {"a": advantages(b, FROZEN, gamma, baseline)},
                                           sigma(cfg, i), self.angle_term)["a", trust.HEAD] for i, b in batches]
        stats = trust.kl_step(self.model, trust.kl_states([b.depth for _, b in batches]),
                              np.mean(gradients, axis=0), cfg.trust_kl)
        return {f"trust_{k}": v for k, v in {**stats, "batches": len(batches),
                                              "attempts": int(sum(len(b.reward) for _, b in batches))}.items()}

    def checkpoint_after(self, it: int, end: int) -> None:
        """Checkpoint every --checkpoint-every iterations, at the end and at the switch (kept for branches)."""
        at_switch = self.switch is not None and it + 1 == self.switch < self.cfg.iterations
        if (it + 1) % self.cfg.checkpoint_every == 0 or it + 1 == end or at_switch:
            self.logs.close()
            self.run.checkpoint(self.model, self.optimizer, it + 1, self.meta)
            self.pending = []  # logged in a closed segment now
            if at_switch:
                self.run.keep(FIRST_PHASE)
            if it + 1 < end:
                self.logs.open(it + 1)


def train_pg(cfg: PGConfig, algo: str) -> dict:
    """Train H-PG (``algo`` "hpg", a TrainHPGConfig) or Vanilla-PG ("vpg"); the run's figures."""
    from hybridgrasp.collect.rollout import RolloutSpec
    from hybridgrasp.sim.objects import load_object_set

    load_object_set(cfg.objects)
    trainer, t0 = Trainer(cfg, algo), time.perf_counter()
    cfg = trainer.cfg  # its first phase sized to its rows, or a sized one branched from (--first-phase-passes)
    spec = RolloutSpec("hpg-explore", cfg.objects, cfg.sim, cfg.seed, checkpoint=cfg.out)
    run_loop(trainer, spec, cfg, cfg.iterations, f"train {algo}")
    rows = trainer.run.metrics()
    write_eval_curve(cfg.out, rows)
    evals = [r for r in rows if r["eval_success"] is not None]
    done = rows[-1]["iteration"] + 1 if rows else 0
    return {"out": str(cfg.out), "algo": algo, "recipe": cfg.recipe, "iterations": cfg.iterations, "done": done,
            "seconds": time.perf_counter() - t0, "final_eval_success": evals[-1]["eval_success"] if evals else None,
            "switch_iteration": trainer.switch, "eval_seed": cfg.eval_seed, "train_seed": cfg.seed}


def _text(result: dict) -> str:
    final = result["final_eval_success"]
    stopped = "" if result["done"] == result["iterations"] else f"{result['done']} of "
    return (f"train {result['algo']} ({result['recipe']} recipe): {stopped}{result['iterations']} iterations -> "
            f"{result['out']} in {result['seconds']:.0f} s; last evaluation success "
            f"{'-' if final is None else f'{final:.1%}'}")


def run_hpg(cfg: TrainHPGConfig) -> tuple[dict, str]:
    result = train_pg(cfg, "hpg")
    return result, _text(result)


def run_vpg(cfg: PGConfig) -> tuple[dict, str]:
    result = train_pg(cfg, "vpg")
    return result, _text(result)
