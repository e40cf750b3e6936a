"""Hybrid Policy Gradient (the paper's sections 3-4) and its Vanilla-PG baseline, top to bottom.

1. Schedules (section 3): heuristic epsilon-greedy exploration decaying over the first 30 % of iterations,
   the angle's sigma with it, and H-PG's switch.
2. A batch of grasps and its advantages: reward-to-go (Eq. 6), then, after the switch, centred on the batch
   mean (Eq. 7).
3. The update (Eqs. 4-5): one REINFORCE step on log pi(p|s) + w log pi(phi|s, p), the angle term read at the
   grasp's pixel (Eq. 4) or over its jaw footprint (our deviation, docs/hpg.md).
4. The two phases (section 4.2): all weights learn, then the encoder freezes and only the heads learn.
5. The loop: collect (or read the logged first phase), update, evaluate, checkpoint.

The network and the sampling policy are ``policies.hpg``; the run machinery is ``train.run``.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from hybridgrasp.config import RUN_OPTIONS, to_jsonable
from hybridgrasp.errors import UserError
from hybridgrasp.logs.records import reward_to_go
from hybridgrasp.policies.base import PlannerSettings
from hybridgrasp.policies.hpg import HybridActor, hybrid_log_prob, normal_log_density, position_log_prob, wrap
from hybridgrasp.policies.nets import preprocess
from hybridgrasp.sim.jaws import Footprint
from hybridgrasp.train.recipes import PGConfig, TrainHPGConfig
from hybridgrasp.train.run import (
    STATE,
    RunDir,
    SegmentLogs,
    evaluate_greedy,
    run_loop,
    training_stream,
    write_eval_curve,
)

PRETRAIN, FROZEN = "reward-to-go", "frozen-centred"
FIRST_PHASE = "first-phase"
RESUME_MAY_CHANGE = ("out", "branch_from", "workers", "backend", "ray_address", "recipe", "first_phase_passes",
                     *RUN_OPTIONS)
"""Settings a resumed (or branched) run may give anew: none of them changes what the run computes (the schedule
--first-phase-passes sizes is compared as --iterations, --switch-fraction and --explore-fraction)."""
BRANCH_MAY_CHANGE = (*RESUME_MAY_CHANGE, "frozen_lr", "frozen_gamma", "baseline", "trust_kl")
"""A branch may also set --frozen-lr, --frozen-gamma, --baseline and --trust-kl: they act only after the switch,
which the first phase never saw."""


FIRST_PHASE_MAY_CHANGE = ("iterations", "switch_fraction", "explore_fraction")
"""And while a logged first phase (--pretrain-batches) has not been left, in the run as started and as resumed:
a logged batch depends on its iteration alone, so a run whose switch moves from N to M is the run with its switch
at M, provided every iteration already run keeps its exploration schedule (resume checks it and says which
--explore-fraction keeps it)."""


def resume_may_change(cfg: PGConfig):
    """What a resume of ``cfg`` may set anew, from the saved run's settings and its checkpoint's iteration."""

    def may_change(saved: dict, step: int) -> tuple[str, ...]:
        if not isinstance(cfg, TrainHPGConfig) or cfg.pretrain_batches is None:
            return RESUME_MAY_CHANGE
        before = dataclasses.replace(cfg, **{k: saved.get(k, getattr(cfg, k)) for k in FIRST_PHASE_MAY_CHANGE})
        if before == cfg or not step <= switch_iteration(before) or not step <= switch_iteration(cfg):
            return RESUME_MAY_CHANGE

        def schedule(c: PGConfig) -> list[tuple[float, float]]:
            return [(sigma(c, i), epsilon(c, i)) for i in range(step)]

        if not np.allclose(schedule(before), schedule(cfg), rtol=1e-12, atol=0):
            keep = before.explore_fraction * before.iterations / cfg.iterations
            raise UserError(f"cannot resume {cfg.out} with its first phase lengthened: the {step} iterations it ran "
                            f"explored over {before.explore_fraction * before.iterations:g} iterations, which "
                            f"--iterations {cfg.iterations} with --explore-fraction {cfg.explore_fraction!r} changes "
                            f"(--explore-fraction {keep!r} keeps it)")
        return (*RESUME_MAY_CHANGE, *FIRST_PHASE_MAY_CHANGE)

    return may_change


def branch_may_change(cfg: PGConfig) -> tuple[str, ...]:
    """What a branch of ``cfg`` may set anew: BRANCH_MAY_CHANGE, and --batch where a logged first phase of its
    own --pretrain-batch rows (itself checked) leaves --batch acting only on the online iterations."""
    pinned = getattr(cfg, "pretrain_batches", None) is not None and getattr(cfg, "pretrain_batch", None) is not None
    return (*BRANCH_MAY_CHANGE, "batch") if pinned else BRANCH_MAY_CHANGE


# 1. Schedules ----------------------------------------------------------------------------------------------

def switch_iteration(cfg: PGConfig) -> int | None:
    """First iteration of H-PG's second phase (frozen encoder, Eq. 7); None for Vanilla-PG, which has none."""
    return round(cfg.switch_fraction * cfg.iterations) if isinstance(cfg, TrainHPGConfig) else None


