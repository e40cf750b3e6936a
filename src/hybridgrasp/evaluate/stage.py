"""``hybridgrasp evaluate``: the paper's Table 1 protocol for any registered planners, recorded to MCAP."""

from __future__ import annotations

import csv
import json
import warnings
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

from tyro.conf import UseAppendAction

from hybridgrasp.collect.backends import BackendOptions, backend_fields
from hybridgrasp.config import Validated, require_int, to_jsonable, write_config
from hybridgrasp.errors import UserError
from hybridgrasp.evaluate.paired import episode_outcomes, write_outcomes
from hybridgrasp.evaluate.stats import mean_std, wilson
from hybridgrasp.logs.reader import read_episodes
from hybridgrasp.logs.records import BY_ATTEMPT, RETRY_ANGLE, RETRY_DISTANCE, clutter_metrics, clutter_per_object
from hybridgrasp.policies.base import AVOID_RADIUS, check_avoid_retries, check_sampling
from hybridgrasp.seeds import DEVELOPMENT_BASE, FINAL_BASE
from hybridgrasp.sim.config import SimConfig

EVAL_SEED_BASE = DEVELOPMENT_BASE


@dataclass(frozen=True)
class Method:
    """A planner to evaluate: its registry name, the label in the table, and its checkpoint."""

    label: str
    policy: str
    checkpoint: Path | None


def parse_method(text: str) -> Method:
    """``heuristic``, ``ggcnn=RUN`` or ``label:hpg=RUN``."""
    label, _, rest = text.partition(":") if ":" in text.split("=")[0] else ("", "", text)
    policy, _, checkpoint = rest.partition("=")
    if not policy:
        raise ValueError(f"policy {text!r} is not like NAME or NAME=RUN_DIR")
    from hybridgrasp.policies.base import shipped_checkpoint
    from hybridgrasp.policies.checkpoint import resolve_checkpoint

    return Method(label or policy, policy, resolve_checkpoint(checkpoint) if checkpoint else shipped_checkpoint(policy))


@dataclass(frozen=True)
class EvaluateConfig(Validated, BackendOptions):
    """Evaluate planners as in the paper's Table 1: for each method and n, n grasps on each of --seeds seeds."""

    policy: Annotated[tuple[str, ...], UseAppendAction] = ()
    """A method, repeatable: --policy heuristic --policy ggcnn=runs/ggcnn (NAME, NAME=RUN_DIR or
    LABEL:NAME=RUN_DIR; RUN_DIR may be a URL, cached locally, pinned with #sha256=HEX); default heuristic."""
    trials: Annotated[tuple[int, ...], UseAppendAction] = ()
    """Grasps per seed, repeatable, one table column each: --trials 50 --trials 100 (the default, the paper's);
    with --sim.scene.layout pile|packed, rounds per seed (default 100)."""
    seeds: int = 5
    """Environment seeds per n (paper: 5)."""
    seed_base: int = EVAL_SEED_BASE
    """Evaluation seed s of column n is seed_base + 1000 * n + s; training runs use other seeds (checked). The
    default gives the development seeds (docs/seeds.md)."""
    final: bool = False
    """Evaluate on the final seeds (docs/seeds.md) and append each method's result to the ledger; a configuration
    (method, weights' SHA-256, protocol) the ledger holds is refused."""
    reproduces: bool = False
    """With --final: evaluate a configuration the ledger holds again, which must give its entry's numbers."""
    ledger: Path = Path("docs/ledger.jsonl")
    """The final-seed ledger --final appends to."""
    objects: str = "builtin"
    """Object set: builtin, random-train, random-test (pybullet's procedural objects, split), a directory laid
    out as <name>/model.urdf, or DIR:train / DIR:test (the split in DIR/split.json)."""
    allow_seen_objects: bool = False
    """Report learned methods on objects they were trained on (refused otherwise: generalisation is measured on
    held-out objects). The paper's Table 1 trains and tests on the same eight YCB objects, so its protocol
    passes this."""
    sample: bool = False
    """The learned planners act with their stochastic policy (the pixel drawn from the probability map, H-PG's
    angle from its Normal) instead of the best pixel: the policy a policy gradient optimises. Greedy by default,
    as the paper evaluates."""
    avoid_retries: bool = False
    """Clutter rounds: after a failed grasp, a planner whose plan grasps within 2.5 cm of it again takes its map's
    best grasp outside that disc instead, every method alike (`collect --avoid-retries`). Off by default: the
    protocol as VGN and GIGA run it."""
    out: Path = Path("runs/evaluate")
    """Output directory: table.md, table.csv, results.json and logs/*.mcap."""
    workers: int = 1
    """Worker processes."""
    progress: bool = True
    """Show progress bars on stderr."""
    json: bool = False
    """Print the results as one JSON object on stdout."""
    sim: SimConfig = field(default_factory=SimConfig)
    """Simulator parameters."""

    def __post_init__(self) -> None:
        if not self.policy:
            object.__setattr__(self, "policy", ("heuristic",))
        if not self.trials:  # Table 1's n = 50 and 100; clutter's 100 rounds (VGN, GIGA)
            object.__setattr__(self, "trials", (50, 100) if self.sim.scene.layout == "single" else (100,))
        super().__post_init__()

    def validate(self) -> None:
        methods = [parse_method(text) for text in self.policy]
        if self.sample:
            check_sampling(m.policy for m in methods)
        check_avoid_retries(self.avoid_retries, self.sim.scene.layout)
        for n in self.trials:
            require_int("trials", n, 1, 999)
        require_int("seeds", self.seeds, 1, 999)
        require_int("workers", self.workers, 1, 64)
        self.validate_backend()
        if self.final and self.seed_base != EVAL_SEED_BASE:
            raise ValueError("--final evaluates on the final seeds: drop --seed-base")
        if self.reproduces and not self.final:
            raise ValueError("--reproduces checks a ledger entry: pass --final with it")

    def seed_values(self, n: int) -> list[int]:
        base = FINAL_BASE if self.final else self.seed_base
        return [base + 1000 * n + s for s in range(self.seeds)]


