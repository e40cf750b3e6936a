"""``hybridgrasp collect``: roll out a planner in K worker processes and record every step to MCAP."""

from __future__ import annotations

import dataclasses
import json
import os
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from hybridgrasp.collect.backends import BackendOptions, make_runner
from hybridgrasp.config import Validated, require_int, to_jsonable, write_config
from hybridgrasp.errors import UserError
from hybridgrasp.logs.records import clutter_metrics, per_object_lines, retry_text, summarize
from hybridgrasp.policies.base import check_avoid_retries, check_sampling
from hybridgrasp.sim.config import SimConfig


@dataclass(frozen=True)
class CollectConfig(Validated, BackendOptions):
    """Roll out a planner in the simulated bin and record every grasp to an MCAP log."""

    out: Path = Path("runs/collect.mcap")
    """Output MCAP file; the resolved config is written beside it as <out>.config.json."""
    policy: str = "heuristic"
    """Planner name (random, oracle, highest, heuristic, search, ggcnn, hpg, vpg, hac, or dagger: the --checkpoint's
    learner acts while search probes each scene it reaches, for `dataset --probe-labels`)."""
    checkpoint: Path | None = None
    """Run directory of a learned planner."""
    sample: bool = False
    """Learned planners sample the pixel from their probability map instead of taking its best pixel."""
    avoid_retries: bool = False
    """In a pile or packed round, after a failed grasp: a planner whose plan grasps within 2.5 cm of it again takes
    its map's best grasp outside that disc instead (with --sample: draws again from its map outside the disc).
    Planners with maps (heuristic, ggcnn, hpg, vpg, hac); the others plan as they do. A round ends on two failures
    in a row, and a failed grasp tried again on the scene it left is the commonest second (docs/clutter.md)."""
    episodes: int = 100
    """Episodes to record."""
    objects: str = "builtin"
    """Object set: builtin, random-train, random-test (pybullet's procedural objects, split) or a directory laid
    out as <name>/model.urdf."""
    seed: int = 0
    """Base seed; episode i is seeded from (seed, i) alone."""
    workers: int = 1
    """Worker processes."""
    resume: bool = False
    """Continue an interrupted run into the same file: finished episodes are kept, the rest are collected."""
    flush_seconds: float = 1.0
    """Longest time finished episodes wait in memory before their chunk is written: what a kill can lose."""
    progress: bool = True
    """Show a progress bar on stderr."""
    json: bool = False
    """Print the summary as one JSON object on stdout."""
    sim: SimConfig = field(default_factory=SimConfig)
    """Simulator parameters."""

    def validate(self) -> None:
        require_int("episodes", self.episodes, 1)
        require_int("workers", self.workers, 1, 64)
        self.validate_backend()
        require_int("seed", self.seed, 0)
        if self.sample:
            check_sampling((self.policy,))
        check_avoid_retries(self.avoid_retries, self.sim.scene.layout)
        if not self.flush_seconds >= 0:
            raise ValueError(f"flush_seconds must be non-negative, got {self.flush_seconds}")
        if self.out.suffix != ".mcap":
            raise ValueError(f"out must be a .mcap file, got {self.out}")


PROTOCOL = {"sample": False, "avoid_retries": False}
"""The settings that change how a planner acts, each with its value in logs written before it existed."""


def differing_setting(previous: dict, cfg, keys) -> tuple[str, object] | None:
    """The first of ``keys`` whose value in a log's recorded config (``previous``) differs from ``cfg``'s, with
    that recorded value (``PROTOCOL``'s default where the log predates the setting); None where all agree."""
    for key in keys:
        before = previous.get(key, PROTOCOL.get(key))
        if before != to_jsonable(getattr(cfg, key)):
            return key, before
    return None


def _resume_from(path: Path, writer, cfg: CollectConfig) -> set[int]:
    """Copy the complete episodes of an interrupted log into ``writer``; their indices."""
    from hybridgrasp.logs.reader import LogScan, TruncatedLogWarning, scan_log

    raw: list = []
    scan = LogScan(path)
    done = set()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TruncatedLogWarning)
        for episode in scan_log(path, images=False, scan=scan, raw=raw):
            done.add(episode.episode)
    previous = json.loads(scan.metadata.get("config", "{}"))
    if (differs := differing_setting(previous, cfg, ("policy", "objects", "seed", *PROTOCOL))) is not None:
        key, before = differs
        raise UserError(f"cannot resume {path}: it was collected with {key}={before!r}, not {getattr(cfg, key)!r}")
    for topic, log_time, data in raw:
        writer.add_raw(topic, log_time, data)
    return done


