"""``hybridgrasp train hac``: the hybrid actor-critic (``policies.hac``), off-policy from logged grasps.

1. Replay: every row of the `dataset pg` directories (every logged attempt, failures included, from any
   planner), each with the index of its next attempt in the same round (-1 at a round's end); online rounds
   are appended as they are collected, and read back from the run's own MCAP logs when it resumes.
2. The critic: Q(s, p, phi) regresses the one-step target r + gamma max_p' Q'(s', p', x'_p'(s')) (r alone at a
   round's end, so a single-object attempt regresses its reward), Q' a Polyak-averaged target network;
   binary cross-entropy on target / Q_max against the critic's sigmoid.
3. The actor: x ascends Q(s, p, x_p(s)) at the logged pixels (deterministic policy gradient), the critic's
   weights held fixed and the features detached; and (--angle-target) toward the angles of the logged
   successes, that term's gradient reaching the encoder.
4. The loop: --iterations offline steps, then --online-iterations of collecting rounds (epsilon: the
   heuristic's grasp; otherwise the greedy pixel, the angle perturbed by sigma), each followed by
   --updates-per-iteration steps on the whole replay; evaluations, checkpoints (with the target network and
   the optimizer), curves and the Rerun stream as ``train hpg``'s.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import numpy as np
import torch
from tyro.conf import UseAppendAction

from hybridgrasp.collect.backends import BackendOptions
from hybridgrasp.config import (
    RUN_OPTIONS,
    Hidden,
    RunOptions,
    Validated,
    require_choice,
    require_int,
    require_positive,
    to_jsonable,
)
from hybridgrasp.errors import UserError
from hybridgrasp.policies.base import PlannerSettings
from hybridgrasp.policies.checkpoint import load_weights, read_config, save_config
from hybridgrasp.policies.hac import ACT_WITH, ARCHITECTURE, TARGET_WEIGHTS, HybridCritic, angle_code, q_max_for
from hybridgrasp.policies.hpg import Encoder
from hybridgrasp.policies.nets import preprocess
from hybridgrasp.sim.config import SimConfig
from hybridgrasp.train.curves import write_eval_curve
from hybridgrasp.train.recipes import Recipe, preset
from hybridgrasp.train.run import RunDir, SegmentLogs, evaluate_greedy, run_loop, training_stream

OFFLINE, ONLINE = "offline", "online"
RESUME_MAY_CHANGE = ("out", "recipe", "act_with", "workers", "backend", "ray_address", *RUN_OPTIONS)
"""Settings a resumed run may give anew: none of them changes what the run computes."""
OFFLINE_MAY_CHANGE = ("iterations", "online_iterations")
"""And while the checkpoint is still in the offline phase (at most --iterations steps, before and after): an
offline step depends on its index alone, so a run extended from N to M offline steps is the M-step run."""
ONLINE_MAY_CHANGE = ("online_iterations",)
"""Past it, the online phase may still be lengthened: an online iteration's rounds and mini-batches depend on
its index alone, so a run extended from N to M online iterations is the M-iteration run (its metrics hold one
more evaluation, the shorter run's last)."""


RECIPES = {
    "offline": Recipe("offline", "the options' defaults: offline steps on the logged rows, no online phase"),
    "clutter": Recipe(
        "clutter", "docs/hac.md's recipe for clutter rounds (--sim.scene.layout pile|packed): 800 offline steps of 32 "
                   "rows at gamma 0.5, then 90 online iterations of 16 rounds, 16 steps each; the finished run acts "
                   "with its target network",
        (("iterations", 800), ("online_iterations", 90), ("online_episodes", 16), ("batch", 32), ("gamma", 0.5),
         ("act_with", "target"), ("eval_every", 200), ("eval_episodes", 16), ("checkpoint_every", 100))),
}
"""``train hac --recipe``: named settings, the options given beside it override them (as ``train hpg``'s)."""


def hac_preset(cls: type, name: str) -> TrainHACConfig:
    """The CLI's defaults for ``train hac --recipe name``."""
    return preset(cls, name, RECIPES)


@dataclass(frozen=True)
class TrainHACConfig(Validated, BackendOptions, RunOptions):
    """Train the hybrid actor-critic off-policy from logged grasps (`dataset pg` directories), then online;
    checkpoints, curves and MCAP logs in --out."""

    recipe: str = "offline"
    """Named settings: offline (these defaults) or clutter (docs/hac.md); the options below override them."""
    batches: Annotated[tuple[str, ...], UseAppendAction] = ()
    """`dataset pg` directories (paths or URLs), repeatable: every attempt they hold is replay data."""
    out: Path = Path("runs/hac")
    """Run directory."""
    iterations: int = 2000
    """Offline gradient steps on the logged rows."""
    online_iterations: int = 0
    """Then this many online iterations: collect --online-episodes rounds, take --updates-per-iteration steps."""
    online_episodes: Hidden[int] = 16
    """Episodes (single grasps, or clutter rounds) collected per online iteration."""
    updates_per_iteration: Hidden[int] = 16
    """Gradient steps after each online iteration's collection, on the whole replay."""
    batch: int = 32
    """Rows per gradient step."""
    lr: Hidden[float] = 3e-4
    """Adam learning rate, for all weights."""
    gamma: Hidden[float] = 0.5
    """Discount of the critic's one-step target across a clutter round (a single-object attempt ends its
    episode: no effect there). Below 1 so that Q is bounded by 1 / (1 - gamma); 0.5 rather than 0.9 because a
    success and a failure in a bin of n objects differ by 1 - gamma^n in Q: 0.04 of Q_max at 0.9 (n = 5), 0.48
    of it at 0.5 (docs/hac.md; 60.5 against 49.3 % GSR on development seeds, experiments/NOTEBOOK.md)."""
    tau: Hidden[float] = 0.01
    """Polyak rate of the target network: Q' <- (1 - tau) Q' + tau Q after every step."""
    epsilon: Hidden[float] = 0.2
    """Online: the heuristic plans the grasp with this probability."""
    sigma: Hidden[float] = 0.1
    """Online: standard deviation (radians) of the noise on the greedy angle."""
    negatives: Hidden[float] = 1.0
    """Weight of the random-pixel prior: beside the logged rows, NEGATIVES_PER_IMAGE pixels of each image drawn
    at random are taken as failed grasps (cross-entropy toward Q = 0, at the actor's angle). A critic learnt from
    one planner's logs has never seen the pixels that planner does not choose (the background) and its argmax
    finds them by extrapolation; a pixel drawn at random is a failure almost always (the random planner grasps
    1.2 % of single YCB objects, 3 % of clutter attempts: experiments/NOTEBOOK.md), so the prior is nearly data.
    docs/hac.md says why CQL's own term was not kept."""
    angle_target: Hidden[float] = 1.0
    """Weight of the actor's angle target: beside ascending Q, 1 - cos 2(x_p - phi) toward the logged angle phi
    at the logged pixels whose attempt grasped (TD3+BC's behaviour term, Fujimoto & Gu 2021, filtered by the
    reward), its gradient reaching the encoder. The critic learns Q's dependence on the angle only from what the
    logs vary, which one planner's logs hardly do; the successes' angles say it directly (docs/hac.md)."""
    act_with: Hidden[str] = "online"
    """The network the finished run's greedy policy acts with (`evaluate --policy hac=RUN`, `collect`, `viz`) and
    its evaluations while training: 'online', or 'target', the Polyak-averaged target network (a running
    average of the online weights over about 1 / tau steps, steadier from checkpoint to checkpoint;
    experiments/NOTEBOOK.md). The online rounds act with the online network either way, so a finished run may be
    resumed with another value: it rewrites the run's config.json and nothing else."""
    successes_only: Hidden[bool] = False
    """Learn from the successes alone, logged and online (as GGCNN does): the measure of what failures teach the
    critic. The online rounds still run whole; their failures are not kept."""
    upsample: Hidden[str] = "resize"
    """Encoder upsampling (H-PG's `--upsample`): 'resize' (our default for H-PG too) or 'transposed'."""
    objects: str = "builtin"
    """Object set of the online rounds and the evaluations."""
    seed: int = 0
    """Seed of initialisation, mini-batches and the online rounds."""
    eval_every: int = 250
    """Evaluate the greedy policy every this many iterations (offline steps and online iterations alike)."""
    eval_episodes: int = 32
    """Evaluation episodes each time, on fixed seeds disjoint from the training seeds."""
    eval_seed: Hidden[int] = 1_000_003
    """Base seed of the evaluation scenes."""
    checkpoint_every: Hidden[int] = 250
    """Checkpoint every this many iterations: a kill loses at most this many."""
    workers: int = 1
    """Worker processes for the online rounds and the evaluations."""
    sim: SimConfig = field(default_factory=SimConfig)
    """Simulator parameters (the online rounds and the evaluations)."""

    def validate(self) -> None:
        from hybridgrasp.policies.hpg import UPSAMPLING

        if not self.recipe.endswith(".json"):
            require_choice("recipe", self.recipe, tuple(RECIPES))
        require_choice("act_with", self.act_with, ACT_WITH)
        if not self.batches:
            raise ValueError("batches must name at least one `dataset pg` directory (--batches DIR)")
        for name in ("iterations", "online_episodes", "updates_per_iteration", "batch", "eval_every",
                     "eval_episodes", "checkpoint_every"):
            require_int(name, getattr(self, name), 1)
        require_int("online_iterations", self.online_iterations, 0)
        require_int("workers", self.workers, 1, 64)
        require_int("seed", self.seed, 0)
        for name in ("lr", "tau"):
            require_positive(name, getattr(self, name))
        for name in ("negatives", "angle_target"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be non-negative, got {getattr(self, name)}")
        if not 0.0 < self.gamma < 1.0:
            raise ValueError(f"gamma must be in (0, 1), got {self.gamma}")
        for name in ("epsilon", "tau"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.sigma < 0:
            raise ValueError(f"sigma must be non-negative, got {self.sigma}")
        if self.upsample not in UPSAMPLING:
            raise ValueError(f"upsample must be one of {', '.join(UPSAMPLING)}, got {self.upsample!r}")
        self.validate_run_options()
        if self.eval_seed == self.seed:
            raise ValueError("eval_seed must differ from seed, so evaluation scenes never repeat training ones")
        self.validate_backend()

    @property
    def total(self) -> int:
        return self.iterations + self.online_iterations


# 1. Replay -------------------------------------------------------------------------------------------------

class Replay:
    """Attempts in memory: depth, pixel, angle, reward, and ``next``: the row of the same round's next attempt
    (-1 where the round ended). Rows live in arrays that grow by a quarter when full, so an online iteration's
    ``add`` copies its own rows, not (as a concatenation would) the whole replay. ``successes_only`` keeps the
    successes of every add, logged or online, each as a round's last step (its next attempt may be a failure,
    gone with the failures)."""

    FIELDS = (("pixel", np.int64), ("angle", np.float32), ("reward", np.float32), ("next", np.int64))

    def __init__(self, successes_only: bool = False) -> None:
        self.successes_only = successes_only
        self._size = 0
        self._store = self._arrays(0, (1, 1))

    @classmethod
    def _arrays(cls, capacity: int, image: tuple[int, ...]) -> dict[str, np.ndarray]:
        return {"depth": np.zeros((capacity, *image), np.float32), **{k: np.zeros(capacity, t) for k, t in cls.FIELDS}}

    def __len__(self) -> int:
        return self._size

    depth = property(lambda self: self._store["depth"][:self._size])
    pixel = property(lambda self: self._store["pixel"][:self._size])
    angle = property(lambda self: self._store["angle"][:self._size])
    reward = property(lambda self: self._store["reward"][:self._size])
    next = property(lambda self: self._store["next"][:self._size])

    def add(self, depth, pixel, angle, reward, keys: list[tuple], steps) -> None:
        """Rows with their round keys (source, episode) and steps; links each to its round's next step among
        the rows added together."""
        base, n = len(self), len(keys)
        index = {(k, int(s)): base + i for i, (k, s) in enumerate(zip(keys, steps, strict=True))}
        rows = {"depth": np.asarray(depth, np.float32), "pixel": pixel, "angle": angle, "reward": reward,
                "next": [index.get((k, int(s) + 1), -1) for k, s in zip(keys, steps, strict=True)]}
        if self.successes_only:
            keep = np.asarray(reward) > 0
            rows = {k: np.asarray(v)[keep] for k, v in rows.items()}
            rows["next"][:] = -1
            n = int(keep.sum())
            if not n:
                return
        if base and self._store["depth"].shape[1:] != rows["depth"].shape[1:]:
            raise ValueError(f"depth images of {rows['depth'].shape[1:]} added to a replay of {self.depth.shape[1:]}")
        if base + n > len(self._store["reward"]) or not base:
            self._grow(max(base + n, base + base // 4), rows["depth"].shape[1:])
        for k, v in rows.items():
            self._store[k][base:base + n] = v
        self._size = base + n

    def _grow(self, capacity: int, image: tuple[int, ...]) -> None:
        old, self._store = self._store, self._arrays(capacity, image)
        for k in self._store:
            self._store[k][:self._size] = old[k][:self._size]

    def add_episodes(self, episodes, tag: str) -> None:
        steps = [(e.episode, s) for e in episodes for s in e.steps]
        if not steps:
            return
        self.add(np.stack([s.depth for _, s in steps]), [s.grasp.index(s.depth.shape[1]) for _, s in steps],
                 [s.grasp.angle for _, s in steps], [s.reward for _, s in steps],
                 [(tag, e) for e, _ in steps], [s.step for _, s in steps])


def read_replay(cfg: TrainHACConfig) -> Replay:
    from hybridgrasp.datasets.pg import read_pg_rows

    replay = Replay(cfg.successes_only)
    image = cfg.sim.scene.image_size
    for directory in cfg.batches:
        rows = read_pg_rows(directory, ("pixel", "angle", "reward", "episode", "source", "step"))
        if rows["depth"].shape[1:] != (image, image):
            h, w = rows["depth"].shape[1:]
            raise UserError(f"{directory} holds {h}x{w} depth images, but the simulator renders {image}x{image}")
        keys = [(directory, str(s), int(e)) for s, e in zip(rows["source"], rows["episode"], strict=True)]
        replay.add(rows["depth"], rows["pixel"], rows["angle"], rows["reward"], keys, rows["step"])
    if len(replay) == 0:
        raise UserError(f"{', '.join(cfg.batches)} hold no rows to learn from")
    return replay


# 2-3. The update -------------------------------------------------------------------------------------------

def critic_targets(model: HybridCritic, target: HybridCritic, replay: Replay, idx: np.ndarray,
                   gamma: float) -> torch.Tensor:
    """r + gamma max_p' Q'(s', p', x'_p'(s')) for rows with a next attempt, r where the round ended."""
    reward = torch.as_tensor(replay.reward[idx], dtype=torch.float32)
    nxt = replay.next[idx]
    out = reward.clone()
    has = np.flatnonzero(nxt >= 0)
    if has.size:
        with torch.no_grad():
            q, _ = target.grid(target.features(preprocess(replay.depth[nxt[has]])))
            out[has] = reward[has] + gamma * q.max(dim=1).values
    return out


def actor_objective(model: HybridCritic, points: torch.Tensor) -> torch.Tensor:
    """Q(s, p, x_p(s)) at the given pixel features, as the actor sees it: the gradient reaches the actor alone
    (the features detached: the encoder learns from the critic; the critic's weights held fixed)."""
    held = points.detach()
    fixed = {k: v.detach() for k, v in model.critic.named_parameters()}
    z = torch.func.functional_call(model.critic, fixed, (torch.cat([held, angle_code(model.angle_of(held))], -1),))
    return model.q_max * torch.sigmoid(z[..., 0])


NEGATIVES_PER_IMAGE = 16
"""Pixels per logged image drawn at random for ``--negatives`` (on the features' grid)."""


def random_pixel_loss(model: HybridCritic, features: torch.Tensor, pixels: np.ndarray) -> torch.Tensor:
    """Cross-entropy toward Q = 0 of the critic at the given feature-grid pixels (N, K) of each image, at the
    actor's angle there (held fixed: the prior trains the critic, not the actor)."""
    c = features.shape[1]
    index = torch.as_tensor(pixels, dtype=torch.long)[..., None].expand(-1, -1, c)
    points = torch.gather(model.points(features), 1, index)
    z = model.q_logit(points, model.angle_of(points).detach())
    return torch.nn.functional.binary_cross_entropy_with_logits(z, torch.zeros_like(z))


def angle_target_loss(model: HybridCritic, points: torch.Tensor, angle: torch.Tensor,
                      reward: torch.Tensor) -> torch.Tensor:
    """1 - cos 2(x_p(s) - phi) at the logged pixels whose attempt grasped (reward > 0), phi the logged angle: the
    actor's angle target (behaviour cloning of the successful angles, filtered by the reward). Its gradient
    reaches the encoder, as H-PG's angle term does: the features the critic alone shapes do not hold the jaw
    angle (docs/hac.md). 0 where the rows hold no success."""
    keep = reward > 0
    if not bool(keep.any()):
        return torch.zeros(())
    x = model.angle_of(points[keep])
    return (1 - torch.cos(2 * (x - angle[keep]))).mean()


def hac_step(model: HybridCritic, target: HybridCritic, optimizer: torch.optim.Optimizer, replay: Replay,
             idx: np.ndarray, cfg: TrainHACConfig, step: int = 0) -> dict:
    """One step: the critic's cross-entropy against its target (plus --negatives times the random-pixel prior at
    the step's random pixels) and the actor's -Q at the logged pixels (plus --angle-target times the angle
    target); then the target network's Polyak update."""
    depth = replay.depth[idx]
    y = critic_targets(model, target, replay, idx, cfg.gamma)
    features = model.features(preprocess(depth))
    points = model.at(features, torch.as_tensor(replay.pixel[idx]), depth.shape[-2:])
    angle = torch.as_tensor(replay.angle[idx])
    logit = model.q_logit(points, angle)
    critic_loss = torch.nn.functional.binary_cross_entropy_with_logits(logit, (y / model.q_max).clamp(0, 1))
    pixels = random_pixels(cfg, step, replay, len(idx))
    prior = random_pixel_loss(model, features, pixels) if pixels is not None else torch.zeros(())
    actor_q = actor_objective(model, points)
    angle_loss = (angle_target_loss(model, points, angle, torch.as_tensor(replay.reward[idx]))
                  if cfg.angle_target > 0 else torch.zeros(()))
    optimizer.zero_grad(set_to_none=True)
    (critic_loss + cfg.negatives * prior - actor_q.mean() + cfg.angle_target * angle_loss).backward()
    optimizer.step()
    with torch.no_grad():
        for p, q in zip(target.parameters(), model.parameters(), strict=True):
            p.mul_(1 - cfg.tau).add_(q, alpha=cfg.tau)
        return {"loss": critic_loss.item(), "actor_q": actor_q.mean().item(), "random_pixel_loss": prior.item(),
                "angle_loss": angle_loss.item(), "q_logged": (model.q_max * torch.sigmoid(logit)).mean().item(),
                "target": y.mean().item()}


def minibatch(cfg: TrainHACConfig, step: int, size: int) -> np.ndarray:
    """A mini-batch drawn uniformly from the replay, a function of the step alone (resumable)."""
    return np.random.default_rng([cfg.seed, 7, step]).integers(size, size=cfg.batch)


def random_pixels(cfg: TrainHACConfig, step: int, replay: Replay, rows: int) -> np.ndarray | None:
    """The step's random-pixel prior: NEGATIVES_PER_IMAGE feature-grid pixels for each of its ``rows``, a
    function of the step alone (resumable); None without --negatives."""
    if cfg.negatives <= 0:
        return None
    grid = (replay.depth.shape[-1] // Encoder.STRIDE) ** 2
    return np.random.default_rng([cfg.seed, 11, step]).integers(grid, size=(rows, NEGATIVES_PER_IMAGE))


# 4. The loop -----------------------------------------------------------------------------------------------

class HACTrainer:
    def __init__(self, cfg: TrainHACConfig) -> None:
        from hybridgrasp.sim.world import check_robot

        check_robot(cfg.sim)
        self.cfg = cfg
        self.replay = read_replay(cfg)
        torch.manual_seed(cfg.seed)
        rounds = cfg.sim.scene.layout != "single" or bool((self.replay.next >= 0).any())
        q_max = q_max_for(cfg.gamma) if rounds else 1.0  # a return over several attempts, or one reward
        self.model = HybridCritic(upsample=cfg.upsample, q_max=q_max)
        self.target = HybridCritic(upsample=cfg.upsample, q_max=q_max)
        self.target.load_state_dict(self.model.state_dict())
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=cfg.lr)
        self.run = RunDir(cfg, "hac", "iteration", self.resume_may_change)
        self.meta = {"architecture": ARCHITECTURE, "hidden": 64, "upsample": cfg.upsample, "q_max": q_max,
                     "act_with": cfg.act_with}
        self.logs = SegmentLogs(cfg.out, cfg.sim, {"config": json.dumps(to_jsonable(cfg)), "command": "train hac"})
        self.stream = None
        self.steps = 0

    def resume_may_change(self, saved: dict, step: int) -> tuple[str, ...]:
        """What a resume may give anew: the offline and online lengths too while no online iteration has run
        (``step`` at most the saved and the new --iterations), the online length after."""
        offline = step <= min(int(saved.get("iterations", 0)), self.cfg.iterations)
        if not offline and step > self.cfg.total:
            raise UserError(f"cannot resume {self.cfg.out} with --online-iterations {self.cfg.online_iterations}: "
                            f"it has run {step - self.cfg.iterations} online iterations")
        return (*RESUME_MAY_CHANGE, *(OFFLINE_MAY_CHANGE if offline else ONLINE_MAY_CHANGE))

    def start(self) -> int:
        start = self.run.start(self.model, self.optimizer) or 0
        if start:
            load_weights(self.cfg.out, self.target, TARGET_WEIGHTS)
            self._replay_logged_rounds()
            saved = read_config(self.cfg.out)
            if saved.get("act_with", "online") != self.cfg.act_with:
                save_config(self.cfg.out, {**saved, "act_with": self.cfg.act_with})
        self.run.prepare()
        if not self.run.checkpointed:
            self.checkpoint(start)
        self.steps = self._steps_before(start)
        self.stream = training_stream(self.cfg.rerun, "hac", self.cfg.out, "iteration")
        return start

    def _steps_before(self, it: int) -> int:
        cfg = self.cfg
        return min(it, cfg.iterations) + max(0, it - cfg.iterations) * cfg.updates_per_iteration

    def _replay_logged_rounds(self) -> None:
        """A resumed run's online rounds, from its own logs (those before the checkpoint are kept)."""
        from hybridgrasp.logs.reader import read_episodes

        for seg in sorted(self.cfg.out.glob("rollouts-*.mcap")):
            episodes = [e for e in read_episodes(seg) if e.planner == "hac"]
            for it in sorted({e.iteration for e in episodes}):
                self.replay.add_episodes([e for e in episodes if e.iteration == it], f"online-{it}")

    def checkpoint(self, it: int) -> None:
        self.run.checkpoint(self.model, self.optimizer, it, self.meta, also={TARGET_WEIGHTS: self.target.state_dict()})

    def checkpoint_after(self, it: int, end: int) -> None:
        if (it + 1) % self.cfg.checkpoint_every == 0 or it + 1 == end:
            self.logs.close()
            self.checkpoint(it + 1)
            if it + 1 < end:
                self.logs.open(it + 1)

    def update(self, n: int) -> dict:
        rows = []
        self.model.train()
        for _ in range(n):
            rows.append(hac_step(self.model, self.target, self.optimizer, self.replay,
                                 minibatch(self.cfg, self.steps, len(self.replay)), self.cfg, self.steps))
            self.steps += 1
        self.model.eval()
        return {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}

    def collect(self, runner, it: int) -> float:
        cfg = self.cfg
        settings = PlannerSettings(epsilon=cfg.epsilon, sigma=cfg.sigma, weights=runner.publish(self.model.state_dict(),
                                                                                                it))
        first = (it - cfg.iterations) * cfg.online_episodes
        episodes = list(runner.run(list(range(first, first + cfg.online_episodes)), settings))
        self.logs.write(episodes, planner="hac", checkpoint=str(cfg.out), iteration=it)
        self.replay.add_episodes(episodes, f"online-{it}")
        trials = [s for e in episodes for s in e.steps]
        return sum(s.success for s in trials) / len(trials)

    def evaluate(self, runner, it: int) -> dict:
        """The greedy policy after iteration ``it`` on the fixed evaluation scenes (logged too): success, and in
        clutter DR."""
        # the target network under a version no online iteration publishes (those count up from 0)
        acting, version = (self.target, -(it + 1)) if self.cfg.act_with == "target" else (self.model, None)
        return evaluate_greedy(runner, acting.state_dict(), it, self.cfg.eval_episodes, self.cfg.eval_seed,
                               self.logs, "hac-eval", self.cfg.out, self.stream, version)

    def iteration(self, runner, it: int) -> dict:
        cfg = self.cfg
        online = it >= cfg.iterations
        train_success = self.collect(runner, it) if online else None
        stats = self.update(cfg.updates_per_iteration if online else 1)
        row = {"iteration": it, "phase": ONLINE if online else OFFLINE, "epsilon": cfg.epsilon if online else None,
               "sigma": cfg.sigma if online else None, "train_success": train_success, "replay": len(self.replay),
               **stats, "eval_success": None}
        if (it + 1) % cfg.eval_every == 0 or it + 1 == cfg.total:
            row.update(self.evaluate(runner, it))
        self.stream.scalars(it, row)
        self.run.append(row)
        return row


def train_hac(cfg: TrainHACConfig) -> dict:
    from hybridgrasp.collect.rollout import RolloutSpec
    from hybridgrasp.sim.objects import load_object_set

    load_object_set(cfg.objects)
    trainer, t0 = HACTrainer(cfg), time.perf_counter()
    spec = RolloutSpec("hac", cfg.objects, cfg.sim, cfg.seed, checkpoint=cfg.out)
    run_loop(trainer, spec, cfg, cfg.total, "train hac")
    rows = trainer.run.metrics()
    write_eval_curve(cfg.out, rows)
    evals = [r for r in rows if r["eval_success"] is not None]
    return {"out": str(cfg.out), "iterations": cfg.iterations, "online_iterations": cfg.online_iterations,
            "replay_rows": len(trainer.replay), "seconds": time.perf_counter() - t0,
            "final_eval_success": evals[-1]["eval_success"] if evals else None}


def run(cfg: TrainHACConfig) -> tuple[dict, str]:
    result = train_hac(cfg)
    final = result["final_eval_success"]
    return result, (f"train hac: {result['iterations']} offline + {result['online_iterations']} online iterations "
                    f"on {result['replay_rows']} replay rows -> {result['out']} in {result['seconds']:.0f} s; last "
                    f"evaluation success {'-' if final is None else f'{final:.1%}'}")