def training_seeds(method: Method) -> set[int]:
    """Base seeds a learned method saw while training: its run's seeds and those of the logs behind its data."""
    from hybridgrasp.train.run import dataset_cards

    seeds: set[int] = set()
    if method.checkpoint is None:
        return seeds
    cfg_path = method.checkpoint / "train_config.json"
    if cfg_path.is_file():
        cfg = json.loads(cfg_path.read_text())
        seeds.update(int(cfg[k]) for k in ("seed", "eval_seed") if k in cfg)
        for card in dataset_cards(cfg):
            for source in card.get("sources", []):
                seeds.update(_log_seeds(Path(source["path"])))
    return seeds


def check_unseen_objects(cfg: EvaluateConfig, methods: list[Method]) -> None:
    """Refuse (a UserError) to report a learned method on objects it learned from, unless allowed."""
    if cfg.allow_seen_objects or not any(m.checkpoint for m in methods):
        return
    from hybridgrasp.sim.objects import load_object_set, object_files
    from hybridgrasp.train.run import SEEN_OBJECTS, TRAIN_CONFIG, seen_objects

    evaluated = load_object_set(cfg.objects)
    keys = object_files(evaluated.source)
    for m in methods:
        if m.checkpoint is None:
            continue
        record, config = m.checkpoint / SEEN_OBJECTS, m.checkpoint / TRAIN_CONFIG
        if record.is_file():
            seen = json.loads(record.read_text())
        elif config.is_file():  # a run from before the record
            seen = seen_objects(json.loads(config.read_text()))
        else:
            continue
        both = set().union(*(object_files(src, names) for src, names in seen.items())) & keys
        if both:
            names = sorted(o.name for o in evaluated.objects if str(o.urdf.resolve()) in both)
            raise UserError(f"{m.label} was trained on {len(both)} of the {len(keys)} objects of {cfg.objects} "
                            f"({', '.join(names[:3])}{', ...' if len(names) > 3 else ''}): evaluate on held-out "
                            "objects, or pass --allow-seen-objects (as the paper's Table 1 protocol does)")


