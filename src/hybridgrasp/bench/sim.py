"""``hybridgrasp bench sim``: complete grasp trials per second (reset, settle, render, execute, judge)."""

from __future__ import annotations

import statistics
from dataclasses import dataclass, field

from hybridgrasp.config import Validated, require_int
from hybridgrasp.sim.config import SimConfig


@dataclass(frozen=True)
class BenchSimConfig(Validated):
    """Benchmark whole grasp trials: trials per second for each worker count, median of several runs."""

    policy: str = "random"
    """Planner to run (random, oracle, heuristic, ...)."""
    objects: str = "builtin"
    """Object set: builtin or a directory laid out as <name>/model.urdf."""
    episodes: int = 200
    """Trials per run."""
    workers: tuple[int, ...] = (1, 2)
    """Worker-process counts to measure, each in this same run."""
    repeats: int = 3
    """Runs per worker count; the median is reported."""
    seed: int = 0
    """Base seed of the episodes."""
    json: bool = False
    """Print the figures as one JSON object on stdout."""
    sim: SimConfig = field(default_factory=SimConfig)
    """Simulator parameters."""

    def validate(self) -> None:
        require_int("episodes", self.episodes, 1)
        require_int("repeats", self.repeats, 1)
        if not self.workers:
            raise ValueError("workers must name at least one worker count")
        for w in self.workers:
            require_int("workers", w, 1, 64)


def bench_sim(cfg: BenchSimConfig) -> dict:
    """Measure trials/s and success rate; the same episodes (seeds) for every worker count."""
    from hybridgrasp.collect.rollout import EpisodeRunner, RolloutSpec, timed
    from hybridgrasp.sim.objects import load_object_set

    object_set = load_object_set(cfg.objects)
    spec = RolloutSpec(cfg.policy, cfg.objects, cfg.sim, cfg.seed, keep_images=False)
    episodes = list(range(cfg.episodes))
    runs: dict[int, list[float]] = {}
    success = None
    for workers in cfg.workers:
        with EpisodeRunner(spec, workers) as runner:  # started and warmed up before the clock runs
            for _ in range(cfg.repeats):
                records, throughput = timed(runner.run(episodes))
                runs.setdefault(workers, []).append(throughput.per_second)
                trials = [s for r in records for s in r.steps]
                success = sum(s.success for s in trials) / len(trials)
    medians = {w: statistics.median(v) for w, v in runs.items()}
    base = medians[cfg.workers[0]]
    return {
        "benchmark": "sim", "policy": cfg.policy, "objects": object_set.source, "episodes": cfg.episodes,
        "repeats": cfg.repeats, "success_rate": success,
        "trials_per_second": {str(w): m for w, m in medians.items()},
        "runs": {str(w): v for w, v in runs.items()},
        "speedup": {str(w): m / base for w, m in medians.items()},
    }


def run(cfg: BenchSimConfig) -> tuple[dict, str]:
    result = bench_sim(cfg)
    return result, format_bench_sim(result)


def format_bench_sim(result: dict) -> str:
    lines = [f"bench sim: policy {result['policy']}, objects {result['objects']}, "
             f"{result['episodes']} trials x {result['repeats']} runs, success {result['success_rate']:.1%}"]
    for w, tps in result["trials_per_second"].items():
        lines.append(f"  {w} worker(s): {tps:6.2f} trials/s (median), x{result['speedup'][w]:.2f}")
    return "\n".join(lines)
