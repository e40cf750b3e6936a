"""Run any registered planner in the simulated bin, in parallel worker processes, episode by episode.

Episode ``i`` of a run with seed ``s`` is seeded from ``SeedSequence([s, i])`` alone, so results do not
depend on how many workers share the work or in which order they finish.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import shutil
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hybridgrasp.logs.records import WORLD_KEYS, Episode, Step
from hybridgrasp.policies.base import (
    Planner,
    PlannerContext,
    PlannerSettings,
    Probing,
    Weights,
    avoid_retry,
    make_planner,
)
from hybridgrasp.sim.config import SimConfig, logged_sim
from hybridgrasp.sim.env import GraspEnv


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
    avoid_retries: bool = False
    """After a failed grasp, a plan that would try it again takes its map's best other grasp, or a sampled plan
    draws again outside it (``avoid_retry``)."""


def episode_seed(seed: int, episode: int) -> int:
    """The environment seed of episode ``episode`` in a run seeded ``seed``."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1, np.uint64)[0])


@contextlib.contextmanager
def one_thread() -> Iterator[None]:
    """torch on one intra-op thread inside: a network's outputs differ in their last bits between thread counts,
    so an episode's maps and samples would otherwise depend on where it ran (a training process, a pool
    worker, a Ray actor)."""
    torch = sys.modules.get("torch")
    if torch is None:  # no learned planner
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class Roller:
    """One environment and one planner, reused across episodes (one per worker process)."""

    def __init__(self, spec: RolloutSpec) -> None:
        self.spec = spec
        self.env = GraspEnv(spec.objects, spec.config)
        context = PlannerContext(self.env.camera, spec.config.gripper, spec.checkpoint, sample=spec.sample)
        self.planner: Planner = make_planner(spec.policy, context)
        if isinstance(self.planner, Probing):
            self.planner.bind_probe(self.env.probe)
        self._env = logged_sim(spec.config)
        self._checkpoint = str(spec.checkpoint) if spec.checkpoint is not None else None

    @one_thread()
    def run(self, episode: int, settings: PlannerSettings | None = None, seed: int | None = None) -> Episode:
        """One episode of the scenes of base seed ``seed`` (default: the spec's); ``settings`` go to the planner,
        which plans on one thread wherever the episode runs."""
        if settings is not None:
            self.planner.configure(settings)
        spec, env = self.spec, self.env
        base = spec.seed if seed is None else seed
        scene = episode_seed(base, episode)
        depth, info = env.reset(seed=scene)
        rng = np.random.default_rng([base, episode, 1])
        steps, done, t, failed = [], False, 0, None
        while not done:
            plan = self.planner.plan(depth, rng, segmentation=info["segmentation"])
            if failed is not None:
                plan = avoid_retry(plan, failed, depth, env.camera, rng)
            action = {"position": plan.grasp.index(depth.shape[1]),
                      "angle": np.array([plan.grasp.angle], dtype=np.float32)}
            keep = spec.keep_images
            seen, in_bin = depth, info["objects"]
            depth, reward, terminated, truncated, info = env.step(action)
            steps.append(Step(
                step=t, grasp=plan.grasp, source=plan.source, reward=reward,
                success=info["success"], failure=info["failure"], object_name=info["object"], objects=in_bin,
                world=tuple(info["grasp_world"][k] for k in WORLD_KEYS), sim_time=env.world.sim_time,
                depth=seen if keep else None, position_probability=plan.position_probability if keep else None,
                angle=plan.angle if keep else None, tried=plan.tried))
            done, t = terminated or truncated, t + 1
            failed = plan.grasp if spec.avoid_retries and not info["success"] else None
        return Episode(episode, scene, env.episode_objects, tuple(steps), planner=spec.policy,
                       object_set=env.object_set.source, checkpoint=self._checkpoint, env=self._env,
                       cleared=info["cleared"], lost=info["lost"], left_out=info["left_out"],
                       outside=info["outside"])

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


def _run_one(task: tuple[int, PlannerSettings | None, int | None]) -> Episode:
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
        self._weights_dir: Path | None = None
        if workers > 1:
            # Build one worker's environment and planner here first: an error in a pool's initialiser (a bad
            # robot folder, corrupt weights) would otherwise make multiprocessing respawn workers forever.
            Roller(spec).close()
            self._pool = mp.get_context("spawn").Pool(workers, initializer=_init_worker, initargs=(spec,))
            self._pool.map(_ready, range(workers), chunksize=1)

    @property
    def in_process(self) -> bool:
        """Episodes run in this process (one worker), not in a pool."""
        return self._roller is not None

    def publish(self, state: Mapping, version: int) -> Weights:
        """Weights for ``PlannerSettings``: the state itself for an in-process planner; for a pool, written
        once to a private directory (removed on close) that the workers load from."""
        if self.in_process:
            return Weights(version, state=state)
        from hybridgrasp.policies.checkpoint import save_weights

        if self._weights_dir is None:
            self._weights_dir = Path(tempfile.mkdtemp(prefix="hybridgrasp-weights-"))
        save_weights(self._weights_dir, dict(state), {"version": version})
        return Weights(version, run=self._weights_dir)

    def run(self, episodes: list[int], settings: PlannerSettings | None = None,
            seed: int | None = None) -> Iterator[Episode]:
        """Episodes of the given indices, in index order (of base seed ``seed``, default the spec's)."""
        if self._roller is not None:
            for episode in episodes:
                yield self._roller.run(episode, settings, seed)
        else:
            yield from self._pool.imap(_run_one, [(e, settings, seed) for e in episodes], chunksize=1)

    def close(self) -> None:
        if self._roller is not None:
            self._roller.close()
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()
        if self._weights_dir is not None:
            shutil.rmtree(self._weights_dir, ignore_errors=True)

    def __enter__(self) -> EpisodeRunner:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def run_episodes(spec: RolloutSpec, episodes: list[int], workers: int = 1) -> Iterator[Episode]:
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


def timed(records: Iterator[Episode]) -> tuple[list[Episode], Throughput]:
    start = time.perf_counter()
    out = list(records)
    return out, Throughput(sum(len(r.steps) for r in out), time.perf_counter() - start)
