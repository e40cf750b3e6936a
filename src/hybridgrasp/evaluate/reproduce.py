"""``hybridgrasp reproduce``: the whole pipeline, heuristic rollouts to REPORT.md (the paper's Table 1 and
Figures 3-5), resumable stage by stage."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from hybridgrasp.collect.backends import BackendOptions, backend_fields
from hybridgrasp.config import ThreadOptions, Validated, require_choice, to_jsonable, write_config
from hybridgrasp.errors import UserError
from hybridgrasp.policies.base import AVOID_RADIUS, check_avoid_retries
from hybridgrasp.sim.config import SimConfig


@dataclass(frozen=True)
class Scale:
    """Sizes of one reproduction."""

    image_size: int
    collect_episodes: int
    max_successes: int
    ggcnn_epochs: int
    pg_iterations: int
    pg_batch: int
    eval_every: int
    eval_episodes: int
    trials: tuple[int, ...]
    seeds: int
    pretrain_batch: int = 64
    """Rows per offline iteration of H-PG's first phase (the `ours` recipe)."""
    pretrain_iterations: int | None = None
    """Iterations of H-PG's offline first phase, where the recipe runs one (default: the recipe's switch
    fraction of pg_iterations)."""
    recipe: str = "paper"
    """The recipe a reproduction at this scale uses unless --recipe names another."""
    equi_grasps: int = 0
    """Own grasps the equivariant learner learns from (clutter reproductions only)."""
    equi_recipe: str = "polyak"
    """Its recipe: the averaged greedy weights (``polyak``) pay once the policy levels, from about 1000 grasps;
    before, the average lags (on development seeds 12 points of GSR at 200 grasps, 6 at 400:
    experiments/equivariant-learner/screen.md), so shorter runs plan with the online weights (``equi``)."""
    shows: str = ""
    """What a report at this scale can and cannot show, said in the report."""

    def training_settings(self) -> dict:
        """The training settings of H-PG and Vanilla-PG that the scale sets in place of the recipe's."""
        return {"iterations": self.pg_iterations, "batch": self.pg_batch, "eval_every": self.eval_every,
                "eval_episodes": self.eval_episodes}

    def pretrain_settings(self) -> dict:
        """H-PG's offline rows per iteration and, where the scale sets the length of its offline first phase, its
        switch (else the recipe's): the scale's schedule, not one sized by its rows (--first-phase-passes)."""
        switch = ({} if self.pretrain_iterations is None
                  else {"switch_fraction": self.pretrain_iterations / self.pg_iterations})
        return {"pretrain_batch": self.pretrain_batch, "first_phase_passes": None, **switch}


SCALES = {
    # Finishes in a minute on a 2-core machine: small images, small everything; checks the plumbing only.
    "smoke": Scale(image_size=64, collect_episodes=120, max_successes=7000, ggcnn_epochs=3, pg_iterations=20,
                   pg_batch=8, eval_every=5, eval_episodes=8, trials=(10, 20), seeds=2, pretrain_batch=16,
                   shows="This scale checks that every stage runs, end to end, in about a minute. Its learned "
                         "planners train for seconds on 64 px images and are not expected to grasp: their rates "
                         "say nothing about the methods. Use `--scale quick` to see them learn."),
    # Shows learning in minutes: the recommended recipe on the paper's image size, sized for 2 cores.
    "quick": Scale(image_size=128, collect_episodes=2000, max_successes=7000, ggcnn_epochs=10, pg_iterations=100,
                   pg_batch=16, eval_every=20, eval_episodes=16, trials=(100,), seeds=2, pretrain_batch=32,
                   recipe="ours",
                   shows="This scale shows the methods learning, in 10-16 minutes on 2 cores: GGCNN and H-PG "
                         "(our recipe: its first 60 iterations offline on the heuristic's own grasps) learn from "
                         "2000 heuristic episodes at the paper's image size. What it trades for the time: one "
                         "training run per method, a tenth of the paper's schedule and data, and 2 seeds x 100 "
                         "grasps, so differences of a few points between methods are noise; Vanilla-PG, branched "
                         "from H-PG's first phase, gets 40 online iterations. It cannot show the paper's Table 1: "
                         "use `--scale paper` (hours) on the YCB objects for that."),
    # The paper's sizes: 7000 heuristic successes, 1500 iterations, n = 50 and 100, 5 seeds.
    "paper": Scale(image_size=128, collect_episodes=9500, max_successes=7000, ggcnn_epochs=15, pg_iterations=1500,
                   pg_batch=16, eval_every=25, eval_episodes=50, trials=(50, 100), seeds=5,
                   shows="This scale is the paper's: its schedule, data sizes and Table 1 protocol."),
}