def check_planners(cfg: EvaluateConfig, methods: list[Method]) -> None:
    """Build each method's planner once before anything is written: an unknown name, a missing checkpoint or one
    of another architecture is refused while --out is still untouched."""
    from hybridgrasp.policies.base import PlannerContext, make_planner
    from hybridgrasp.sim.world import make_camera

    camera = make_camera(cfg.sim)
    for m in methods:
        make_planner(m.policy, PlannerContext(camera, cfg.sim.gripper, m.checkpoint, sample=cfg.sample))


def _log_seeds(path: Path) -> set[int]:
    from hybridgrasp.logs.reader import command_config

    if not path.is_file():
        return set()
    config = command_config(path)
    return {int(config["seed"])} if "seed" in config else set()


def evaluate(cfg: EvaluateConfig) -> dict:
    from hybridgrasp.collect.stage import CollectConfig, collect

    methods = [parse_method(t) for t in cfg.policy]
    if len({m.label for m in methods}) != len(methods):
        raise UserError("two methods share a label: name them LABEL:NAME=RUN")
    check_unseen_objects(cfg, methods)
    used = {s for n in cfg.trials for s in cfg.seed_values(n)}
    for m in methods:
        overlap = used & training_seeds(m)
        if overlap:
            raise UserError(f"evaluation seeds {sorted(overlap)} were used to train {m.label}: "
                            "pick another --seed-base")
    check_planners(cfg, methods)
    planned = []
    if cfg.final:
        from hybridgrasp.evaluate.ledger import check_new, planned_entries

        planned = planned_entries(cfg, methods)
        check_new(planned, cfg.ledger, cfg.reproduces)
    cfg.out.mkdir(parents=True, exist_ok=True)
    write_config(cfg, cfg.out / "evaluate_config.json")
    cells: dict = {}
    for m in methods:
        for n in cfg.trials:
            per_seed, per_object, rounds, column = [], defaultdict(lambda: [0, 0]), [], []
            for seed in cfg.seed_values(n):
                log = cfg.out / "logs" / f"{m.label}-n{n}-seed{seed}.mcap"
                if not _finished(log, n, cfg):  # evaluate can be stopped and rerun: finished logs are kept
                    collect(CollectConfig(out=log, policy=m.policy, checkpoint=m.checkpoint, sample=cfg.sample,
                                          avoid_retries=cfg.avoid_retries,
                                          episodes=n, objects=cfg.objects, seed=seed, workers=cfg.workers,
                                          resume=log.exists(), progress=cfg.progress, sim=cfg.sim,
                                          **backend_fields(cfg)))
                episodes = list(read_episodes(log, images=False))  # read once for both tallies
                column += episodes
                if cfg.sim.scene.layout != "single":
                    rounds.append(clutter_metrics(episodes))
                outcomes = [o for e in episodes for o in e.outcomes()]
                per_seed.append(sum(ok for _, ok in outcomes) / len(outcomes))
                for name, ok in outcomes:
                    per_object[name][0] += ok
                    per_object[name][1] += 1
            mean, std = mean_std(per_seed)
            wins = sum(s for s, _ in per_object.values())
            total = sum(t for _, t in per_object.values())
            cells[(m.label, n)] = {"method": m.label, "policy": m.policy, "checkpoint": str(m.checkpoint or ""),
                                   "n": n, "seeds": cfg.seed_values(n), "per_seed": per_seed, "mean": mean,
                                   "std": std, "successes": wins, "trials": total, "ci95": wilson(wins, total),
                                   "per_object": {k: {"successes": s, "trials": t, "rate": s / t}
                                                  for k, (s, t) in sorted(per_object.items())}}
            if rounds:
                cells[(m.label, n)]["clutter"] = clutter_cell(rounds) | {"per_object": clutter_per_object(column)}
            write_outcomes(cfg.out / "outcomes" / f"{m.label}-n{n}.json", episode_outcomes(m.label, cfg.out, column))
    results = _report(cfg, methods, cells)
    if cfg.final:
        from hybridgrasp.evaluate.ledger import record

        results["ledger"] = record(planned, cells, cfg.out, cfg.ledger, cfg.reproduces)
    return results


AFTER_COUNTS = ("after_failure", "after_failure_successes", "after_success", "after_success_successes", "retries",
                "retry_successes")