def sized_first_phase(cfg: PGConfig, rows: int) -> PGConfig:
    """``cfg`` with its logged first phase lengthened to --first-phase-passes over ``rows`` rows (the nearest
    multiple of --eval-every), where its switch comes sooner: as many online iterations after it, and the
    exploration's decay over as many iterations."""
    passes = getattr(cfg, "first_phase_passes", None)
    if passes is None or cfg.pretrain_batches is None:
        return cfg
    every, switch = cfg.eval_every, switch_iteration(cfg)
    first = every * round(passes * rows / (cfg.pretrain_batch or cfg.batch) / every)
    if first <= switch:
        return cfg
    iterations = first + cfg.iterations - switch
    return dataclasses.replace(cfg, iterations=iterations, switch_fraction=first / iterations,
                               explore_fraction=cfg.explore_fraction * cfg.iterations / iterations)


def branched_schedule(cfg: PGConfig) -> PGConfig:
    """A branch (--branch-from) of a lengthened first phase (by --first-phase-passes, or on resume), given the
    schedule it was lengthened from (fewer --iterations, exploring over as many), goes on with the lengthened one:
    Vanilla-PG from a sized first phase gets as many online iterations as the H-PG run it branches from. (With
    fewer --iterations the branch would be refused.)"""
    kept = None if cfg.branch_from is None else Path(cfg.branch_from) / FIRST_PHASE / STATE
    if kept is None or not kept.is_file():
        return cfg  # start() names a missing first phase
    saved = json.loads(kept.read_text()).get("config", {})
    if not cfg.iterations < saved.get("iterations", 0) or "explore_fraction" not in saved:
        return cfg
    span = saved["explore_fraction"] * saved["iterations"]
    if not np.isclose(cfg.explore_fraction * cfg.iterations, span, rtol=1e-12, atol=0):
        return cfg
    lengthened = {k: saved[k] for k in FIRST_PHASE_MAY_CHANGE if hasattr(cfg, k)}
    return dataclasses.replace(cfg, **lengthened)


def discount(cfg: PGConfig, phase: str) -> float:
    """The return's discount in ``phase``: --frozen-gamma after H-PG's switch where given, else --gamma."""
    frozen = getattr(cfg, "frozen_gamma", None)
    return frozen if phase == FROZEN and frozen is not None else cfg.gamma


def phase_of(cfg: PGConfig, iteration: int) -> str:
    switch = switch_iteration(cfg)
    return FROZEN if switch is not None and iteration >= switch else PRETRAIN


def epsilon(cfg: PGConfig, iteration: int) -> float:
    """1 decaying linearly to epsilon_end over the first explore_fraction of iterations, then constant."""
    span = cfg.explore_fraction * cfg.iterations
    if span <= 0:
        return cfg.epsilon_end
    return max(cfg.epsilon_end, 1.0 - (1.0 - cfg.epsilon_end) * iteration / span)


def sigma(cfg: PGConfig, iteration: int) -> float:
    """Angle standard deviation, scheduled alongside epsilon."""
    span = cfg.explore_fraction * cfg.iterations
    frac = min(1.0, iteration / span) if span > 0 else 1.0
    return cfg.sigma_start + (cfg.sigma_end - cfg.sigma_start) * frac


# 2. Batches and advantages ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class Batch:
    """Grasps of one iteration: what the policy saw, what was done, what came of it."""

    depth: np.ndarray
    """(N, H, W) float32 metres."""
    pixel: np.ndarray
    """(N,) row-major pixel index."""
    angle: np.ndarray
    """(N,) jaw angle phi."""
    reward: np.ndarray
    """(N,) reward of each grasp."""
    episode: np.ndarray
    """(N,) episode of each grasp, in time order within an episode."""
    returns: np.ndarray | None = None
    """(N,) each grasp's return, where the batch does not hold its whole episode (logged rows drawn at random:
    computed over the whole episode when the rows were read); None: from ``reward`` within the batch."""

    @classmethod
    def of(cls, episodes) -> Batch:
        steps = [(e.episode, s) for e in episodes for s in e.steps]
        return cls(depth=np.stack([s.depth for _, s in steps]),
                   pixel=np.array([s.grasp.index(s.depth.shape[1]) for _, s in steps]),
                   angle=np.array([s.grasp.angle for _, s in steps]), reward=np.array([s.reward for _, s in steps]),
                   episode=np.array([e for e, _ in steps]))


