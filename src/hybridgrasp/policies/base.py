"""One planner protocol for every method, and the registry that maps names to planners."""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from hybridgrasp.errors import UserError
from hybridgrasp.sim.camera import Camera
from hybridgrasp.sim.config import GripperConfig
from hybridgrasp.sim.grasp import Grasp, GraspOutcome, Tried, wrap_angle
from hybridgrasp.sim.views import fill_holes


@dataclass(frozen=True)
class GraspPlan:
    """A planned grasp and, where the method has them, the H x W maps that explain it."""

    grasp: Grasp
    position_probability: np.ndarray | None = None
    """Probability (or normalised score) of each pixel being chosen; sums to 1 where present."""
    angle: np.ndarray | None = None
    """The jaw angle the planner would use at each pixel, in radians."""
    source: str = "policy"
    """Who chose the grasp: the policy, or the exploration planner during epsilon-greedy training."""
    tried: tuple[Tried, ...] = ()
    """A look-ahead planner's probes of this image, in the order it tried them (``search``: the chosen grasp among
    them; ``dagger``: ``search``'s, up to the first that lifts, of the image its learner then grasped in)."""
    sampled: bool = False
    """The grasp was drawn from the maps (a sampling planner's pixel, and angle noise about the map's angle) rather
    than taken as their best: ``avoid_retry`` then draws again instead of taking the next best."""


@dataclass(frozen=True)
class Weights:
    """A learned planner's weights for the next episodes: in memory for a planner in this process, or a run
    directory (``model.safetensors``) that planners in worker processes load from."""

    version: int
    """Planners reload only when the version changes."""
    state: Mapping[str, Any] | None = None
    """The network's state dict (in-process rollouts)."""
    run: Path | None = None
    """A directory holding them (worker processes)."""
    handle: Any = None
    """A backend's reference to them (Ray's object store); the backend resolves it to ``state``."""


@dataclass(frozen=True)
class PlannerSettings:
    """What a rollout tells its planner before a batch of episodes; a planner ignores what does not apply."""

    epsilon: float = 0.0
    """Probability that the exploration planner (the heuristic) chooses the grasp instead (section 3)."""
    sigma: float | None = None
    """Standard deviation of a hybrid policy's sampled angle (None: unchanged)."""
    greedy: bool = False
    """Take the best pixel and the mean angle instead of sampling (evaluation)."""
    weights: Weights | None = None
    """New weights for a learned planner (None: unchanged)."""


@runtime_checkable
class Planner(Protocol):
    """``plan(depth, rng) -> GraspPlan``; privileged planners also read the segmentation mask. Planners that
    act differently while training (exploration, new weights) read ``configure``'s settings; subclassing
    ``Planner`` gives the others a ``configure`` that ignores them."""

    name: str

    def plan(self, depth: np.ndarray, rng: np.random.Generator, *,
             segmentation: np.ndarray | None = None) -> GraspPlan: ...

    def configure(self, settings: PlannerSettings) -> None:
        """Settings for the episodes to come (a planner without training-time behaviour ignores them)."""


Probe = Callable[[Grasp], GraspOutcome]
"""The simulator's look-ahead: what executing a grasp on the current scene would give, the scene left as it is."""


@runtime_checkable
class Probing(Protocol):
    """A privileged planner that tries grasps in the simulator before it chooses (``search``); whoever runs it
    in an environment binds that environment's ``probe`` first."""

    def bind_probe(self, probe: Probe) -> None: ...


@dataclass(frozen=True)
class PlannerContext:
    """What a planner factory may use: the camera, the gripper, and an optional checkpoint."""

    camera: Camera
    gripper: GripperConfig
    checkpoint: Path | None = None
    sample: bool = False
    """Learned planners sample the pixel from their probability map instead of taking its best pixel."""


SAMPLING_PLANNERS = ("hpg", "vpg", "ggcnn", "dagger")
"""The planners that read ``PlannerContext.sample`` (the others plan as they always do; dagger through its
learner)."""