def clutter_cell(per_seed: list[dict]) -> dict:
    """GSR and DR over seeds (mean ± std, the per-seed values) with 95 % Wilson intervals on the pooled
    attempts and placed objects; attempts per cleared object."""
    attempts = sum(r["attempts"] for r in per_seed)
    successes = round(sum(r["gsr"] * r["attempts"] for r in per_seed))
    cleared, placed = sum(r["cleared"] for r in per_seed), sum(r["placed"] for r in per_seed)
    out = {"rounds": sum(r["rounds"] for r in per_seed), "attempts": attempts, "cleared": cleared, "placed": placed,
           "lost": sum(r["lost"] for r in per_seed), "outside": sum(r["outside"] for r in per_seed),
           "attempts_per_cleared": attempts / cleared if cleared else float("nan"),
           **{k: sum(r[k] for r in per_seed) for k in AFTER_COUNTS},
           "by_attempt": [[sum(r["by_attempt"][t][i] for r in per_seed) for i in (0, 1)] for t in range(BY_ATTEMPT)]}
    for key, (wins, total) in (("gsr", (successes, attempts)), ("dr", (cleared, placed))):
        mean, std = mean_std([r[key] for r in per_seed])
        out[key] = {"mean": mean, "std": std, "per_seed": [r[key] for r in per_seed], "ci95": wilson(wins, total)}
    return out


def log_outcomes(log: Path) -> list[tuple[str, bool]]:
    """(object, success) of every grasp in an evaluation log: the numbers the report is made of."""
    return [o for e in read_episodes(log, images=False) for o in e.outcomes()]


def _finished(log: Path, episodes: int, cfg: EvaluateConfig) -> bool:
    """Whether a log kept from an earlier run of this --out holds all its episodes; a log that acted under other
    settings (``PROTOCOL``) is refused rather than counted or resumed."""
    from hybridgrasp.collect.stage import PROTOCOL, differing_setting
    from hybridgrasp.logs.reader import LogScan, scan_log

    if not log.is_file():
        return False
    scan = LogScan(log)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a truncated log is collect --resume's to report
        count = sum(1 for _ in scan_log(log, images=False, scan=scan))
    if (differs := differing_setting(json.loads(scan.metadata.get("config", "{}")), cfg, PROTOCOL)) is not None:
        key, before = differs
        raise UserError(f"{log} was collected with {key}={before}, not {getattr(cfg, key)}: evaluate into another "
                        "--out")
    return scan.finished and count == episodes


PAPER_TABLE1 = {"Heuristic": {50: (36.40, 7.12), 100: (36.67, 8.49)}, "GGCNN": {50: (37.60, 5.90), 100: (39.40, 5.03)},
                "Vanilla-PG": {50: (38.80, 5.31), 100: (31.40, 2.94)}, "H-PG": {50: (40.40, 4.27), 100: (40.80, 4.53)}}


