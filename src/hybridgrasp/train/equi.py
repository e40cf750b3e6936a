"""``hybridgrasp train equi``: the equivariant hybrid learner, trained online from its own grasps in clutter.

After Zhu et al., "Sample Efficient Grasp Learning Using Equivariant Models" (RSS 2022), for the paper's hybrid
action: q1 (where) and q2 (how, a continuous Q(phi)) are C_N-equivariant networks (``policies.equi_nets``).
Each grasp is drawn from them (epsilon-uniform at first, then Boltzmann at a decaying temperature), executed in
a pile, stored, and followed by one Adam step on a batch of stored grasps, each turned and mirrored at random:
the newest grasp and ``batch - 1`` drawn uniformly. The objective (a recipe's ``objective``):

- ``reward`` (the learner's, ``reward_loss``): q1 at the grasp's pixel and q2's Q(phi) at its angle regressed on
  the binary reward (smooth-L1);
- ``q`` (Zhu et al.'s whole objective, ``q_loss``): q2 as above; q1 on the reward where the grasp succeeded,
  else on q2's best value away from the failed angle, and at pixels drawn from its own softmax on q2's best value
  there;
- ``hpg``: the paper's H-PG (Eq. 6) on the same networks: softmax(q1) over the candidates is pi(p|s), softmax
  of Q(phi) over the planner's angles pi(phi|s, p), weighted by the reward standardised over the batch.

No teacher, no logged demonstrations. Checkpoints come at the end of a round (every ``--checkpoint-every``
grasps or more), with the buffer's new grasps; every random draw is a function of the seed and the grasp's
index, so a run killed and resumed gives the weights of one never stopped (same thread count).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from hybridgrasp.config import RUN_OPTIONS, Hidden, RunOptions, Validated, require_choice, require_int, require_positive
from hybridgrasp.policies.base import check_depth
from hybridgrasp.policies.equi import EquiModel, EquiNetConfig, EquiPlanner, candidates, crops, model_config
from hybridgrasp.policies.equi_nets import fourier_grid, fourier_q
from hybridgrasp.policies.nets import preprocess
from hybridgrasp.seeds import DEVELOPMENT_CLUTTER
from hybridgrasp.sim.config import SceneConfig, SimConfig
from hybridgrasp.train.recipes import Recipe, preset
from hybridgrasp.train.replay import ReplayBuffer, Transition, random_augment
from hybridgrasp.train.run import RunDir, SegmentLogs

OBJECTIVES = ("q", "reward", "hpg")


def _pile() -> SimConfig:
    return SimConfig(scene=SceneConfig(layout="pile"))


@dataclass(frozen=True)
class TrainEquiConfig(Validated, RunOptions):
    """Train the equivariant learner online in clutter rounds from scratch; --stop-after N stops (checkpointed)
    at the end of the round in which grasp N falls."""

    recipe: str = "polyak"
    """Named settings (``RECIPES``: polyak, the learner's; equi, the same without averaged weights; zhu, with Zhu
    et al.'s whole objective; or an ablation: plain, plain-noaug, bins8, bins16, hpg), or a FILE.json of
    settings; --print-config shows them all."""
    out: Path = Path("runs/equi")
    """Run directory: weights, buffer/, rollouts-*.mcap, metrics.jsonl, grasps-NNNNN/ snapshots, curve.png."""
    objects: str = "random-train"
    """Object set the rounds draw from."""
    grasps: int = 2000
    """Own grasps to learn from (the whole budget of the target: on development seeds 2000 read 87.8 % GSR against
    1500's 86.4, two runs each: experiments/equivariant-learner/screen.md)."""
    seed: int = 0
    """Seed of the initial weights, the training scenes and every draw."""
    objective: Hidden[str] = "reward"
    """reward: q1 and q2 regressed on the reward (``reward_loss``); q: Zhu et al.'s whole objective (``q_loss``);
    hpg: the paper's H-PG (Eq. 6)."""
    pixel_samples: Hidden[int] = 10
    """q: pixels drawn from softmax(q1) per grasp whose q1 is pulled to q2's best value there (Zhu et al.: 10)."""
    weight_decay: Hidden[float] = 0.0
    """Adam's weight decay (Zhu et al.: 1e-5)."""
    grad_clip: Hidden[float] = 0.0
    """Each gradient entry clamped to [-grad_clip, grad_clip] (Zhu et al.: 1; 0: none)."""
    batch: Hidden[int] = 8
    """Stored grasps per update: the newest and batch - 1 drawn uniformly (Zhu et al.: 8)."""
    lr: Hidden[float] = 1e-4
    """Adam learning rate (Zhu et al.: 1e-4)."""
    train_after: Hidden[int] = 20
    """Grasps stored before the first update (Zhu et al.: 20)."""
    epsilon_grasps: Hidden[int] = 20
    """Grasps over which epsilon, the chance of a uniform candidate pixel and angle, falls from 1 to 0."""
    tau: Hidden[tuple[float, float]] = (0.01, 0.002)
    """Boltzmann temperature at the first and the last grasp, linear between (Zhu et al.: 0.01 training,
    0.002 testing)."""
    augment: Hidden[bool] = True
    """Turn (uniform angle) and mirror (even chance) each stored grasp anew whenever it is drawn."""
    average: Hidden[float] = 0.0
    """Polyak averaging: after each Adam step the greedy weights (the run's model.safetensors and its snapshots)
    become d avg + (1 - d) w for this decay d (0: off, the greedy weights are the online ones; the target networks
    of TD3 and SAC: 0.995). Grasps are drawn from the online weights either way; a resume reads them from
    online.safetensors."""
    net: Hidden[EquiNetConfig] = field(default_factory=EquiNetConfig)
    """The networks."""
    checkpoint_every: int = 50
    """Checkpoint at the end of the first round after each multiple of this many grasps."""
    snapshot_every: int = 200
    """Keep the weights after each multiple of this many grasps in grasps-NNNNN/ (for the learning curve), and the
    untrained ones of a fresh run in grasps-00000/."""
    eval_rounds: int = 0
    """Greedy rounds on --eval-objects after each snapshot (0: none); not counted in the training time."""
    eval_objects: str = "random-test"
    """Object set of those rounds."""
    eval_seed: int = DEVELOPMENT_CLUTTER
    """Base seed of those rounds (the development seeds)."""
    sim: SimConfig = field(default_factory=_pile)
    """Simulator parameters (default: piles of 5)."""

    def validate(self) -> None:
        self.validate_run_options()
        if not self.recipe.endswith(".json"):
            require_choice("recipe", self.recipe, tuple(RECIPES))
        require_choice("objective", self.objective, OBJECTIVES)
        require_int("grasps", self.grasps, 1)
        require_int("batch", self.batch, 1, 256)
        require_positive("lr", self.lr)
        require_int("train_after", self.train_after, 1)
        require_int("epsilon_grasps", self.epsilon_grasps, 0)
        if len(self.tau) != 2 or not all(isinstance(t, (int, float)) and math.isfinite(t) and t > 0 for t in self.tau):
            raise ValueError(f"tau must be two positive temperatures (first, last), got {self.tau}")
        for name in ("checkpoint_every", "snapshot_every"):
            require_int(name, getattr(self, name), 1)
        require_int("eval_rounds", self.eval_rounds, 0)
        if not (isinstance(self.average, (int, float)) and 0 <= self.average < 1):
            raise ValueError(f"average must be a decay in [0, 1), got {self.average}")
        if self.net.joint and self.objective != "reward":
            raise ValueError(f"a joint map (net.joint) learns with the reward objective only, not {self.objective!r}")
        if self.sim.scene.layout == "single":
            raise ValueError("train equi learns in clutter: pass --sim.scene.layout pile or packed")
        self.net.validate()


PLAIN = EquiNetConfig(group=1, pixel_widths=(23, 45, 91, 91), angle_widths=(23, 45, 91))
"""No equivariance: C_1 (plain convolutions), each width 2.83 (about sqrt 8) times C_8's regular fields, for about
the same parameters (q1 230 k against 228 k, q2 32 k against 31 k)."""
RECIPES = {
    "equi": Recipe("equi", "Zhu et al.'s published settings on our hybrid action (C8 networks, Adam 1e-4, batches "
                           "of 8 from the 20th grasp, epsilon 1 -> 0 over 20 grasps, Boltzmann 0.01 -> 0.002, every "
                           "stored grasp turned and mirrored), q1 and q2 regressed on the reward, the greedy weights "
                           "the online ones; chosen over zhu on development seeds, the ablations' reference"),
    "zhu": Recipe("zhu", "Zhu et al.'s whole objective besides: q1's targets from q2 after a failure and at pixels "
                         "drawn from its softmax, weight decay 1e-5, gradients clamped to 1",
                  (("objective", "q"), ("weight_decay", 1e-5), ("grad_clip", 1.0))),
    "plain": Recipe("plain", "the ablation without equivariance: plain convolutions of about the same parameters",
                    (("net", PLAIN),)),
    "plain-noaug": Recipe("plain-noaug", "without equivariance and without augmentation",
                          (("net", PLAIN), ("augment", False))),
    "bins8": Recipe("bins8", "the jaw angle from 8 bins instead of continuous",
                    (("net", EquiNetConfig(angle_bins=8)),)),
    "bins16": Recipe("bins16", "the jaw angle from 16 bins instead of continuous",
                     (("net", EquiNetConfig(angle_bins=16)),)),
    "joint": Recipe("joint", "one joint map instead of the two stages: q1's U-Net gives every pixel its own Q(phi), "
                             "no q2 (the ablation of the pixel-then-angle action)",
                    (("net", EquiNetConfig(joint=True)),)),
    "hpg": Recipe("hpg", "the paper's H-PG objective (Eq. 6) on the same networks, instead of Zhu's regression",
                  (("objective", "hpg"),)),
    "polyak": Recipe("polyak", "the learner's: equi with Polyak-averaged greedy weights (decay 0.995, as the target "
                               "networks of TD3 and SAC), chosen over equi on development seeds "
                               "(experiments/equivariant-learner)",
                     (("average", 0.995),)),
}
ONLINE = "online.safetensors"
"""The online weights of a run whose greedy weights are averaged (``average``), for its resume."""


LEARNER = "polyak"
"""The learner's recipe (chosen over equi and zhu on development seeds: experiments/equivariant-learner)."""


def equi_preset(cls: type, name: str) -> TrainEquiConfig:
    return preset(cls, name, RECIPES)


def recipe_config(name: str = LEARNER, **settings) -> TrainEquiConfig:
    """A recipe's configuration (default: the learner's), with ``settings`` over its own."""
    return RECIPES[name].applied(TrainEquiConfig, **settings)


def schedule(cfg: TrainEquiConfig, grasp: int) -> tuple[float, float]:
    """(epsilon, tau) for the grasp of index ``grasp``."""
    epsilon = max(0.0, 1.0 - grasp / cfg.epsilon_grasps) if cfg.epsilon_grasps else 0.0
    first, last = cfg.tau
    tau = first + (last - first) * min(1.0, grasp / max(1, cfg.grasps - 1))
    return epsilon, tau


def _batch(items: list[Transition], crop: int | None = None) -> tuple[torch.Tensor, ...]:
    """Images, pixels, angles and rewards of stored grasps, and with ``crop`` the crops around the pixels."""
    x = preprocess(np.stack([t.depth for t in items]))
    u = torch.tensor([t.u for t in items])
    v = torch.tensor([t.v for t in items])
    angle = torch.tensor([t.angle for t in items], dtype=torch.float32)
    reward = torch.tensor([t.reward for t in items], dtype=torch.float32)
    return (x, u, v, angle, reward) if crop is None else (x, u, v, angle, reward, crops(x, u, v, crop))


def reward_loss(model: EquiModel, items: list[Transition]) -> dict[str, torch.Tensor]:
    """The learner's objective: smooth-L1 of q1 at the grasp's pixel and of q2's Q(phi) at its angle against the
    binary reward (a joint map: of its pixel's Q(phi) at the angle)."""
    if model.net.joint:
        x, u, v, angle, reward = _batch(items)
        q = torch.nn.functional.smooth_l1_loss(fourier_q(model.coefficients_at(x, u, v), angle), reward)
        return {"loss": q, "joint_loss": q.detach()}
    x, u, v, angle, reward, c = _batch(items, model.net.crop)
    q1 = model.pixel_values(x)[torch.arange(len(items)), v, u]
    q2 = fourier_q(model.angle_coefficients(c), angle)
    pixel = torch.nn.functional.smooth_l1_loss(q1, reward)
    angular = torch.nn.functional.smooth_l1_loss(q2, reward)
    return {"loss": pixel + angular, "pixel_loss": pixel.detach(), "angle_loss": angular.detach()}


FAILED_ANGLE = math.pi / 16
"""After a failure, the angles within this of the failed one count as tried (half an 8-bin cell, Zhu's angle
step): q1's target is q2's best angle outside them."""


def q_loss(model: EquiModel, items: list[Transition], floor: float, samples: int,
           generator: torch.Generator) -> dict[str, torch.Tensor]:
    """Zhu et al.'s objective (their ASR agent's L1' + L1'' + L2) on the continuous angle:

    - L2: smooth-L1 of q2's Q(phi) at the grasp's angle against the reward;
    - L1': q1 at the grasp's pixel against the reward where it succeeded, and where it failed against q2's best
      value at that pixel away from the failed angle (a pixel is as good as its best jaw angle);
    - L1'': q1 at ``samples`` pixels drawn from softmax(q1) over the candidates against q2's best value there
      (held fixed), so that the map agrees with the angle net everywhere it might act."""
    x, u, v, angle, reward, c = _batch(items, model.net.crop)
    n, grid = len(items), model.net.angles()
    q1_map = model.pixel_values(x)
    coefficients = model.angle_coefficients(c)
    angular = torch.nn.functional.smooth_l1_loss(fourier_q(coefficients, angle), reward)
    with torch.no_grad():
        q_grid = fourier_grid(coefficients, grid)
        tried = torch.remainder(grid[None] - angle[:, None] + math.pi / 2, math.pi) - math.pi / 2
        other = q_grid.masked_fill(tried.abs() < FAILED_ANGLE, -math.inf).max(dim=1).values.clamp(0, 1)
        target = torch.where(reward > 0, reward, other)
    pixel = torch.nn.functional.smooth_l1_loss(q1_map[torch.arange(n), v, u], target)
    if samples:
        width = x.shape[-1]
        mask = torch.as_tensor(np.stack([candidates(t.depth, floor) for t in items])).reshape(n, -1)
        logits = q1_map.detach().reshape(n, -1).masked_fill(~mask, -math.inf)
        drawn = torch.multinomial(torch.softmax(logits, dim=1), samples, replacement=True, generator=generator)
        su, sv = (drawn % width).reshape(-1), (drawn // width).reshape(-1)
        with torch.no_grad():
            at = crops(x.repeat_interleave(samples, 0), su, sv, model.net.crop)
            best = fourier_grid(model.angle_coefficients(at), grid).max(dim=1).values.clamp(0, 1)
        values = q1_map.reshape(n, -1).gather(1, drawn).reshape(-1).clamp(0, 1)
        pixel = pixel + torch.nn.functional.smooth_l1_loss(values, best)
    return {"loss": pixel + angular, "pixel_loss": pixel.detach(), "angle_loss": angular.detach()}


def hpg_loss(model: EquiModel, items: list[Transition], floor: float) -> dict[str, torch.Tensor]:
    """The paper's Eq. 6 on the equivariant networks: -A log pi(p|s) - A log pi(phi|s, p), with pi(p|s) the
    softmax of q1 over the candidate pixels, pi(phi|s, p) the softmax of Q(phi) over the half-degree grid, and
    the advantage A the reward standardised over the batch (zero where all rewards are equal)."""
    x, u, v, angle, reward, c = _batch(items, model.net.crop)
    n = len(items)
    logits = model.pixel_values(x).reshape(n, -1)
    mask = torch.as_tensor(np.stack([candidates(t.depth, floor) for t in items])).reshape(n, -1)
    log_p = torch.log_softmax(logits.masked_fill(~mask, -1e9), dim=1)[torch.arange(n), v * x.shape[-1] + u]
    angles = model.net.angles()
    grid = fourier_grid(model.angle_coefficients(c), angles)
    at = torch.round((angle + math.pi / 2) / (math.pi / len(angles))).long() % len(angles)
    log_phi = torch.log_softmax(grid, dim=1)[torch.arange(n), at]
    std = reward.std() if n > 1 else torch.tensor(0.0)
    advantage = (reward - reward.mean()) / std if std > 0 else torch.zeros_like(reward)
    pixel, angular = -(advantage * log_p).mean(), -(advantage * log_phi).mean()
    return {"loss": pixel + angular, "pixel_loss": pixel.detach(), "angle_loss": angular.detach()}


class EquiTrainer:
    """The online loop's state: model, optimizer, buffer, environment, run directory and logs."""

    def __init__(self, cfg: TrainEquiConfig) -> None:
        from hybridgrasp.policies.base import PlannerContext
        from hybridgrasp.sim.env import GraspEnv

        self.cfg = cfg
        self.run = RunDir(cfg, "equi", "grasps", RUN_OPTIONS)
        torch.manual_seed(cfg.seed)
        self.model = EquiModel(cfg.net)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.env = GraspEnv(cfg.objects, cfg.sim)
        self.planner = EquiPlanner(PlannerContext(self.env.camera, cfg.sim.gripper), model=self.model)
        self.logs = SegmentLogs(cfg.out, cfg.sim, {"config": json.dumps(_jsonable(cfg)), "command": "train equi"})
        start = self.run.start(self.model, self.optimizer)
        self.average: dict[str, torch.Tensor] | None = None
        """The Polyak-averaged weights (``cfg.average``), in the training mode's state-dict keys."""
        if cfg.average:
            self.average = {k: v.detach().clone() for k, v in self.model.state_dict().items()}
            if start is not None:
                from hybridgrasp.policies.checkpoint import load_weights

                load_weights(cfg.out, self.model, ONLINE)  # the run's model.safetensors held the average
        self.grasps = start or 0
        self.rounds = int(self.run.state.get("rounds", 0)) if start is not None else 0
        self.seconds = float(self.run.state.get("seconds", 0.0)) if start is not None else 0.0
        shape = self.env.camera.shape
        self.buffer = ReplayBuffer.load(cfg.out, shape, self.grasps) if start is not None else ReplayBuffer(shape)
        self.pending: list[Path] = []
        """Snapshots not yet evaluated."""
        from hybridgrasp.sim.config import logged_sim

        self.logged_env = logged_sim(cfg.sim)
        if start is None:
            self.run.prepare()

    def grasp(self, depth: np.ndarray):
        """Draw one grasp, execute it, store it and learn from it; returns the env's step and the plan."""
        cfg, g = self.cfg, self.grasps
        epsilon, tau = schedule(cfg, g)
        self.model.eval()
        seen = check_depth(depth, self.planner.camera)  # holes (a sensor's, a reprojection's) filled, as planned on
        plan = self.planner.act(seen, np.random.default_rng([cfg.seed, g, 1]), epsilon, tau)
        action = {"position": plan.grasp.index(depth.shape[1]), "angle": np.array([plan.grasp.angle], np.float32)}
        step = self.env.step(action)
        self.buffer.add(Transition(seen, plan.grasp.u, plan.grasp.v, plan.grasp.angle, float(step[1] > 0)))
        self.grasps += 1
        losses = self.update() if len(self.buffer) >= cfg.train_after else {}
        return step, plan, {"epsilon": epsilon, "tau": tau, **{k: float(v.detach()) for k, v in losses.items()}}

    def update(self) -> dict[str, torch.Tensor]:
        """One Adam step on the newest grasp and batch - 1 drawn uniformly, each augmented."""
        cfg, rng = self.cfg, np.random.default_rng([self.cfg.seed, self.grasps, 2])
        items = self.buffer.items
        picked = [items[-1]] + [items[int(i)] for i in rng.integers(len(items), size=cfg.batch - 1)]
        if cfg.augment:
            picked = [random_augment(t, rng) for t in picked]
        self.model.train()
        if cfg.objective == "q":
            generator = torch.Generator().manual_seed(int(rng.integers(2 ** 62)))
            losses = q_loss(self.model, picked, self.planner.floor, cfg.pixel_samples, generator)
        elif cfg.objective == "reward":
            losses = reward_loss(self.model, picked)
        else:
            losses = hpg_loss(self.model, picked, self.planner.floor)
        self.optimizer.zero_grad()
        losses["loss"].backward()
        if cfg.grad_clip:
            for p in self.model.parameters():
                if p.grad is not None:
                    p.grad.clamp_(-cfg.grad_clip, cfg.grad_clip)
        self.optimizer.step()
        if self.average is not None:
            with torch.no_grad():
                for k, w in self.model.state_dict().items():
                    a = self.average[k]
                    a.lerp_(w, 1.0 - cfg.average) if a.is_floating_point() else a.copy_(w)
        return losses

    def greedy_state(self) -> dict[str, torch.Tensor]:
        """The weights the greedy policy plans with: the averaged ones, or the online ones."""
        if self.average is not None:
            return self.average
        self.model.train()  # the training mode's keys (e2cnn's eval mode adds its expanded filters)
        return self.model.state_dict()

    def round(self, end: int) -> tuple[list, dict]:
        """One training round (or its part up to grasp ``end``): its Episode record and its figures."""
        from hybridgrasp.collect.rollout import episode_seed
        from hybridgrasp.logs.records import WORLD_KEYS, Episode, Step

        scene = episode_seed(self.cfg.seed, self.rounds)
        depth, info = self.env.reset(seed=scene)
        steps, done, rows = [], False, []
        while not done and self.grasps < end:
            before = time.perf_counter()
            (next_depth, reward, terminated, truncated, after), plan, row = self.grasp(depth)
            self.seconds += time.perf_counter() - before
            steps.append(Step(step=len(steps), grasp=plan.grasp, source=plan.source, reward=reward,
                              success=after["success"], failure=after["failure"], object_name=after["object"],
                              objects=info["objects"], world=tuple(after["grasp_world"][k] for k in WORLD_KEYS),
                              sim_time=self.env.world.sim_time, depth=depth))
            rows.append({"grasps": self.grasps - 1, "success": bool(after["success"]), **row})  # learnt from before it
            depth, info, done = next_depth, after, terminated or truncated
            self.snapshot_if_due()
        episode = Episode(self.rounds, scene, self.env.episode_objects, tuple(steps), planner="equi",
                          object_set=self.env.object_set.source, iteration=self.grasps, env=self.logged_env,
                          cleared=info.get("cleared", ()), lost=info.get("lost", ()),
                          left_out=info.get("left_out", ()), outside=info.get("outside", ()))
        self.rounds += 1
        return [episode], rows

    def snapshot_if_due(self) -> None:
        """The weights after each ``snapshot_every`` grasps, kept in grasps-NNNNN/ with the run's settings."""
        if self.grasps % self.cfg.snapshot_every == 0 or self.grasps == self.cfg.grasps:
            from hybridgrasp.policies.checkpoint import save_weights

            folder = self.cfg.out / f"grasps-{self.grasps:05d}"
            save_weights(folder, self.greedy_state(), {**model_config(self.model), "grasps": self.grasps})
            for name in ("train_config.json", "objects.json"):
                (folder / name).write_bytes((self.cfg.out / name).read_bytes())
            self.pending.append(folder)

    def checkpoint(self) -> None:
        self.buffer.save(self.cfg.out)
        online = {ONLINE: self.model.state_dict()} if self.average is not None else None  # the averaged: the run's
        self.run.checkpoint(self.model, self.optimizer, self.grasps,
                            {**model_config(self.model), "rounds": self.rounds},
                            extra={"rounds": self.rounds, "seconds": self.seconds}, weights=self.greedy_state(),
                            also=online)


def _jsonable(cfg) -> dict:
    from hybridgrasp.config import to_jsonable

    return to_jsonable(cfg)


def evaluate_snapshot(cfg: TrainEquiConfig, folder: Path) -> dict:
    """Greedy rounds of the weights in ``folder`` on the evaluation objects and seeds: GSR and DR."""
    from hybridgrasp.collect.rollout import RolloutSpec, run_episodes
    from hybridgrasp.logs.records import clutter_metrics

    spec = RolloutSpec("equi", cfg.eval_objects, cfg.sim, cfg.eval_seed, checkpoint=folder, keep_images=False)
    metrics = clutter_metrics(run_episodes(spec, list(range(cfg.eval_rounds))))
    return {"eval_gsr": metrics["gsr"], "eval_dr": metrics["dr"]}


def train_equi(cfg: TrainEquiConfig) -> dict:
    from tqdm import tqdm

    trainer = EquiTrainer(cfg)
    end = cfg.grasps if cfg.stop_after is None else min(cfg.grasps, cfg.stop_after)
    bar = tqdm(total=cfg.grasps, initial=trainer.grasps, desc="train equi", unit="grasp", disable=not cfg.progress,
               mininterval=1.0)
    trainer.logs.open(trainer.grasps)
    if trainer.grasps == 0:
        trainer.snapshot_if_due()  # the untrained weights: the learning curve's first point
    next_checkpoint = (trainer.grasps // cfg.checkpoint_every + 1) * cfg.checkpoint_every
    try:
        while trainer.grasps < end:
            before = trainer.grasps
            episodes, rows = trainer.round(cfg.grasps)  # --stop-after ends the run at a round's end
            trainer.logs.write(episodes)
            for row in rows:
                trainer.run.append({**row, "round": trainer.rounds - 1})
            bar.update(trainer.grasps - before)
            if trainer.grasps >= next_checkpoint or trainer.grasps >= end:
                trainer.logs.close()
                trainer.checkpoint()
                next_checkpoint = (trainer.grasps // cfg.checkpoint_every + 1) * cfg.checkpoint_every
                if trainer.grasps < end:
                    trainer.logs.open(trainer.grasps)
            for folder in trainer.pending if cfg.eval_rounds else ():
                result = evaluate_snapshot(cfg, folder)
                trainer.run.append({"grasps": int(folder.name.split("-")[1]), **result,
                                    "train_seconds": round(trainer.seconds, 1)})
            trainer.pending = []
    finally:
        trainer.logs.close()
        trainer.env.close()
        bar.close()
    write_learning_curve(cfg.out)
    rows = trainer.run.metrics()
    attempts = [r for r in rows if "success" in r]
    evals = [r for r in rows if "eval_gsr" in r]
    return {"out": str(cfg.out), "grasps": trainer.grasps, "rounds": trainer.rounds,
            "train_seconds": round(trainer.seconds, 1),
            "train_success_last_200": (sum(r["success"] for r in attempts[-200:]) / max(1, len(attempts[-200:]))),
            "evaluations": [{k: r[k] for k in ("grasps", "eval_gsr", "eval_dr")} for r in evals]}


def write_learning_curve(run: Path) -> None:
    """``curve.png``: the greedy policy's GSR and DR on the evaluation rounds, and the training grasps' success
    (a running mean of 100), against the grasps learnt from."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for line in (Path(run) / "metrics.jsonl").read_text().splitlines() if line.strip()]
    attempts = np.array([r["success"] for r in rows if "success" in r], dtype=float)
    evals = [r for r in rows if "eval_gsr" in r]
    fig, ax = plt.subplots(figsize=(6, 4))
    if attempts.size:
        window = min(100, attempts.size)
        running = np.convolve(attempts, np.ones(window) / window, mode="valid")
        ax.plot(np.arange(window, attempts.size + 1), 100 * running, color="0.6", label="training grasps (mean of 100)")
    if evals:
        ax.plot([r["grasps"] for r in evals], [100 * r["eval_gsr"] for r in evals], "o-", label="greedy GSR")
        ax.plot([r["grasps"] for r in evals], [100 * r["eval_dr"] for r in evals], "s--", label="greedy DR")
    ax.set_xlabel("own grasps learnt from")
    ax.set_ylabel("%")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    ax.set_title(Path(run).name)
    fig.tight_layout()
    fig.savefig(Path(run) / "curve.png", dpi=120)
    plt.close(fig)


def run(cfg: TrainEquiConfig) -> tuple[dict, str]:
    result = train_equi(cfg)
    lines = [f"train equi: {result['grasps']} grasps in {result['rounds']} rounds, "
             f"{result['train_seconds'] / 60:.1f} min of training (evaluation excluded) -> {result['out']}",
             f"  success of the last {min(200, result['grasps'])} training grasps: "
             f"{100 * result['train_success_last_200']:.1f} %"]
    lines += [f"  after {e['grasps']} grasps: greedy GSR {100 * e['eval_gsr']:.1f} %, DR {100 * e['eval_dr']:.1f} %"
              for e in result["evaluations"]]
    return result, "\n".join(lines)


__all__ = ["LEARNER", "TrainEquiConfig", "hpg_loss", "recipe_config", "q_loss", "schedule", "train_equi"]