def check_sampling(policies) -> None:
    """Raise ValueError where a planner asked to sample does not (sampling would silently change nothing)."""
    other = sorted({p for p in policies if p not in SAMPLING_PLANNERS})
    if other:
        raise ValueError(f"sample changes nothing for the {', '.join(other)} planner (it has no greedy choice to "
                         f"trade for a draw from its map; those that have: {', '.join(SAMPLING_PLANNERS)})")


def check_avoid_retries(avoid_retries: bool, layout: str) -> None:
    """Raise ValueError where ``avoid_retries`` would silently change nothing: one grasp a scene."""
    if avoid_retries and layout == "single":
        raise ValueError("avoid_retries acts in pile and packed rounds; a single-object episode has one grasp")


PlannerFactory = Callable[[PlannerContext], Planner]
_REGISTRY: dict[str, PlannerFactory] = {}
# Built-in planners, imported only when asked for (the learned ones pull in torch).
_BUILTIN: dict[str, str] = {
    "random": "hybridgrasp.policies.reference",
    "oracle": "hybridgrasp.policies.reference",
    "highest": "hybridgrasp.policies.reference",
    "search": "hybridgrasp.policies.search",
    "dagger": "hybridgrasp.policies.search",
    "heuristic": "hybridgrasp.policies.heuristic",
    "ggcnn": "hybridgrasp.policies.ggcnn",
    "hpg": "hybridgrasp.policies.hpg",
    "vpg": "hybridgrasp.policies.hpg",
    "hpg-explore": "hybridgrasp.policies.hpg",
    "hac": "hybridgrasp.policies.hac",
    "equi": "hybridgrasp.policies.equi",
}


def register(name: str) -> Callable[[PlannerFactory], PlannerFactory]:
    """Decorator: make a planner factory available under ``name``."""
    def wrap(factory: PlannerFactory) -> PlannerFactory:
        _REGISTRY[name] = factory
        return factory
    return wrap


PLUGIN_GROUP = "hybridgrasp.planners"
"""The entry-point group through which other installed packages add planners: ``NAME = "package.module:factory"``,
the factory taking a ``PlannerContext`` (docs/extending.md)."""


def _plugins() -> dict:
    """The planners other installed packages declare, by name (built-in names cannot be taken)."""
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=PLUGIN_GROUP) if ep.name not in _BUILTIN}


INTERNAL = ("hpg-explore",)
"""Planners the trainers build by name in their worker processes (H-PG's epsilon-greedy rollouts), not listed
among those a user picks."""


def planner_names(internal: bool = False) -> tuple[str, ...]:
    """The planners ``--policy`` takes (with ``internal``: the trainers' own too)."""
    names = set(_REGISTRY) | set(_BUILTIN) | set(_plugins())
    return tuple(sorted(names if internal else names - set(INTERNAL)))


SHIPPED = Path(__file__).parent / "weights"
"""Trained weights that come with the package, one run directory per planner name (``weights/equi``)."""


def shipped_checkpoint(name: str) -> Path | None:
    """The run directory of the weights shipped for planner ``name``, if there are any: what ``--policy NAME``
    without ``=RUN`` reads."""
    folder = SHIPPED / name
    return folder if (folder / "model.safetensors").is_file() else None


def make_planner(name: str, context: PlannerContext) -> Planner:
    """The planner registered as ``name``: built in, registered with ``register``, or from a plugin."""
    if name not in _REGISTRY and name in _BUILTIN:
        importlib.import_module(_BUILTIN[name])
    if name not in _REGISTRY and (plugin := _plugins().get(name)) is not None:
        try:
            factory = plugin.load()
        except Exception as exc:  # a broken plugin names itself, whatever it raised
            raise UserError(f"planner plugin {name!r} ({plugin.value}) failed to load: {exc}") from None
        if not callable(factory):
            raise UserError(f"planner plugin {name!r} ({plugin.value}) is not a factory (a callable of a context)")
        _REGISTRY[name] = factory
    if name not in _REGISTRY:
        raise UserError(f"unknown policy {name!r} (known: {', '.join(planner_names())})")
    return _REGISTRY[name](context)