def centred(advantages: np.ndarray | list[float]) -> np.ndarray:
    """Eq. 7: A(tau) = r(tau) - mean over the batch of r(tau) (the paper's "standardised" advantage)."""
    a = np.asarray(advantages, dtype=np.float64)
    return a - a.mean() if a.size else a


def step_of(episode: np.ndarray) -> np.ndarray:
    """Each row's attempt number within its episode (rows of an episode are in time order)."""
    out = np.zeros(len(episode), dtype=np.int64)
    for e in np.unique(episode):
        idx = np.flatnonzero(episode == e)
        out[idx] = np.arange(idx.size)
    return out


def centred_by_step(returns: np.ndarray, episode: np.ndarray) -> np.ndarray:
    """Each return less the batch's mean return at the same attempt number of a round: a time-dependent
    baseline (unbiased, as any baseline that does not depend on the action). With one attempt per episode it is
    Eq. 7 exactly; in clutter an early attempt's reward-to-go sums more remaining attempts than a late one's, so
    Eq. 7's single mean tells the policy mainly how early in its round a grasp was."""
    out = np.asarray(returns, dtype=np.float64).copy()
    step = step_of(episode)
    for k in np.unique(step):
        idx = step == k
        out[idx] -= out[idx].mean()
    return out


def advantages(batch: Batch, phase: str, gamma: float = 1.0, baseline: str = "batch") -> np.ndarray:
    """Eq. 6 (reward-to-go within each episode, discounted by ``gamma``); in the frozen phase, Eq. 7 (centred
    on the batch mean; ``baseline`` "step": on the mean at the same attempt number of a round)."""
    if batch.returns is not None:
        out = np.asarray(batch.returns, dtype=np.float64)
    else:
        out = np.zeros(len(batch.reward))
        for episode in np.unique(batch.episode):
            idx = np.nonzero(batch.episode == episode)[0]
            out[idx] = reward_to_go(batch.reward[idx], gamma)
    if phase != FROZEN:
        return out
    return centred_by_step(out, batch.episode) if baseline == "step" else centred(out)


def episode_returns(source: np.ndarray, episode: np.ndarray, step: np.ndarray, reward: np.ndarray,
                    gamma: float) -> np.ndarray:
    """Each logged row's return over its whole episode (rows of one episode share source and episode, ordered
    by step)."""
    out = np.zeros(len(reward))
    order = np.lexsort((step, episode, source))
    keys = np.stack([np.unique(source, return_inverse=True)[1][order], episode[order]], axis=1)
    starts = np.flatnonzero(np.r_[True, np.any(keys[1:] != keys[:-1], axis=1)])
    for a, b in zip(starts, np.r_[starts[1:], len(order)], strict=True):
        rows = order[a:b]
        out[rows] = reward_to_go(reward[rows], gamma)
    return out


# 3. The update ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class JawFootprint:
    """The pixels an angle label covers under ``--angle-target footprint``: each grasp's jaw footprint
    (``sim.jaws.Footprint``, scaled by the depth at its pixel), ~7 x 6 px at 128 px."""

    camera: object
    gripper: object

    def weights(self, depth: np.ndarray, pixel: np.ndarray, angle: np.ndarray) -> np.ndarray:
        """(N, H*W) float32: each grasp's footprint, normalised to sum to one."""
        n, h, w = depth.shape
        out = np.zeros((n, h * w), np.float32)
        for i, (index, phi) in enumerate(zip(pixel, angle, strict=True)):
            v, u = divmod(int(index), w)
            mask = Footprint.of_jaws(self.camera, self.gripper, float(depth[i, v, u])).mask((h, w), u, v, float(phi))
            out[i] = mask.reshape(-1) / mask.sum()
        return out


def footprint_log_prob(mean: torch.Tensor, weights: torch.Tensor, angle: torch.Tensor, sigma: float) -> torch.Tensor:
    """sum_k w_k log N(phi; M_phi[k], sigma) over each grasp's footprint pixels k: Eq. 4's angle term read at
    every pixel the jaws cover (with weights one-hot at the pixel it is log pi(phi|s, p) exactly)."""
    return (weights * normal_log_density(wrap(angle[:, None] - mean), sigma)).sum(-1)


