"""Run any registered planner in the simulated bin, in parallel worker processes, episode by episode.

Episode ``i`` of a run with seed ``s`` is seeded from ``SeedSequence([s, i])`` alone, so results do not
depend on how many workers share the work or in which order they finish.
"""

from __future__ import annotations

import multiprocessing as mp
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hybridgrasp.policies.base import Planner, PlannerContext, make_planner
from hybridgrasp.sim.config import SimConfig
from hybridgrasp.sim.env import GraspEnv
from hybridgrasp.sim.grasp import Grasp


@dataclass(frozen=True)
class RolloutSpec:
    """What every worker needs to rebuild the same environment and planner."""

    policy: str
    objects: str
    config: SimConfig
    seed: int
    checkpoint: Path | None = None
    keep_images: bool = True
    """Return depth and maps with each step (off for pure benchmarking)."""
    sample: bool = False
    """Learned planners sample from their probability map instead of taking its best pixel."""


@dataclass(frozen=True)
class StepRecord:
    """One grasp attempt: what the planner saw and chose, and what happened."""

    step: int
    grasp: Grasp
    source: str
    reward: float
    success: bool
    failure: str | None
    object_name: str | None
    objects: tuple[str, ...]
    """Objects in the bin when the grasp was planned."""
    grasp_world: dict[str, float]
    sim_time: float
    depth: np.ndarray | None
    position_probability: np.ndarray | None
    angle_map: np.ndarray | None


@dataclass(frozen=True)
class EpisodeRecord:
    """A whole episode: its index and seed, the objects dropped, and its steps."""

    episode: int
    seed: int
    objects: tuple[str, ...]
    steps: tuple[StepRecord, ...]

    @property
    def successes(self) -> int:
        return sum(s.success for s in self.steps)


def episode_seed(seed: int, episode: int) -> int:
    """The environment seed of episode ``episode`` in a run seeded ``seed``."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1, np.uint64)[0])


class Roller:
    """One environment and one planner, reused across episodes (one per worker process)."""

    def __init__(self, spec: RolloutSpec) -> None:
        self.spec = spec
        self.env = GraspEnv(spec.objects, spec.config)
        context = PlannerContext(self.env.camera, spec.config.gripper, spec.checkpoint, sample=spec.sample)
        self.planner: Planner = make_planner(spec.policy, context)

    def run(self, episode: int, settings: dict | None = None) -> EpisodeRecord:
        """One episode; ``settings`` (epsilon, weights version, ...) go to planners that take them."""
        if settings is not None and hasattr(self.planner, "configure"):
            self.planner.configure(settings)
        spec, env = self.spec, self.env
        base = spec.seed if settings is None else int(settings.get("seed", spec.seed))
        seed = episode_seed(base, episode)
        depth, info = env.reset(seed=seed)
        rng = np.random.default_rng([base, episode, 1])
        steps, done, t = [], False, 0
        while not done:
            plan = self.planner.plan(depth, rng, segmentation=info["segmentation"])
            action = {"position": plan.grasp.index(depth.shape[1]),
                      "angle": np.array([plan.grasp.angle], dtype=np.float32)}
            keep = spec.keep_images
            seen, in_bin = depth, info["objects"]
            depth, reward, terminated, truncated, info = env.step(action)
            steps.append(StepRecord(
                step=t, grasp=plan.grasp, source=plan.source, reward=reward,
                success=info["success"], failure=info["failure"], object_name=info["object"], objects=in_bin,
                grasp_world=info["grasp_world"], sim_time=env.world.sim_time,
                depth=seen if keep else None, position_probability=plan.position_probability if keep else None,
                angle_map=plan.angle if keep else None))
            done, t = terminated or truncated, t + 1
        return EpisodeRecord(episode, seed, env.episode_objects, tuple(steps))

    def close(self) -> None:
        self.env.close()


_ROLLER: Roller | None = None


def _init_worker(spec: RolloutSpec) -> None:
    global _ROLLER
    _ROLLER = Roller(spec)
    if "torch" in sys.modules:  # a learned planner: one intra-op thread per worker process
        sys.modules["torch"].set_num_threads(1)


def _ready(_: int) -> bool:
    return _ROLLER is not None


def _run_one(task: tuple[int, dict | None]) -> EpisodeRecord:
    assert _ROLLER is not None
    return _ROLLER.run(*task)


class EpisodeRunner:
    """Runs episodes in this process (one worker) or in a pool of ``workers`` started and warmed up front."""

    def __init__(self, spec: RolloutSpec, workers: int = 1) -> None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers must be a positive integer, got {workers!r}")
        self.workers = workers
        self._roller = Roller(spec) if workers == 1 else None
        self._pool = None
        if workers > 1:
            # Build one worker's environment and planner here first: an error in a pool's initialiser (a bad
            # robot folder, corrupt weights) would otherwise make multiprocessing respawn workers forever.
            Roller(spec).close()
            self._pool = mp.get_context("spawn").Pool(workers, initializer=_init_worker, initargs=(spec,))
            self._pool.map(_ready, range(workers), chunksize=1)

    def run(self, episodes: list[int], settings: dict | None = None) -> Iterator[EpisodeRecord]:
        """Records of the given episode indices, in index order."""
        if self._roller is not None:
            for episode in episodes:
                yield self._roller.run(episode, settings)
        else:
            yield from self._pool.imap(_run_one, [(e, settings) for e in episodes], chunksize=1)

    def close(self) -> None:
        if self._roller is not None:
            self._roller.close()
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()

    def __enter__(self) -> EpisodeRunner:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def run_episodes(spec: RolloutSpec, episodes: list[int], workers: int = 1) -> Iterator[EpisodeRecord]:
    """Yield the records of the given episode indices, in index order, computed by ``workers`` processes."""
    with EpisodeRunner(spec, workers) as runner:
        yield from runner.run(episodes)


@dataclass(frozen=True)
class Throughput:
    """Trials per second of a finished run."""

    trials: int
    seconds: float

    @property
    def per_second(self) -> float:
        return self.trials / self.seconds if self.seconds > 0 else float("nan")


def timed(records: Iterator[EpisodeRecord]) -> tuple[list[EpisodeRecord], Throughput]:
    start = time.perf_counter()
    out = list(records)
    return out, Throughput(sum(len(r.steps) for r in out), time.perf_counter() - start)