def check_depth(depth: np.ndarray, camera: Camera) -> np.ndarray:
    """``depth`` as the planners read it: a float32 image of the camera's shape (else ValueError), its holes (NaN:
    nothing seen there, as a real camera reports) filled from their surroundings (``fill_holes``); inf and an
    image of holes alone are refused."""
    if not isinstance(depth, np.ndarray) or depth.dtype != np.float32:
        raise ValueError(f"depth must be a float32 numpy array, got {getattr(depth, 'dtype', type(depth))}")
    if depth.shape != camera.shape:
        raise ValueError(f"depth must have shape {camera.shape}, got {depth.shape}")
    if np.isinf(depth).any():
        raise ValueError("depth must be finite, or NaN where nothing was seen (it holds inf)")
    holes = np.isnan(depth)
    if holes.all():
        raise ValueError("depth holds no measurement (every pixel is NaN)")
    return fill_holes(depth, holes) if holes.any() else depth


def normalise(score: np.ndarray) -> np.ndarray:
    """A non-negative score map scaled to sum to one (uniform where it is all zero)."""
    score = np.clip(score.astype(np.float64), 0.0, None)
    total = score.sum()
    return (score / total if total > 0 else np.full(score.shape, 1.0 / score.size)).astype(np.float32)


AVOID_RADIUS = 0.025
"""Metres round a failed grasp's place within which ``avoid_retry`` plans no grasp next, at any jaw angle: after a
failure the development rounds' next grasps succeeded 7 % of the time at the same pixel, 31-34 % within 4 px
(1.5 cm), 40-60 % at 4-6 px and 60-80 % from 6 px (2.3 cm) on (experiments/NOTEBOOK.md)."""


def avoid_retry(plan: GraspPlan, failed: Grasp, depth: np.ndarray, camera: Camera,
                rng: np.random.Generator | None = None) -> GraspPlan:
    """``plan``, unless it grasps again where the grasp that just failed did: within ``AVOID_RADIUS`` of its place
    (pixels scaled at the depth seen there), whatever the jaw angle. Then the plan's own map chooses again
    without that disc (``--avoid-retries``):

    - a greedy plan, whose grasp is its map's best pixel, takes the best pixel outside the disc, at the map's
      angle there;
    - a sampled plan (``GraspPlan.sampled``) draws its pixel again from the map outside the disc, renormalised,
      with ``rng``, and keeps its angle's noise: the map's angle at the new pixel plus the drawn angle's offset
      from the map's angle at the old one. A policy sampled so acts from its own distribution restricted to the
      pixels outside the disc.

    A plan without maps, a fallback (the heuristic's highest point where it finds no ridge: not its map's best)
    or one whose map holds nothing outside the disc is kept as it is."""
    probability, angles = plan.position_probability, plan.angle
    if probability is None or angles is None:
        return plan
    width, at = depth.shape[1], plan.grasp.index(depth.shape[1])
    flat = probability.reshape(-1).astype(np.float64)
    if not plan.sampled and int(flat.argmax()) != at:
        return plan
    radius = AVOID_RADIUS / camera.metres_per_pixel(float(depth[failed.v, failed.u]))
    v, u = np.indices(depth.shape)
    near = (np.hypot(u - failed.u, v - failed.v) < radius).reshape(-1)
    if not near[at]:
        return plan
    left = np.where(near, 0.0, np.clip(flat, 0.0, None))
    if not left.max() > 0:
        return plan
    flat_angles = angles.reshape(-1)
    if plan.sampled:
        if rng is None:
            raise ValueError("avoid_retry draws a sampled plan's grasp again: pass the rollout's rng")
        index = int(rng.choice(left.size, p=left / left.sum()))
        offset = plan.grasp.angle - float(flat_angles[at])
        angle = float(wrap_angle(float(flat_angles[index]) + offset))
    else:
        index = int(left.argmax())
        angle = float(flat_angles[index])
    return dataclasses.replace(plan, grasp=Grasp.from_index(index, angle, width))