@dataclass(frozen=True)
class Pipeline:
    """What a recipe changes in the pipeline around training (its training settings are
    ``train.recipes.RECIPES``, the same objects ``train hpg|vpg --recipe`` uses)."""

    pretrain: bool = False
    """H-PG's first phase runs offline on every grasp of the collected log (a `dataset pg` set)."""
    branch: bool = False
    """Vanilla-PG starts from H-PG's first phase (--branch-from): the two differ only after the switch."""
    sizes: dict = field(default_factory=dict)
    """Per scale name, the Scale fields that differ under this recipe."""


PIPELINES = {
    "paper": Pipeline(),
    "ours": Pipeline(pretrain=True, branch=True, sizes={
        "paper": {"collect_episodes": 28000, "pg_iterations": 1000, "eval_every": 100, "eval_episodes": 32}}),
    # Clutter rounds only: the scale's CLUTTER_SIZES set its schedule (at paper scale, the recipe's own).
    "clutter": Pipeline(pretrain=True, branch=True),
}


CLUTTER_SIZES = {
    # A clutter round is about five attempts, and its rollouts cost twice a single grasp's: fewer rounds.
    "smoke": {"collect_episodes": 24, "pg_iterations": 20, "pg_batch": 2, "eval_every": 10, "eval_episodes": 4,
              "trials": (6,), "seeds": 2, "equi_grasps": 30, "equi_recipe": "equi"},
    # The equivariant learner's 500 own grasps take about 7 minutes on 2 cores (`hybridgrasp bench equi`).
    "quick": {"collect_episodes": 300, "pg_iterations": 100, "pg_batch": 4, "eval_every": 25, "eval_episodes": 8,
              "trials": (50,), "seeds": 2, "equi_grasps": 500, "equi_recipe": "equi"},
    # A first phase of 500 offline iterations (200 scored 8 points less GSR: experiments/NOTEBOOK.md), then 150
    # online on top.
    "paper": {"collect_episodes": 1200, "pg_iterations": 650, "pretrain_iterations": 500, "pg_batch": 8,
              "eval_every": 50, "eval_episodes": 16, "trials": (100,), "seeds": 5, "equi_grasps": 2000},
}
"""Per scale, the sizes that differ when the scene is a clutter round (``--sim.scene.layout pile|packed``): rounds
collected, H-PG's iterations (and of them offline, where the recipe has an offline first phase) and rounds per
online iteration, rounds per evaluation."""

TEACHERS = ("heuristic", "search")
"""Planners a reproduction may collect its training rounds with (``--teacher``)."""
LEARNERS = ("ggcnn", "vpg", "hpg")
"""The methods a reproduction trains, each evaluated from its run directory <out>/<name>; a clutter reproduction
also trains the equivariant learner (``learners``)."""


def learners(cfg) -> tuple[str, ...]:
    return (*LEARNERS, "equi") if cfg.clutter and cfg.sizes().equi_grasps else LEARNERS

HELD_OUT = {"random-train": "random-test"}
"""The evaluation side of an object set that has one (``DIR:train``'s is ``DIR:test``)."""


