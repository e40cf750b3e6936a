"""``hybridgrasp bench sim``: complete grasp trials per second (reset, settle, render, execute, judge); for a
clutter layout, attempts and rounds per second and what an attempt costs against a single-object trial; with a
camera placed by ``--sim.scene.view.*``, what reprojecting its image into the top-down view costs."""

from __future__ import annotations

import statistics
from dataclasses import dataclass, field

from hybridgrasp.collect.backends import BackendOptions
from hybridgrasp.config import Validated, require_int
from hybridgrasp.sim.config import SimConfig


@dataclass(frozen=True)
class BenchSimConfig(Validated):
    """Benchmark whole grasp trials: trials per second for each worker count, median of several runs."""

    policy: str = "random"
    """Planner to run (random, oracle, heuristic, ...)."""
    objects: str = "builtin"
    """Object set: builtin, random-train, random-test (pybullet's procedural objects, split) or a directory laid
    out as <name>/model.urdf."""
    episodes: int = 200
    """Trials per run (with --sim.scene.layout pile|packed: rounds per run)."""
    workers: tuple[int, ...] = (1, 2)
    """Worker-process counts to measure, each in this same run."""
    backend: tuple[str, ...] = ("local",)
    """Backends to measure, each at every worker count, in this same run: local (processes) and/or ray."""
    ray_address: str | None = None
    """The Ray cluster for the ray backend (default: start Ray on this machine)."""
    writer: bool = True
    """Also measure the driver's ceiling: episodes per second that the MCAP writer records (images included),
    which bounds a collect however many workers feed it."""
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
        if not self.backend:
            raise ValueError("backend must name at least one backend")
        for b in self.backend:
            BackendOptions(b, self.ray_address if b == "ray" else None).validate_backend()


def _rates(cfg: BenchSimConfig, spec, backend: str, workers_list=None, episodes=None):
    """Trials (attempts) per second of each run at each worker count, episodes (rounds) per second, and the
    success rate, on one backend."""
    from hybridgrasp.collect.backends import make_runner
    from hybridgrasp.collect.rollout import timed

    runs: dict[int, list[float]] = {}
    rounds: dict[int, list[float]] = {}
    success = float("nan")
    episodes = episodes or cfg.episodes
    options = BackendOptions(backend, cfg.ray_address if backend == "ray" else None)
    for workers in workers_list or cfg.workers:
        with make_runner(spec, workers, options) as runner:  # started and warmed up before the clock runs
            for _ in range(cfg.repeats):
                records, throughput = timed(runner.run(list(range(episodes))))
                runs.setdefault(workers, []).append(throughput.per_second)
                rounds.setdefault(workers, []).append(len(records) / throughput.seconds)
                trials = [s for r in records for s in r.steps]
                success = sum(s.success for s in trials) / len(trials)
    return runs, rounds, success


def writer_rate(cfg: BenchSimConfig, spec) -> float:
    """Episodes per second the driver's LogWriter records (median of the repeats), depth and maps included."""
    import tempfile
    import time
    from dataclasses import replace
    from pathlib import Path

    from hybridgrasp.collect.rollout import run_episodes
    from hybridgrasp.logs.writer import LogWriter

    records = list(run_episodes(replace(spec, keep_images=True), list(range(min(cfg.episodes, 20)))))
    rates = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(cfg.repeats):
            with LogWriter(Path(tmp) / f"w{k}.mcap", cfg.sim, {}) as writer:
                start = time.perf_counter()
                for _ in range(10):
                    for record in records:
                        writer.write(record)
            rates.append(10 * len(records) / (time.perf_counter() - start))
    return statistics.median(rates)


def bench_sim(cfg: BenchSimConfig) -> dict:
    """Measure trials/s and success rate; the same episodes (seeds) for every backend and worker count."""
    from hybridgrasp.collect.rollout import RolloutSpec
    from hybridgrasp.sim.objects import load_object_set

    object_set = load_object_set(cfg.objects)
    spec = RolloutSpec(cfg.policy, cfg.objects, cfg.sim, cfg.seed, keep_images=False)
    by_backend, success, rounds = {}, None, None
    for backend in cfg.backend:
        runs, per_round, success = _rates(cfg, spec, backend)
        by_backend[backend] = runs
        rounds = rounds or per_round
    first = by_backend[cfg.backend[0]]
    medians = {w: statistics.median(v) for w, v in first.items()}
    base = medians[cfg.workers[0]]
    result = {
        "benchmark": "sim", "policy": cfg.policy, "objects": object_set.source, "episodes": cfg.episodes,
        "repeats": cfg.repeats, "success_rate": success, "backend": cfg.backend[0],
        "trials_per_second": {str(w): m for w, m in medians.items()},
        "runs": {str(w): v for w, v in first.items()},
        "speedup": {str(w): m / base for w, m in medians.items()},
        "by_backend": {b: {str(w): statistics.median(v) for w, v in r.items()} for b, r in by_backend.items()},
    }
    if {"local", "ray"} <= set(by_backend):
        result["ray_over_local"] = {w: result["by_backend"]["ray"][w] / result["by_backend"]["local"][w]
                                    for w in result["by_backend"]["local"]}
    if cfg.sim.scene.layout != "single":
        result |= _clutter_figures(cfg, spec, rounds, medians)
    if cfg.writer:
        result["writer_episodes_per_second"] = writer_rate(cfg, spec)
    if cfg.sim.scene.view.enabled:
        result["reprojection_ms"] = reprojection_ms(cfg, object_set)
    return result


