"""``hybridgrasp train hpg|vpg``: the paper's hybrid policy gradient (sections 3, 4.2) and its Vanilla-PG
baseline, trained online in the simulated bin with heuristic epsilon-greedy exploration.

Each iteration collects ``batch`` grasps with the current policy (K worker processes), records them to the
run's MCAP log, and takes one REINFORCE step (Eq. 4-5). H-PG uses the reward-to-go advantage (Eq. 6) for the
first 10 % of iterations, then freezes the encoder and centres the advantage on the batch mean (Eq. 7),
updating only the two actor heads; Vanilla-PG uses Eq. 6 throughout.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from hybridgrasp.config import Validated, require_choice, require_int, require_positive
from hybridgrasp.sim.config import SimConfig


@dataclass(frozen=True)
class TrainPGConfig(Validated):
    """Train the hybrid policy online (H-PG or Vanilla-PG); checkpoints, curves and MCAP logs in --out."""

    out: Path = Path("runs/hpg")
    """Run directory."""
    iterations: int = 1500
    """Policy-gradient iterations (paper: 1500)."""
    batch: int = 16
    """Grasps collected per iteration (the paper does not say; ours)."""
    lr: float = 3e-4
    """Adam learning rate (the paper does not say; ours)."""
    frozen_lr: float | None = None
    """H-PG: learning rate of the heads after the switch (default: --lr). The second phase's centred
    advantages are noisy, and Adam's step does not shrink with the signal (docs/results.md)."""
    objects: str = "builtin"
    """Object set: builtin or a directory laid out as <name>/model.urdf."""
    upsample: str = "transposed"
    """Encoder upsampling: 'transposed' (the paper's stride-2 3x3 transposed convolutions) or 'resize'
    (nearest doubling + 3x3 convolution: our deviation, no lattice artefacts; docs/hpg.md)."""
    angle: str = "tanh"
    """Angle mean M_phi: 'tanh' ((pi/2) tanh of one channel, bounded), 'wrap' (one channel read as an angle on
    the circle of jaw lines; measured worse) or 'vector' (two channels (cos 2phi, sin 2phi), our deviation;
    docs/hpg.md)."""
    angle_step: str = "score"
    """Weight of the angle term in the update: 'score' (Eq. 4 as written: log pi(phi|s, p), whose gradient
    grows as 1/sigma^2) or 'natural' (that term times sigma^2: the natural gradient of the Normal mean, an
    angle error in radians; docs/hpg.md)."""
    angle_weight: float = 1.0
    """A further factor on the angle term's weight (after --angle-step): above 1 the shared encoder's
    gradient leans towards the angle (our addition; 1 is Eq. 4's balance)."""
    angle_target: str = "pixel"
    """Where the update's angle term reads M_phi: 'pixel' (Eq. 4: at the grasp's pixel alone) or 'footprint'
    (averaged over the grasp's jaw footprint, ~7 x 6 px, GGCNN's dense angle target; our deviation:
    docs/hpg.md). The position term is Eq. 4's either way."""
    augment: bool = False
    """Mirror and quarter-turn each grasp of a batch at random before the update (the square bin's eight
    symmetries, as GGCNN's training does; our addition, the paper does not say)."""
    workers: int = 1
    """Worker processes collecting grasps."""
    seed: int = 0
    """Seed of initialisation, training scenes and sampling."""
    switch_fraction: float = 0.1
    """H-PG: after this fraction of iterations the encoder freezes and Eq. 7 replaces Eq. 6 (paper: 150/1500)."""
    explore_fraction: float = 0.3
    """Epsilon decays linearly from 1 to --epsilon-end over this fraction of iterations (paper: 30 %)."""
    epsilon_end: float = 0.05
    """Exploration rate after the decay (paper: 0.05)."""
    sigma_start: float = 0.4
    """Standard deviation of the angle (radians) at the start; scheduled, not learned."""
    sigma_end: float = 0.1
    """Standard deviation of the angle once exploration has decayed."""
    eval_every: int = 10
    """Evaluate the greedy policy every this many iterations."""
    eval_episodes: int = 20
    """Evaluation grasps each time, on fixed seeds disjoint from the training seeds."""
    eval_seed: int = 1_000_003
    """Base seed of the evaluation scenes (training scenes use --seed)."""
    checkpoint_every: int = 10
    """Checkpoint every this many iterations: a kill loses at most this many."""
    from_batches: Path | None = None
    """Train offline from a `dataset pg` directory instead of collecting."""
    pretrain_batches: Path | None = None
    """Run the first phase (the iterations before the switch: reward-to-go, ε near 1) from a `dataset pg`
    directory of logged heuristic grasps instead of collecting it; the later iterations collect online."""
    pretrain_batch: int | None = None
    """Rows per offline iteration of --pretrain-batches (default: --batch)."""
    branch_from: Path | None = None
    """Start from RUN's first phase (its checkpoint at the switch, kept in RUN/first-phase/) instead of
    training it again. The first phase is the same for H-PG and Vanilla-PG (Eq. 6, the encoder learning), so
    runs branched from one first phase differ only after the switch. RUN's settings must be this run's."""
    resume: bool = False
    """Continue from the last checkpoint of --out."""
    stop_after: int | None = None
    """Stop after this many iterations (checkpointed) as if interrupted; --resume continues the run."""
    rerun: bool = False
    """Also stream the curves and sample probability maps to <out>/training.rrd (open it with `rerun`)."""
    progress: bool = True
    """Show a progress bar on stderr."""
    json: bool = False
    """Print the final figures as one JSON object on stdout."""
    sim: SimConfig = field(default_factory=SimConfig)
    """Simulator parameters."""

    def validate(self) -> None:
        from hybridgrasp.policies.hpg import ANGLE_MEANS, UPSAMPLING
        from hybridgrasp.train.pg_update import ANGLE_STEPS, ANGLE_TARGETS

        require_choice("angle", self.angle, ANGLE_MEANS)
        require_choice("angle_step", self.angle_step, ANGLE_STEPS)
        require_choice("angle_target", self.angle_target, ANGLE_TARGETS)
        require_choice("upsample", self.upsample, UPSAMPLING)
        for name in ("iterations", "batch", "eval_every", "eval_episodes", "checkpoint_every"):
            require_int(name, getattr(self, name), 1)
        require_int("workers", self.workers, 1, 64)
        require_int("seed", self.seed, 0)
        require_positive("lr", self.lr)
        require_positive("angle_weight", self.angle_weight)
        if self.frozen_lr is not None:
            require_positive("frozen_lr", self.frozen_lr)
        require_positive("sigma_start", self.sigma_start)
        require_positive("sigma_end", self.sigma_end)
        for name in ("switch_fraction", "explore_fraction", "epsilon_end"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.from_batches is not None and self.pretrain_batches is not None:
            raise ValueError("from_batches trains wholly offline; pretrain_batches only the first phase: pass one")
        if self.pretrain_batch is not None:
            require_int("pretrain_batch", self.pretrain_batch, 1)
        if self.stop_after is not None:
            require_int("stop_after", self.stop_after, 1)
        if self.eval_seed == self.seed:
            raise ValueError("eval_seed must differ from seed, so evaluation scenes never repeat training ones")


def offline_batch(cfg: TrainPGConfig) -> int:
    """Rows per offline iteration."""
    return cfg.pretrain_batch if cfg.pretrain_batches is not None and cfg.pretrain_batch else cfg.batch


def switch_iteration(cfg: TrainPGConfig) -> int:
    """First iteration of H-PG's second phase (frozen encoder, Eq. 7)."""
    return round(cfg.switch_fraction * cfg.iterations)


def epsilon(cfg: TrainPGConfig, iteration: int) -> float:
    """1 decaying linearly to epsilon_end over the first explore_fraction of iterations, then constant."""
    span = cfg.explore_fraction * cfg.iterations
    if span <= 0:
        return cfg.epsilon_end
    return max(cfg.epsilon_end, 1.0 - (1.0 - cfg.epsilon_end) * iteration / span)


def sigma(cfg: TrainPGConfig, iteration: int) -> float:
    """Angle standard deviation, scheduled alongside epsilon."""
    span = cfg.explore_fraction * cfg.iterations
    frac = min(1.0, iteration / span) if span > 0 else 1.0
    return cfg.sigma_start + (cfg.sigma_end - cfg.sigma_start) * frac