def held_out(objects: str) -> str:
    """The objects a reproduction on ``objects`` is evaluated on by default: the set's held-out side where it has
    one, else the same set (the paper's protocol: fresh scenes of the training objects)."""
    if objects.endswith(":train"):
        return objects[: -len(":train")] + ":test"
    return HELD_OUT.get(objects, objects)


@dataclass(frozen=True)
class ReproduceConfig(Validated, BackendOptions, ThreadOptions):
    """Collect the teacher's rollouts (the heuristic's), build the GGCNN set, train GGCNN, Vanilla-PG and H-PG,
    evaluate all four with random and oracle (and the teacher) as references, and write REPORT.md; rerunning skips
    the finished stages."""

    scale: str = "smoke"
    """smoke (a minute, small images: the plumbing), quick (10-16 minutes: the methods learning) or paper
    (the paper's sizes; hours on a CPU)."""
    recipe: str | None = None
    """How H-PG and Vanilla-PG are trained: paper (sections 3-4 as written), ours (docs/hpg.md's recommended
    recipe: its first phase offline on the heuristic log, vector angle head, footprint target) or clutter (ours
    for clutter rounds, ending in one KL-bounded step of the position head; pile and packed layouts only).
    Default: the scale's (ours for quick, clutter in its place on a pile or packed layout; paper otherwise)."""
    objects: str = "builtin"
    """Object set: builtin, random-train, random-test (pybullet's procedural objects, split) or a directory laid
    out as <name>/model.urdf."""
    test_objects: str | None = None
    """Object set of the evaluation. Default: the held-out side of --objects where it has one (random-train:
    random-test; DIR:train: DIR:test), else --objects itself (fresh scenes of the training objects, the paper's
    protocol, said in the report)."""
    out: Path = Path("runs/reproduce")
    """Run directory holding every stage's output and REPORT.md."""
    workers: int = 2
    """Worker processes for collection, training rollouts and evaluation."""
    seed: int = 0
    """Base seed of the training stages (evaluation uses its own, disjoint seeds)."""
    teacher: str = "heuristic"
    """The planner whose rounds every method learns from: heuristic (the paper's) or search (the privileged
    look-ahead, clutter layouts only: it reads the segmentation and tries grasps in the simulator before it
    acts; the learners still see only depth). Its log is <out>/<teacher>.mcap."""
    avoid_retries: bool = False
    """Clutter: evaluate every method with `evaluate --avoid-retries` (after a failed grasp, no grasp within 2.5 cm
    of it next); the report says so. Training is the same either way."""
    progress: bool = True
    """Show progress bars on stderr."""
    json: bool = False
    """Print the report's figures as one JSON object on stdout."""
    sim: SimConfig = field(default_factory=SimConfig)
    """Simulator parameters (the scale sets the image size)."""

    def __post_init__(self) -> None:
        if self.recipe is None and self.scale in SCALES:
            default = SCALES[self.scale].recipe
            object.__setattr__(self, "recipe", "clutter" if default == "ours" and self.clutter else default)
        if self.test_objects is None:
            object.__setattr__(self, "test_objects", held_out(self.objects))
        super().__post_init__()

    @property
    def clutter(self) -> bool:
        return self.sim.scene.layout != "single"

    def validate(self) -> None:
        require_choice("scale", self.scale, SCALES)
        require_choice("recipe", self.recipe, PIPELINES)
        if self.recipe == "clutter" and not self.clutter:
            raise UserError("--recipe clutter is for clutter rounds: add --sim.scene.layout pile (or packed), or "
                            "use --recipe ours on single objects")
        require_choice("teacher", self.teacher, TEACHERS)
        if self.teacher != "heuristic" and not self.clutter:
            raise UserError(f"--teacher {self.teacher} is for clutter rounds: add --sim.scene.layout pile (or "
                            "packed)")
        check_avoid_retries(self.avoid_retries, self.sim.scene.layout)
        self.validate_backend()
        self.validate_threads()

    def sizes(self) -> Scale:
        scale = replace(SCALES[self.scale], **PIPELINES[self.recipe].sizes.get(self.scale, {}))
        return replace(scale, **CLUTTER_SIZES[self.scale]) if self.clutter else scale

    def resolved_sim(self) -> SimConfig:
        return replace(self.sim, scene=replace(self.sim.scene, image_size=self.sizes().image_size))