@dataclass(frozen=True)
class AngleTerm:
    """How the update weighs and reads Eq. 4's angle term; the default is Eq. 4 as written."""

    step: str = "score"
    """'score' (w = 1) or 'natural' (w = sigma^2: the natural gradient of the Normal mean, an angle error in
    radians; with w = 1 the angle term outweighs the position term by 1/sigma^2 in the encoder's gradient)."""
    footprint: JawFootprint | None = None
    """Read M_phi over each grasp's jaw footprint (None: at its pixel)."""

    def factor(self, sigma: float) -> float:
        return sigma ** 2 if self.step == "natural" else 1.0

    def log_probs(self, logits, mean, batch: Batch, keep: np.ndarray, sigma: float):
        """log pi(p|s) and the angle term of the kept grasps."""
        pixel = torch.as_tensor(batch.pixel[keep], dtype=torch.long)
        phi = torch.as_tensor(batch.angle[keep], dtype=torch.float32)
        if self.footprint is None:
            return hybrid_log_prob(logits, mean, pixel, phi, sigma)
        weights = torch.from_numpy(self.footprint.weights(batch.depth[keep], batch.pixel[keep], batch.angle[keep]))
        return position_log_prob(logits, pixel), footprint_log_prob(mean, weights, phi, sigma)


def policy_loss(model: HybridActor, batch: Batch, adv_all: np.ndarray, sigma: float, angle: AngleTerm = AngleTerm(),
                features: torch.Tensor | None = None):
    """Eq. 5's loss, -sum_i (log pi(p_i|s_i) + w log pi(phi_i|s_i, p_i)) A_i / N, over the grasps whose advantage
    is not zero (a zero adds nothing to the gradient: left out of the forward and backward passes, the mean
    still over the whole batch); with what ``_diagnostics`` reads. None where no grasp carries signal.
    ``features``: the batch's encoder features, computed once where the encoder is frozen."""
    keep = np.flatnonzero(adv_all != 0)
    if keep.size == 0:
        return None, None
    adv = torch.as_tensor(adv_all[keep], dtype=torch.float32)
    if features is None:
        logits, mean = model(preprocess(batch.depth[keep]))
    else:
        logits, mean = model.heads(features[torch.as_tensor(keep)], batch.depth.shape[1:])
    log_p, log_phi = angle.log_probs(logits, mean, batch, keep, sigma)
    loss = -((log_p + angle.factor(sigma) * log_phi) * adv).sum() / len(adv_all)
    return loss, (logits, mean, batch, keep, adv, log_p)


def pg_step(model: HybridActor, optimizer: torch.optim.Optimizer, batch: Batch, phase: str,
            sigma: float, angle: AngleTerm = AngleTerm(), gamma: float = 1.0, baseline: str = "batch") -> dict:
    """Eqs. 4-5: loss = -mean_i (log pi(p_i|s_i) + w log pi(phi_i|s_i, p_i)) * A_i, one optimizer step."""
    adv_all = advantages(batch, phase, gamma, baseline)
    model.train()
    loss, parts = policy_loss(model, batch, adv_all, sigma, angle)
    if loss is None:
        return _step_without_signal(model, optimizer, adv_all)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    return {"loss": loss.item(), "mean_advantage": float(adv_all.mean()), **_diagnostics(*parts)}


def _step_without_signal(model: HybridActor, optimizer: torch.optim.Optimizer, adv_all: np.ndarray) -> dict:
    """No grasp carries signal; Adam still steps on its momentum, as a zero loss would make it."""
    optimizer.zero_grad(set_to_none=True)
    for p in model.parameters():
        if p.requires_grad:
            p.grad = torch.zeros_like(p)
    optimizer.step()
    return {"loss": 0.0, "mean_advantage": float(adv_all.mean()), "position_entropy": None, "mean_log_p": None,
            "active": 0, "angle_error": None}


@torch.no_grad()
def _diagnostics(logits, mean, batch: Batch, keep: np.ndarray, adv: torch.Tensor, log_p: torch.Tensor) -> dict:
    """The position map's entropy, and how far the angle map is, at the grasps' pixels, from the angles the
    update pulls it towards."""
    entropy = -(torch.softmax(logits, -1) * torch.log_softmax(logits, -1)).sum(-1).mean()
    pixel = torch.as_tensor(batch.pixel[keep], dtype=torch.long)
    phi = torch.as_tensor(batch.angle[keep], dtype=torch.float32)
    off = wrap(phi - mean.gather(1, pixel[:, None])[:, 0]).abs()[adv > 0]
    return {"position_entropy": entropy.item(), "mean_log_p": log_p.mean().item(), "active": int(keep.size),
            "angle_error": off.mean().item() if off.numel() else None}


# 4. The two phases -----------------------------------------------------------------------------------------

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


# 5. The loop -----------------------------------------------------------------------------------------------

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