def _clutter_table(cfg: EvaluateConfig, methods: list[Method], cells: dict) -> str:
    """GSR and DR per method and round count: mean ± std over seeds and the pooled 95 % interval."""
    lines = [f"Clutter rounds ({cfg.sim.scene.layout}, {cfg.sim.scene.num_objects} objects, at most "
             f"{cfg.sim.scene.max_failures} consecutive failures); % over {cfg.seeds} seeds. A retry: the grasp "
             f"after a failed one, at the same place (tool centres {100 * RETRY_DISTANCE:.0f} cm apart at most) and "
             f"jaw line ({RETRY_ANGLE} rad).", "",
             "| method | rounds per seed | GSR | GSR 95 % CI | DR | DR 95 % CI | attempts per cleared object "
             "| retries of a failed grasp: of attempts after a failure (succeeded) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for m in methods:
        for n in cfg.trials:
            c = cells[(m.label, n)]["clutter"]
            cell = [f"{100 * c[k]['mean']:.1f} ± {100 * c[k]['std']:.1f} | "
                    f"{100 * c[k]['ci95'][0]:.1f}-{100 * c[k]['ci95'][1]:.1f}" for k in ("gsr", "dr")]
            lines.append(f"| {m.label} | {n} | {cell[0]} | {cell[1]} | {c['attempts_per_cleared']:.2f} | "
                         f"{c['retries']} of {c['after_failure']} ({c['retry_successes']}) |")
    places = " | ".join(_ordinal(t) for t in range(BY_ATTEMPT))
    lines += ["", "GSR by the attempt's place in its round (successes / attempts, pooled over seeds): the 1st "
              "attempts see the same starting scenes for every method, the later ones the scenes each method's "
              "own grasps left, in the rounds it had not yet ended.", "",
              f"| method | rounds per seed | {places} | after a failure | after a success |",
              "|" + " --- |" * (BY_ATTEMPT + 4)]
    for m in methods:
        for n in cfg.trials:
            c = cells[(m.label, n)]["clutter"]
            counts = [*c["by_attempt"], (c["after_failure_successes"], c["after_failure"]),
                      (c["after_success_successes"], c["after_success"])]
            lines.append(f"| {m.label} | {n} | " + " | ".join(_rate(w, t) for w, t in counts) + " |")
    return "\n".join(lines)


def _ordinal(t: int) -> str:
    """Attempt ``t`` (0-based) as a column name: 1st, 2nd, 3rd, ..., and the last column '5th and later'."""
    suffix = {1: "st", 2: "nd", 3: "rd"}.get(t + 1, "th")
    name = f"{t + 1}{suffix}"
    return f"{name} and later" if t == BY_ATTEMPT - 1 else name


def _rate(successes: int, attempts: int) -> str:
    return f"{100 * successes / attempts:.1f} ({successes} / {attempts})" if attempts else "-"


def _clutter_objects(cells: dict) -> str:
    """Per object (a row each, pooled over seeds), per method: DR (cleared of placed) and GSR of the grasps that
    touched it."""
    objects = sorted({o for c in cells.values() for o in c["clutter"]["per_object"]} - {"(none)"})
    labels = [f"{label} (n={n})" if len({k[1] for k in cells}) > 1 else label for label, n in cells]
    lines = ["DR: rounds it was cleared in / rounds it was placed in; GSR: successes / attempts whose jaws touched it; "
             "(none): attempts that touched nothing.", "",
             "| object | placed | " + " | ".join(f"{label} DR / GSR" for label in labels) + " |",
             "|" + " --- |" * (len(labels) + 2)]

    def pct(row: dict, key: str) -> str:
        return "-" if row.get(key) is None else f"{100 * row[key]:.0f}"

    for o in objects:
        rows = [c["clutter"]["per_object"].get(o, {}) for c in cells.values()]
        lines.append(f"| {o} | {rows[0].get('placed', 0)} | "
                     + " | ".join(f"{pct(r, 'dr')} / {pct(r, 'gsr')}" for r in rows) + " |")
    none = [c["clutter"]["per_object"].get("(none)", {}).get("attempts", 0) for c in cells.values()]
    lines.append("| (none): attempts | | " + " | ".join(str(k) for k in none) + " |")
    return "\n".join(lines)


def _single_objects(cells: dict) -> str:
    objects = sorted({o for c in cells.values() for o in c["per_object"]})
    lines = ["| method | n | " + " | ".join(objects) + " | all (95 % CI) |", "|" + " --- |" * (len(objects) + 3)]
    for (label, n), c in cells.items():
        rates = [f"{100 * c['per_object'][o]['rate']:.0f}" if o in c["per_object"] else "-" for o in objects]
        lo, hi = c["ci95"]
        lines.append(f"| {label} | {n} | " + " | ".join(rates)
                     + f" | {100 * c['successes'] / c['trials']:.1f} ({100 * lo:.1f}-{100 * hi:.1f}) |")
    return "\n".join(lines)


CLUTTER_COLUMNS = ("rounds", "attempts", "cleared", "placed", "lost", "outside", "attempts_per_cleared", *AFTER_COUNTS)


def _write_csv(cfg: EvaluateConfig, cells: dict, clutter: bool) -> None:
    with open(cfg.out / "table.csv", "w", newline="") as f:
        w = csv.writer(f)
        seeds = [f"seed_{s}" for s in range(cfg.seeds)]
        if clutter:
            w.writerow(["method", "policy", "rounds_per_seed", "gsr_mean", "gsr_std", "gsr_ci95_low", "gsr_ci95_high",
                        "dr_mean", "dr_std", "dr_ci95_low", "dr_ci95_high", *CLUTTER_COLUMNS,
                        *[f"gsr_{s}" for s in seeds], *[f"dr_{s}" for s in seeds]])
            for c in cells.values():
                k = c["clutter"]
                w.writerow([c["method"], c["policy"], c["n"], k["gsr"]["mean"], k["gsr"]["std"], *k["gsr"]["ci95"],
                            k["dr"]["mean"], k["dr"]["std"], *k["dr"]["ci95"], *[k[col] for col in CLUTTER_COLUMNS],
                            *k["gsr"]["per_seed"], *k["dr"]["per_seed"]])
            return
        w.writerow(["method", "policy", "n", "mean", "std", "successes", "trials", "ci95_low", "ci95_high", *seeds])
        for c in cells.values():
            w.writerow([c["method"], c["policy"], c["n"], c["mean"], c["std"], c["successes"], c["trials"],
                        *c["ci95"], *c["per_seed"]])


def _report(cfg: EvaluateConfig, methods: list[Method], cells: dict) -> dict:
    ns = list(cfg.trials)
    clutter = any("clutter" in c for c in cells.values())
    seeds = {n: cfg.seed_values(n) for n in ns}
    if clutter:
        s = cfg.sim.scene
        table = _clutter_table(cfg, methods, cells)
        head = (f"# Evaluation (clutter: bin clearing)\n\nObjects: {cfg.objects}. Each round places "
                f"{s.num_objects} objects ({s.layout}) and ends on an empty bin, after {s.max_failures} consecutive "
                f"failed grasps or after {s.max_steps} attempts. GSR: successful grasps / attempts; DR: objects "
                f"cleared / objects placed; lost: objects that left the bin; outside: objects that came to rest "
                f"outside the grasp area (left in play).\n\n{table}\n\n## Per object (pooled over seeds)\n\n"
                + _clutter_objects(cells))
        unit = "round"
    else:
        header = "| method | " + " | ".join(f"n={n}" for n in ns) + " |"
        lines = [header, "|" + " --- |" * (len(ns) + 1)]
        for m in methods:
            row = [f"{100 * cells[(m.label, n)]['mean']:.2f} ± {100 * cells[(m.label, n)]['std']:.2f}" for n in ns]
            lines.append(f"| {m.label} | " + " | ".join(row) + " |")
        table = "\n".join(lines)
        head = (f"# Evaluation (paper Table 1 protocol)\n\nObjects: {cfg.objects}. Success rate in %, mean ± std "
                f"over {cfg.seeds} seeds of n single-object grasps.\n\n{table}\n\n## Per object (pooled over "
                f"seeds)\n\n" + _single_objects(cells))
        unit = "episode"
    if cfg.avoid_retries:
        head += (f"\n\nAfter a failed grasp, a plan within {100 * AVOID_RADIUS:g} cm of it took its map's best grasp "
                 "outside that disc instead (`--avoid-retries`), for every method.")
    if cfg.sample:
        head += ("\n\nThe learned planners acted with their stochastic policy (`--sample`: the pixel drawn from "
                 "their probability map), not greedily.")
    text = (head + "\n\n## Seeds\n\n" + "\n".join(f"- n={n}: base seeds {v}" for n, v in seeds.items())
            + f"\n\n{unit.capitalize()} i of base seed b is the scene SeedSequence([b, i]); no base seed was used in "
              "training.\n")
    (cfg.out / "table.md").write_text(text)
    _write_csv(cfg, cells, clutter)
    results = {"objects": cfg.objects, "trials": ns, "seeds": seeds, "cells": list(cells.values()),
               "config": to_jsonable(cfg), "table_markdown": table}
    (cfg.out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    return results


def run(cfg: EvaluateConfig) -> tuple[dict, str]:
    results = evaluate(cfg)
    return results, results["table_markdown"] + f"\n(report in {cfg.out / 'table.md'})"


evaluate_methods = evaluate
"""``evaluate`` under the name ``hybridgrasp`` exports it by."""