def run_stage(out: Path, name: str, fn) -> dict:
    """Run a stage once: its result is kept in ``<name>.done.json`` and reused on reruns."""
    marker = out / f"{name}.done.json"
    if marker.is_file():
        return json.loads(marker.read_text())
    start = time.perf_counter()
    result = fn()
    result = {**result, "stage_seconds": time.perf_counter() - start}
    marker.write_text(json.dumps(result, indent=1, default=str) + "\n")
    return result


def _stages(cfg: ReproduceConfig) -> dict:
    from hybridgrasp.collect.stage import CollectConfig, collect
    from hybridgrasp.datasets.ggcnn import GGCNNDatasetConfig, build_ggcnn_dataset
    from hybridgrasp.datasets.pg import PGDatasetConfig, build_pg_dataset
    from hybridgrasp.evaluate.stage import EvaluateConfig, evaluate
    from hybridgrasp.train.ggcnn import TrainGGCNNConfig, train_ggcnn
    from hybridgrasp.train.hpg import train_pg
    from hybridgrasp.train.recipes import RECIPES, TrainHPGConfig, TrainVPGConfig

    s, out, sim, recipe = cfg.sizes(), cfg.out, cfg.resolved_sim(), PIPELINES[cfg.recipe]
    log = out / f"{cfg.teacher}.mcap"
    results = {"collect": run_stage(out, "collect", lambda: collect(CollectConfig(
        out=log, policy=cfg.teacher, episodes=s.collect_episodes, objects=cfg.objects, seed=cfg.seed,
        workers=cfg.workers, resume=log.exists(), progress=cfg.progress, sim=sim, **backend_fields(cfg))))}
    results["dataset"] = run_stage(out, "dataset", lambda: build_ggcnn_dataset(GGCNNDatasetConfig(
        logs=(log,), out=out / "ggcnn-data", max_successes=s.max_successes, progress=cfg.progress)))
    results["ggcnn"] = run_stage(out, "ggcnn", lambda: train_ggcnn(TrainGGCNNConfig(
        data=out / "ggcnn-data", out=out / "ggcnn", epochs=s.ggcnn_epochs, seed=cfg.seed,
        resume=(out / "ggcnn").exists(), progress=cfg.progress, threads=cfg.threads)))
    pretrain = {}
    if recipe.pretrain:
        results["pg-data"] = run_stage(out, "pg-data", lambda: build_pg_dataset(PGDatasetConfig(
            logs=(log,), out=out / "pg-data", progress=cfg.progress)))
        pretrain = {"pretrain_batches": str(out / "pg-data"), **s.pretrain_settings()}
    for algo in ("hpg", "vpg"):  # H-PG first: the recipe may branch Vanilla-PG from its first phase
        run = out / algo
        branch = {"branch_from": out / "hpg"} if recipe.branch and algo == "vpg" else {}
        settings = {"out": run, **s.training_settings(), "objects": cfg.objects, "workers": cfg.workers,
                    **backend_fields(cfg), "seed": cfg.seed + 1, "resume": run.exists(), "progress": cfg.progress,
                    "sim": sim, "threads": cfg.threads, **(pretrain if algo == "hpg" else {}), **branch}
        config = RECIPES[cfg.recipe].applied(TrainHPGConfig if algo == "hpg" else TrainVPGConfig, **settings)
        results[algo] = run_stage(out, algo, lambda algo=algo, config=config: train_pg(config, algo))
    if "equi" in learners(cfg):  # from scratch, on its own grasps in the training objects' rounds
        from hybridgrasp.train.equi import recipe_config, train_equi

        results["equi"] = run_stage(out, "equi", lambda: train_equi(recipe_config(
            s.equi_recipe, out=out / "equi", objects=cfg.objects, grasps=s.equi_grasps, seed=cfg.seed + 1, sim=sim,
            snapshot_every=max(1, s.equi_grasps // 5), resume=(out / "equi").exists(), progress=cfg.progress,
            threads=cfg.threads)))
    compared = (f"{m}={out / m}" if m in learners(cfg) else m for m in strip_methods(cfg))
    methods = ("random", *(("highest",) if cfg.clutter else ()), "oracle", *compared)
    results["evaluate"] = run_stage(out, "evaluate", lambda: evaluate(EvaluateConfig(
        policy=methods, trials=s.trials, seeds=s.seeds, objects=cfg.test_objects,
        allow_seen_objects=cfg.test_objects == cfg.objects,
        avoid_retries=cfg.avoid_retries, out=out / "evaluate", workers=cfg.workers, progress=cfg.progress, sim=sim,
        **backend_fields(cfg))))
    return results


def strip_methods(cfg: ReproduceConfig) -> tuple[str, ...]:
    """The planners the report compares, beside its references, and the rows of a clutter report's one-round strip
    (figure 5): the teacher first where it is not the heuristic (a row in any case), then the learners."""
    return (*(() if cfg.teacher == "heuristic" else (cfg.teacher,)), "heuristic", *learners(cfg))


def _figures(cfg: ReproduceConfig) -> dict:
    from hybridgrasp.logs.reader import read_episodes
    from hybridgrasp.train.curves import plot_runs
    from hybridgrasp.train.ggcnn import plot_losses
    from hybridgrasp.train.run import read_metrics
    from hybridgrasp.viz.png import figure5

    out, s = cfg.out, cfg.sizes()
    plot_runs([out / "hpg", out / "vpg"], out / "figure3.png")
    plot_losses(read_metrics(out / "ggcnn"), out / "figure4.png")
    from hybridgrasp.evaluate.stage import EvaluateConfig

    n = s.trials[-1]
    seed = EvaluateConfig(trials=s.trials, seeds=s.seeds).seed_values(n)[0]
    logs = out / "evaluate" / "logs"
    if cfg.clutter:  # one round (the first of the first seed) as every method played it, on the same scene
        from hybridgrasp.viz.png import round_strip

        labels = strip_methods(cfg)
        row = tuple(next(iter(read_episodes(logs / f"{label}-n{n}-seed{seed}.mcap"))) for label in labels)
        round_strip([LABELS[label] for label in labels], row, out / "figure5.png")
        return {"figure3": "figure3.png", "figure4": "figure4.png", "figure5": "figure5.png"}
    columns = {label: list(read_episodes(logs / f"{label}-n{n}-seed{seed}.mcap")) for label in ("hpg", "ggcnn")}
    figure5({"H-PG": columns["hpg"], "GGCNN": columns["ggcnn"]}, out / "figure5.png")
    return {"figure3": "figure3.png", "figure4": "figure4.png", "figure5": "figure5.png"}


LABELS = {"equi": "equivariant learner",
          "heuristic": "Heuristic", "ggcnn": "GGCNN", "vpg": "Vanilla-PG", "hpg": "H-PG", "random": "random",
          "oracle": "oracle", "highest": "highest point", "search": "search (privileged look-ahead)"}


def _clutter_lines(evaluated: dict) -> list[str]:
    """GSR and DR per method in Markdown, mean ± std over seeds (the evaluate stage's clutter cells)."""
    lines = ["| method | GSR % | DR % | attempts per cleared object |", "| --- | --- | --- | --- |"]
    for c in evaluated["cells"]:
        k = c["clutter"]
        lines.append(f"| {LABELS.get(c['method'], c['method'])} | {100 * k['gsr']['mean']:.1f} ± "
                     f"{100 * k['gsr']['std']:.1f} | {100 * k['dr']['mean']:.1f} ± {100 * k['dr']['std']:.1f} | "
                     f"{k['attempts_per_cleared']:.2f} |")
    return lines


def _table_lines(evaluated: dict, s: Scale, beside_paper: bool = True) -> list[str]:
    """Table 1 in Markdown: ours at each n, beside the paper's where the objects are comparable."""
    from hybridgrasp.evaluate.stage import PAPER_TABLE1

    cells = {(c["method"], c["n"]): c for c in evaluated["cells"]}
    papers = (50, 100) if beside_paper else ()
    head = "| method | " + " | ".join([f"ours n={n}" for n in s.trials] + [f"paper n={n}" for n in papers]) + " |"
    lines = [head, "|" + " --- |" * (len(s.trials) + len(papers) + 1)]
    for method in ("heuristic", *LEARNERS, "random", "oracle"):
        ours = [f"{100 * cells[(method, n)]['mean']:.2f} ± {100 * cells[(method, n)]['std']:.2f}" for n in s.trials]
        paper = PAPER_TABLE1.get(LABELS[method], {})
        theirs = [f"{paper[n][0]:.2f} ± {paper[n][1]:.2f}" if n in paper else "-" for n in papers]
        lines.append(f"| {LABELS[method]} | " + " | ".join(ours + theirs) + " |")
    return lines


def _machine(cfg: ReproduceConfig) -> str:
    """This machine as the report names it, with the thread count the methods trained with (their weights
    depend on it; each checkpoint records it)."""
    import os
    import platform

    from hybridgrasp.policies.checkpoint import CONFIG

    meta = cfg.out / "hpg" / CONFIG
    threads = json.loads(meta.read_text()).get("threads", "?") if meta.is_file() else "?"
    return f"{platform.machine()}, {os.cpu_count()} CPU cores, {platform.system()}; training threads: {threads}"


def _report(cfg: ReproduceConfig, results: dict, seconds: float) -> str:
    s = cfg.sizes()
    from hybridgrasp.sim.objects import NAMED_SETS

    if cfg.clutter:
        return _clutter_report(cfg, results, seconds)
    beside_paper = cfg.objects not in NAMED_SETS  # the paper's numbers are for its eight YCB objects
    lines = _table_lines(results["evaluate"], s, beside_paper)
    if not beside_paper:
        lines.append(f"\nThe paper's Table 1 is for its eight YCB objects, not `{cfg.objects}`, so it is not beside "
                     "these; `--objects` with a folder of the YCB objects (`hybridgrasp objects import ycb:paper`) "
                     "puts it there.")
    stage_times = _stage_times(results)
    return f"""# hybridgrasp reproduction ({cfg.scale} scale)

Objects: `{cfg.objects}`; {s.image_size} x {s.image_size} depth; {cfg.workers} workers;
machine: {_machine(cfg)}. Wall time {seconds / 60:.1f} min.

Command: `hybridgrasp reproduce --scale {cfg.scale} --recipe {cfg.recipe} --objects {cfg.objects} --out {cfg.out}`

**What this scale shows.** {s.shows}

## Table 1: single-object grasp success (%), mean ± std over {s.seeds} seeds

{chr(10).join(lines)}

Our simulator is not the paper's (a floating Robotiq-like gripper, our physics), so absolute rates differ;
random and oracle bound what a planner can do here. As in the paper, the learned methods are trained and
tested on the same objects (on fresh scenes: no evaluation seed was trained on); held-out objects are the
clutter benchmark's question (`evaluate --objects random-test`). The numbers are the evaluate stage's
(`evaluate/table.md`, `evaluate/results.json`, every grasp in `evaluate/logs/*.mcap`).

## Figure 3: evaluation success while training (H-PG and Vanilla-PG)

![figure 3](figure3.png)

## Figure 4: GGCNN losses

![figure 4](figure4.png)

## Figure 5: H-PG beside GGCNN on the same scenes (depth, planned grasp, probability maps)

![figure 5](figure5.png)

## Stages

| stage | seconds |
| --- | --- |
{stage_times}

Sizes: {s.collect_episodes} heuristic episodes ({results['dataset']['successes']} successes used), GGCNN
{s.ggcnn_epochs} epochs, H-PG and Vanilla-PG {s.pg_iterations} iterations of {s.pg_batch} grasps,
{_recipe_line(cfg, s)}
"""


def _stage_times(results: dict) -> str:
    """The report's stage table rows: each stage's seconds."""
    return "\n".join(f"| {k} | {v.get('stage_seconds', 0):.0f} |" for k, v in results.items())


def _clutter_report(cfg: ReproduceConfig, results: dict, seconds: float) -> str:
    s, scene = cfg.sizes(), cfg.sim.scene
    stage_times = _stage_times(results)
    seen = ("the same objects the methods learnt from (fresh scenes): not a held-out result"
            if cfg.test_objects == cfg.objects else "objects no method learnt from (held out)")
    avoided = (f"; after a failed grasp no method grasped within {100 * AVOID_RADIUS:g} cm of it next "
               "(`--avoid-retries`)" if cfg.avoid_retries else "")
    flag = " --avoid-retries" if cfg.avoid_retries else ""
    return f"""# hybridgrasp clutter reproduction ({cfg.scale} scale)

Trained on `{cfg.objects}`, evaluated on `{cfg.test_objects}`: {seen}. Rounds of {scene.num_objects} objects
({scene.layout}); a round ends on an empty bin, after {scene.max_failures} consecutive failures or after
{scene.max_steps} attempts{avoided}. {s.image_size} x {s.image_size} depth; {cfg.workers} workers; machine:
{_machine(cfg)}. Wall time {seconds / 60:.1f} min.

Command: `hybridgrasp reproduce --scale {cfg.scale} --recipe {cfg.recipe} --teacher {cfg.teacher} --objects
{cfg.objects} --test-objects {cfg.test_objects} --sim.scene.layout {scene.layout}{flag} --out {cfg.out}`

## Clearing a bin: GSR and DR (%), mean ± std over {s.seeds} seeds of {s.trials[-1]} rounds

{chr(10).join(_clutter_lines(results["evaluate"]))}

{_equi_line(results, s)}

GSR: successful grasps / attempts; DR: objects cleared / objects placed. The oracle reads the segmentation (the
least occluded object): privileged, not an upper bound. One training run per learned method: the spread between
training runs is not in these numbers (docs/clutter.md). Per object and per seed: `evaluate/table.md`,
`evaluate/results.json`; every attempt in `evaluate/logs/*.mcap` (`hybridgrasp evaluate paired` compares two
methods round by round).

## Training curves: GSR (solid) and DR (dotted) of the greedy policy on fixed evaluation rounds

![training curves](figure3.png)

## GGCNN losses

![GGCNN losses](figure4.png)

## One round, every learned method, the heuristic (and the teacher, where it is not the heuristic) on the same scene

![one round](figure5.png)

## Stages

| stage | seconds |
| --- | --- |
{stage_times}

{_teacher_line(cfg)}Sizes: {s.collect_episodes} {cfg.teacher} rounds ({results['dataset']['successes']} successful
grasps for GGCNN), GGCNN {s.ggcnn_epochs} epochs, H-PG and Vanilla-PG {s.pg_iterations} iterations ({s.pg_batch}
rounds per online iteration), {_recipe_line(cfg, s)}
"""


def _equi_line(results: dict, s: Scale) -> str:
    """Where the equivariant learner stands against the heuristic, on the same rounds."""
    cells = {c["method"]: c["clutter"] for c in results["evaluate"]["cells"]}
    if "equi" not in cells or "heuristic" not in cells:
        return ""
    gap = {k: 100 * (cells["equi"][k]["mean"] - cells["heuristic"][k]["mean"]) for k in ("gsr", "dr")}
    return (f"The equivariant learner learnt from {results['equi']['grasps']} of its own grasps, from scratch, in "
            f"{results['equi']['train_seconds'] / 60:.1f} min (`hybridgrasp train equi --recipe {s.equi_recipe}`; "
            f"the shipped checkpoint learnt from 2000, `--recipe polyak`): {gap['gsr']:+.1f} points of GSR and "
            f"{gap['dr']:+.1f} of DR against the heuristic on these rounds. Its training grasps: `equi/curve.png`.")


def _teacher_line(cfg: ReproduceConfig) -> str:
    """What the report says of a teacher other than the heuristic."""
    if cfg.teacher == "heuristic":
        return ""
    return ("Every learned method learnt from the rounds of `search`, the privileged look-ahead (docs/clutter.md): "
            "it read the segmentation and tried grasps in the simulator before each attempt. The learners see "
            "only depth, at training and here; learning from its rounds is imitation of a teacher that knows "
            "outcomes, not learning from the heuristic.\n\n")


def _recipe_line(cfg: ReproduceConfig, s: Scale) -> str:
    from hybridgrasp.train.hpg import switch_iteration
    from hybridgrasp.train.recipes import RECIPES, TrainHPGConfig

    recipe, pipeline = RECIPES[cfg.recipe], PIPELINES[cfg.recipe]
    scaled = {**s.training_settings(), **(s.pretrain_settings() if pipeline.pretrain else {})}
    first = switch_iteration(recipe.applied(TrainHPGConfig, pretrain_batches=cfg.out, **scaled))
    if not recipe.settings and pipeline == Pipeline():  # no deviation from sections 3-4
        return f"the paper's recipe (sections 3-4: online from scratch, switch after {first} iterations)."
    settings = ", ".join(f"--{k.replace('_', '-')} {v}" for k, v in recipe.settings if k not in scaled)
    name = "our recipe" if cfg.recipe == "ours" else f"the {cfg.recipe} recipe"
    return (f"{name} (docs/hpg.md): H-PG's first {first} iterations offline on the {cfg.teacher} log, "
            f"{s.pretrain_batch} rows each{', Vanilla-PG branched from them' if pipeline.branch else ''}; "
            f"{settings}.")


def reproduce(cfg: ReproduceConfig) -> dict:
    start = time.perf_counter()
    saved = cfg.out / "reproduce_config.json"
    if saved.is_file():  # a rerun: its finished stages are reused, so they must be this configuration's
        from hybridgrasp.train.run import check_same_settings

        check_same_settings(cfg, json.loads(saved.read_text()),
                            ("out", "workers", "backend", "ray_address", "progress", "json"),
                            f"rerun the reproduction in {cfg.out}")
    cfg.out.mkdir(parents=True, exist_ok=True)
    write_config(cfg, saved)
    results = _stages(cfg)
    figures = _figures(cfg)
    seconds = time.perf_counter() - start
    (cfg.out / "REPORT.md").write_text(_report(cfg, results, seconds))
    table = {f"{c['method']} n={c['n']}": ({"mean": c["clutter"]["gsr"]["mean"], "std": c["clutter"]["gsr"]["std"],
                                            "dr": c["clutter"]["dr"]["mean"], "dr_std": c["clutter"]["dr"]["std"]}
                                           if cfg.clutter else {"mean": c["mean"], "std": c["std"]})
             for c in results["evaluate"]["cells"]}
    return {"out": str(cfg.out), "scale": cfg.scale, "recipe": cfg.recipe, "seconds": seconds, "table": table,
            "figures": figures, "config": to_jsonable(cfg)}


def run(cfg: ReproduceConfig) -> tuple[dict, str]:
    result = reproduce(cfg)
    rows = "\n".join(f"  {k:<16} {100 * v['mean']:6.2f} ± {100 * v['std']:5.2f}"
                     + (f"   DR {100 * v['dr']:6.2f} ± {100 * v['dr_std']:5.2f}" if "dr" in v else "")
                     for k, v in result["table"].items())
    minutes = result["seconds"] / 60
    return result, f"reproduce ({cfg.scale}, {cfg.recipe} recipe): {cfg.out / 'REPORT.md'} in {minutes:.1f} min\n{rows}"