def collect(cfg: CollectConfig) -> dict:
    """Run the collection; returns the summary (per object, overall, speed, recording cost)."""
    from hybridgrasp.collect.rollout import RolloutSpec
    from hybridgrasp.sim.objects import load_object_set

    object_set = load_object_set(cfg.objects)
    if cfg.checkpoint is not None and not cfg.checkpoint.exists():
        raise UserError(f"checkpoint {cfg.checkpoint} does not exist")
    if cfg.out.exists() and not cfg.resume:
        raise UserError(f"{cfg.out} exists: pass --resume to continue it, or choose another --out")
    cfg.out.parent.mkdir(parents=True, exist_ok=True)
    from hybridgrasp.policies.base import shipped_checkpoint

    checkpoint = cfg.checkpoint or shipped_checkpoint(cfg.policy)  # the log names the weights it acted with
    spec = RolloutSpec(cfg.policy, cfg.objects, cfg.sim, cfg.seed, checkpoint, sample=cfg.sample,
                       avoid_retries=cfg.avoid_retries)
    # Environment and planner are built (and any bad input reported) before a byte of the log is written.
    runner = make_runner(spec, cfg.workers, cfg)
    try:
        return _collect(cfg, object_set, runner)
    finally:
        runner.close()


def _collect(cfg: CollectConfig, object_set, runner) -> dict:
    from tqdm import tqdm

    from hybridgrasp.logs.writer import LogWriter

    metadata = {"config": json.dumps(to_jsonable(cfg), sort_keys=True), "command": "collect"}
    tmp = cfg.out.with_suffix(".mcap.resume") if cfg.resume and cfg.out.exists() else cfg.out
    writer = LogWriter(tmp, cfg.sim, metadata, flush_seconds=cfg.flush_seconds)
    try:
        done = _resume_from(cfg.out, writer, cfg) if tmp != cfg.out else set()
    except BaseException:  # a refused resume leaves the log as it was, and no half copy beside it
        writer.close()
        if tmp != cfg.out:
            tmp.unlink(missing_ok=True)
        raise
    if tmp != cfg.out:
        os.replace(tmp, cfg.out)  # the copy now holds every finished episode; keep writing into it
    write_config(cfg, cfg.out.with_suffix(".config.json"))
    todo = [i for i in range(cfg.episodes) if i not in done]
    outcomes: list[tuple[str, bool]] = []
    rounds = []  # a clutter round's figures without its images
    start = time.perf_counter()
    bar = tqdm(total=len(todo), unit="ep", disable=not cfg.progress, dynamic_ncols=True, desc="collect",
               mininterval=0.5)
    try:
        for record in runner.run(todo):
            writer.write(record)
            outcomes += record.outcomes()
            if record.layout != "single":
                rounds.append(dataclasses.replace(record, steps=tuple(
                    dataclasses.replace(s, depth=None, position_probability=None, angle=None) for s in record.steps)))
            elapsed = time.perf_counter() - start
            bar.set_postfix(trials_s=f"{len(outcomes) / elapsed:.1f}",
                            success=f"{sum(o for _, o in outcomes) / len(outcomes):.1%}")
            bar.update(1)
    finally:
        bar.close()
        writer.close()
    elapsed = time.perf_counter() - start
    summary = summarize(outcomes)
    size = cfg.out.stat().st_size
    return {**summary, "out": str(cfg.out), "policy": cfg.policy, "objects": object_set.source,
            "episodes": cfg.episodes, "resumed_episodes": len(done), "workers": cfg.workers, "backend": cfg.backend,
            "ray_nodes": getattr(runner, "nodes", None), "ray_replaced_actors": getattr(runner, "replaced", None),
            "seconds": elapsed, "trials_per_second": len(outcomes) / elapsed if elapsed else float("nan"),
            "recording_seconds": writer.seconds, "recording_fraction": writer.seconds / elapsed if elapsed else 0.0,
            "bytes": size, "bytes_per_episode": size / cfg.episodes, "clutter": clutter_metrics(rounds)}


def format_summary(result: dict) -> str:
    lines = [f"collect: {result['trials']} trials of {result['policy']} on {result['objects']} -> {result['out']}",
             f"  success {result['success_rate']:.1%} overall; {result['trials_per_second']:.2f} trials/s with "
             f"{result['workers']} worker(s); recording {result['recording_fraction']:.1%} of the time; "
             f"{result['bytes_per_episode'] / 1000:.1f} kB/episode"]
    c = result.get("clutter")
    if c:
        lines.append(f"  clutter: {c['rounds']} rounds this run, GSR {c['gsr']:.1%}, DR {c['dr']:.1%} "
                     f"({c['cleared']} of {c['placed']} placed cleared, {c['lost']} lost), "
                     f"{c['attempts_per_cleared']:.2f} attempts per cleared object; {retry_text(c)}")
    return "\n".join(lines + per_object_lines(result["per_object"]))


def run(cfg: CollectConfig) -> tuple[dict, str]:
    result = collect(cfg)
    return result, format_summary(result)


collect_episodes = collect
"""``collect`` under the name ``hybridgrasp`` exports it by."""