def reprojection_ms(cfg: BenchSimConfig, object_set, images: int = 5, repeats: int = 20) -> dict:
    """With ``--sim.scene.view.*``: milliseconds to reproject that camera's image into the top-down view (what
    every render then does), median and 90th percentile over ``repeats`` reprojections of each of ``images``
    scenes (seeds ``seed`` ...), after one untimed call for the camera's cached rays."""
    import time

    import numpy as np

    from hybridgrasp.sim.views import reproject
    from hybridgrasp.sim.world import BinWorld

    world = BinWorld(cfg.sim, object_set)
    times = []
    try:
        view = world.view
        for k in range(images):
            rng = np.random.default_rng(cfg.seed + k)
            names = [object_set.names[int(i)] for i in rng.integers(len(object_set.names),
                                                                    size=cfg.sim.scene.num_objects)]
            world.reset(rng, tuple(names))
            seen = world.render_view(view)
            reproject(seen, view, world.camera)
            for _ in range(repeats):
                start = time.perf_counter()
                reproject(seen, view, world.camera)
                times.append(1000 * (time.perf_counter() - start))
    finally:
        world.close()
    k = view.intrinsics
    return {"median": statistics.median(times), "p90": float(np.percentile(times, 90)),
            "image": f"{k.width}x{k.height}", "samples": len(times)}


def _clutter_figures(cfg: BenchSimConfig, spec, rounds: dict, attempts: dict) -> dict:
    """Rounds per second, and single-object trials of the same planner and objects measured in this run, for
    the cost of a clutter attempt against one of the paper's trials (settling a pile is the extra)."""
    from dataclasses import replace

    scene = replace(cfg.sim.scene, layout="single", num_objects=1, max_steps=None)  # the paper's trial
    single = replace(spec, config=replace(cfg.sim, scene=scene))
    w = cfg.workers[0]
    runs, _, _ = _rates(cfg, single, cfg.backend[0], (w,), max(cfg.episodes, 50))
    single_rate = statistics.median(runs[w])
    return {"rounds_per_second": {str(k): statistics.median(v) for k, v in rounds.items()},
            "single_trials_per_second": single_rate,
            "attempt_cost_over_single": single_rate / attempts[w]}


def run(cfg: BenchSimConfig) -> tuple[dict, str]:
    result = bench_sim(cfg)
    return result, format_bench_sim(result)


def format_bench_sim(result: dict) -> str:
    lines = [f"bench sim: policy {result['policy']}, objects {result['objects']}, "
             f"{result['episodes']} trials x {result['repeats']} runs, success {result['success_rate']:.1%}"]
    for backend, rates in result["by_backend"].items():
        base = rates[next(iter(rates))]
        for w, tps in rates.items():
            lines.append(f"  {backend:<5} {w} worker(s): {tps:6.2f} trials/s (median), x{tps / base:.2f}")
    for w, ratio in result.get("ray_over_local", {}).items():
        lines.append(f"  ray / local at {w} worker(s): x{ratio:.2f}")
    if "rounds_per_second" in result:
        for w, rps in result["rounds_per_second"].items():
            lines.append(f"  {w} worker(s): {rps:6.2f} rounds/s (median)")
        w = next(iter(result["rounds_per_second"]))
        lines.append(f"  a clutter attempt costs x{result['attempt_cost_over_single']:.2f} a single-object trial "
                     f"({result['single_trials_per_second']:.2f} trials/s at {w} worker(s), measured in this run)")
    if "writer_episodes_per_second" in result:
        lines.append(f"  the driver's MCAP writer: {result['writer_episodes_per_second']:.0f} episodes/s (images "
                     "included): the ceiling of one collect, however many workers")
    if "reprojection_ms" in result:
        r = result["reprojection_ms"]
        lines.append(f"  reprojecting the {r['image']} view to the top-down one: {r['median']:.1f} ms median, "
                     f"{r['p90']:.1f} ms p90 ({r['samples']} reprojections)")
    return "\n".join(lines)
