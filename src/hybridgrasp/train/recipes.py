"""``train hpg|vpg`` settings, and recipes: named, frozen sets of them (``--recipe paper|ours|clutter``).

A recipe sets the defaults; any option given on the command line overrides it, and the run's
``train_config.json`` records both the recipe's name and every resolved setting. ``reproduce --recipe``
trains with the same recipes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hybridgrasp.collect.backends import BackendOptions
from hybridgrasp.config import Hidden, RunOptions, Validated, require_choice, require_int, require_positive
from hybridgrasp.errors import UserError
from hybridgrasp.sim.config import SimConfig

ANGLE_STEPS = ("score", "natural")
ANGLE_TARGETS = ("pixel", "footprint")
BASELINES = ("batch", "step")


@dataclass(frozen=True)
class Recipe:
    """A named set of training settings; the fields it does not name keep their defaults."""

    name: str
    summary: str
    settings: tuple[tuple[str, Any], ...] = ()

    def applied(self, cls: type, **overrides) -> Any:
        """A ``cls`` config with this recipe's settings (those ``cls`` has), then ``overrides``; a recipe file's
        setting that is no field of any trainer is an error naming it."""
        names = {f.name for f in dataclasses.fields(cls)}
        if self.name.endswith(".json"):
            unknown = sorted(k for k, _ in self.settings if k not in names and k not in _ALL_SETTINGS)
            if unknown:
                raise UserError(f"recipe {self.name}: {', '.join(unknown)} is not a setting (--print-config lists "
                                "them)")
        defaults = {f.name: f.default if f.default is not dataclasses.MISSING else f.default_factory()
                    for f in dataclasses.fields(cls)
                    if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING}
        settings = {k: _coerce(defaults.get(k), v) for k, v in self.settings if k in names}
        return cls(**{**settings, "recipe": self.name, **overrides})


RECIPES = {
    "paper": Recipe("paper", "sections 3-4 as written: online from scratch, the paper's network and Eq. 4, "
                             "switch after 10 % of 1500 iterations"),
    "ours": Recipe(
        "ours", "docs/hpg.md's recommended recipe: the first phase (60 % of 1000 iterations) offline on logged "
                "heuristic grasps (--pretrain-batches), the vector angle head read over the jaw footprint, the "
                "natural angle step, resize upsampling, the heads at 3e-5 after the switch, Eq. 7's mean taken per "
                "attempt number in clutter rounds (the same as Eq. 7 on single objects)",
        (("angle", "vector"), ("angle_target", "footprint"), ("angle_step", "natural"), ("upsample", "resize"),
         ("frozen_lr", 3e-5), ("baseline", "step"), ("switch_fraction", 0.6), ("iterations", 1000), ("eval_every", 100),
         ("eval_episodes", 32), ("pretrain_batch", 64))),
}
RECIPES["clutter"] = Recipe(
    "clutter", "docs/hpg.md's recipe for clutter rounds (--sim.scene.layout pile|packed): ours, 500 offline "
               "iterations or 4 passes over the rows if longer (1500 on 24 k rows), then 150 online ones of 8 "
               "rounds collected with the heads held, and at the end one step of the position head on each grasp's "
               "own reward to KL 10 (trust_kl 10, frozen_gamma 0; KL 10 chosen over 3, 5, 20 and 40 on "
               "development seeds)",
    tuple({**dict(RECIPES["ours"].settings), "iterations": 650, "switch_fraction": 500 / 650, "batch": 8,
           "eval_every": 50, "eval_episodes": 16, "trust_kl": 10.0, "frozen_gamma": 0.0,
           "first_phase_passes": 4.0}.items()))


def _coerce(default: Any, value: Any) -> Any:
    """A recipe file's JSON value as the setting's type: an object into the nested config it sets (its other
    fields kept), a list into a tuple."""
    if dataclasses.is_dataclass(default) and isinstance(value, dict):
        known = {f.name for f in dataclasses.fields(default)}
        if unknown := sorted(set(value) - known):
            raise UserError(f"recipe setting {', '.join(unknown)} is not a field of {type(default).__name__}")
        return dataclasses.replace(default, **{k: _coerce(getattr(default, k), v) for k, v in value.items()})
    if isinstance(default, tuple) and isinstance(value, list):
        return tuple(value)
    return value


def recipe(name: str, registry: dict[str, Recipe] | None = None) -> Recipe:
    """The recipe ``name`` of ``registry`` (``train hpg|vpg``'s by default), or a recipe file: a JSON object of
    settings (``{"base": "ours", "frozen_lr": 1e-5}``: another recipe's settings, then these)."""
    registry = RECIPES if registry is None else registry
    if name.endswith(".json"):
        return recipe_file(Path(name), registry)
    if name not in registry:
        raise UserError(f"unknown recipe {name!r} (known: {', '.join(registry)}, or a FILE.json of settings)")
    return registry[name]


def recipe_file(path: Path, registry: dict[str, Recipe]) -> Recipe:
    import json

    try:
        settings = json.loads(path.read_text())
    except OSError as exc:
        raise UserError(f"recipe {path}: {exc.strerror.lower() if exc.strerror else exc}") from None
    except json.JSONDecodeError as exc:
        raise UserError(f"recipe {path} is not valid JSON ({exc.msg}, line {exc.lineno})") from None
    if not isinstance(settings, dict):
        raise UserError(f"recipe {path} must be a JSON object of settings")
    base = settings.pop("base", None)
    inherited = dict(recipe(base, registry).settings) if base is not None else {}
    return Recipe(str(path), f"the settings in {path}", tuple({**inherited, **settings}.items()))


def preset(cls: type, name: str, registry: dict[str, Recipe] | None = None) -> Any:
    """The CLI's defaults for ``--recipe name``. The scene's sizes that follow its layout (objects per round,
    attempts per round) are left unset, so that ``--sim.scene.layout pile`` gives 5-object rounds as it does
    without a recipe (a built config has them resolved for the default single layout)."""
    cfg = recipe(name, registry).applied(cls)
    for key in ("num_objects", "max_steps"):  # the CLI's defaults only: tyro builds a new SceneConfig from them
        object.__setattr__(cfg.sim.scene, key, None)
    return cfg


@dataclass(frozen=True)
class PGConfig(Validated, BackendOptions, RunOptions):
    """What H-PG and Vanilla-PG share: the network, the update's angle term, exploration, the run."""

    recipe: str = "paper"
    """Named settings: paper (sections 3-4 as written), ours (docs/hpg.md) or clutter (ours for clutter rounds, with
    the online phase as one trust_kl step: docs/hpg.md), or a FILE.json of settings; the options below override
    them, --print-config shows every setting."""
    out: Path = Path("runs/hpg")
    """Run directory."""
    iterations: int = 1500
    """Policy-gradient iterations (paper: 1500)."""
    batch: int = 16
    """Episodes collected per iteration (the paper does not say; ours): one grasp each on single objects, a
    whole round each with --sim.scene.layout pile|packed."""
    lr: Hidden[float] = 3e-4
    """Adam learning rate (the paper does not say; ours)."""
    gamma: Hidden[float] = 1.0
    """Discount of the return over a clutter round's remaining attempts: 1 is the paper's undiscounted
    reward-to-go (section 3); below 1 the discounted variant. Single-object episodes have one step: no effect."""
    objects: str = "builtin"
    """Object set: builtin, random-train, random-test (pybullet's procedural objects, split) or a directory laid
    out as <name>/model.urdf."""
    upsample: Hidden[str] = "transposed"
    """Encoder upsampling: 'transposed' (the paper's stride-2 3x3 transposed convolutions) or 'resize'
    (nearest doubling + 3x3 convolution: our deviation, no lattice artefacts; docs/hpg.md)."""
    angle: Hidden[str] = "tanh"
    """Angle mean M_phi: 'tanh' ((pi/2) tanh of one channel, the paper's bounded mean) or 'vector' (two
    channels (cos 2phi, sin 2phi), our deviation; docs/hpg.md)."""
    angle_step: Hidden[str] = "score"
    """Weight of the angle term in the update: 'score' (Eq. 4 as written: log pi(phi|s, p), whose gradient
    grows as 1/sigma^2) or 'natural' (that term times sigma^2: the natural gradient of the Normal mean)."""
    angle_target: Hidden[str] = "pixel"
    """Where the update's angle term reads M_phi: 'pixel' (Eq. 4: at the grasp's pixel alone) or 'footprint'
    (averaged over the grasp's jaw footprint, GGCNN's dense angle target; our deviation, docs/hpg.md)."""
    workers: int = 1
    """Worker processes collecting grasps (one: in this process, the weights handed over in memory)."""
    seed: int = 0
    """Seed of initialisation, training scenes and sampling."""
    explore_fraction: Hidden[float] = 0.3
    """Epsilon decays linearly from 1 to --epsilon-end over this fraction of iterations (paper: 30 %)."""
    epsilon_end: Hidden[float] = 0.05
    """Exploration rate after the decay (paper: 0.05)."""
    sigma_start: Hidden[float] = 0.4
    """Standard deviation of the angle (radians) at the start; scheduled, not learned."""
    sigma_end: Hidden[float] = 0.1
    """Standard deviation of the angle once exploration has decayed."""
    eval_every: int = 10
    """Evaluate the greedy policy every this many iterations."""
    eval_episodes: int = 20
    """Evaluation grasps each time, on fixed seeds disjoint from the training seeds."""
    eval_seed: Hidden[int] = 1_000_003
    """Base seed of the evaluation scenes (training scenes use --seed)."""
    checkpoint_every: Hidden[int] = 10
    """Checkpoint every this many iterations: a kill loses at most this many."""
    branch_from: Path | None = None
    """Start from an H-PG run's first phase (its checkpoint at the switch, kept in RUN/first-phase/) instead of
    training it again: runs branched from one first phase differ only after the switch. RUN's settings must
    be this run's."""
    sim: SimConfig = field(default_factory=SimConfig)
    """Simulator parameters."""

    def validate(self) -> None:
        from hybridgrasp.policies.hpg import ANGLE_MEANS, UPSAMPLING

        if not self.recipe.endswith(".json"):
            require_choice("recipe", self.recipe, tuple(RECIPES))
        require_choice("angle", self.angle, ANGLE_MEANS)
        require_choice("angle_step", self.angle_step, ANGLE_STEPS)
        require_choice("angle_target", self.angle_target, ANGLE_TARGETS)
        require_choice("upsample", self.upsample, UPSAMPLING)
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
        for name in ("iterations", "batch", "eval_every", "eval_episodes", "checkpoint_every"):
            require_int(name, getattr(self, name), 1)
        require_int("workers", self.workers, 1, 64)
        self.validate_backend()
        require_int("seed", self.seed, 0)
        for name in ("lr", "sigma_start", "sigma_end"):
            require_positive(name, getattr(self, name))
        for name in ("explore_fraction", "epsilon_end"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        self.validate_run_options()
        if self.eval_seed == self.seed:
            raise ValueError("eval_seed must differ from seed, so evaluation scenes never repeat training ones")


@dataclass(frozen=True)
class TrainVPGConfig(PGConfig):
    """Train the hybrid policy online with Vanilla-PG (Eq. 6 throughout); checkpoints, curves and MCAP logs
    in --out."""


@dataclass(frozen=True)
class TrainHPGConfig(PGConfig):
    """Train the hybrid policy with H-PG (Eq. 6, then the encoder frozen and Eq. 7); checkpoints, curves and
    MCAP logs in --out."""

    switch_fraction: Hidden[float] = 0.1
    """After this fraction of iterations the encoder freezes and Eq. 7 replaces Eq. 6 (paper: 150/1500)."""
    frozen_lr: Hidden[float | None] = None
    """Learning rate of the heads after the switch (default: --lr). The second phase's centred advantages are
    noisy, and Adam's step does not shrink with the signal (experiments/NOTEBOOK.md)."""
    frozen_gamma: Hidden[float | None] = None
    """Discount of the return after the switch (default: --gamma): 0 credits each clutter grasp with its own
    reward only, a per-grasp credit with far less noise than the round's reward-to-go (experiments/NOTEBOOK.md)."""
    baseline: Hidden[str] = "batch"
    """What Eq. 7 subtracts from each return after the switch: 'batch' (the batch's mean, as written) or 'step'
    (the batch's mean at the same attempt number of a round: a time-dependent baseline for clutter rounds; the
    same as 'batch' on single objects)."""
    trust_kl: Hidden[float | None] = None
    """After the switch, hold the first phase's heads while the online iterations collect their rounds, then at
    the last iteration move the position head once along the mean gradient of Eq. 5 over all of them (under
    --frozen-gamma and --baseline), as far as this mean KL (nats) of its position map from the first phase's:
    one trust-region step on the whole online phase instead of one noisy step per batch (--frozen-lr is not
    used; docs/hpg.md)."""
    pretrain_batches: str | None = None
    """Run the first phase (the iterations before the switch: reward-to-go, epsilon near 1) from a `dataset pg`
    directory (a path or a URL) of logged heuristic grasps instead of collecting it; the later iterations collect
    online."""
    pretrain_batch: Hidden[int | None] = None
    """Rows per offline iteration of --pretrain-batches (default: --batch)."""
    first_phase_passes: Hidden[float | None] = None
    """With --pretrain-batches: the logged first phase lasts at least this many passes over the batches' rows (to
    the nearest multiple of --eval-every), where the switch would come sooner; the online iterations after it and
    the span of the exploration's decay, in iterations, stay as they were. The run records the lengthened
    --iterations, --switch-fraction and --explore-fraction (the clutter recipe: 4 passes; docs/hpg.md)."""

    def validate(self) -> None:
        super().validate()
        if not 0.0 <= self.switch_fraction <= 1.0:
            raise ValueError(f"switch_fraction must be in [0, 1], got {self.switch_fraction}")
        require_choice("baseline", self.baseline, BASELINES)
        if self.frozen_lr is not None:
            require_positive("frozen_lr", self.frozen_lr)
        if self.frozen_gamma is not None and not 0.0 <= self.frozen_gamma <= 1.0:
            raise ValueError(f"frozen_gamma must be in [0, 1], got {self.frozen_gamma}")
        if self.trust_kl is not None:
            require_positive("trust_kl", self.trust_kl)
        if self.pretrain_batch is not None:
            require_int("pretrain_batch", self.pretrain_batch, 1)
        if self.first_phase_passes is not None:
            require_positive("first_phase_passes", self.first_phase_passes)
        if self.recipe == "ours" and self.pretrain_batches is None and self.branch_from is None:
            raise ValueError("the ours recipe runs its first phase offline: give --pretrain-batches DIR (a "
                             "`dataset pg` directory of heuristic grasps)")



_ALL_SETTINGS = {f.name for cls in (TrainHPGConfig, TrainVPGConfig) for f in dataclasses.fields(cls)}
