"""Learning curves like the paper's Figure 3: average evaluation reward per iteration, runs side by side."""

from __future__ import annotations

import csv
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

from tyro.conf import Positional, UseAppendAction

from hybridgrasp.config import Validated
from hybridgrasp.errors import UserError


@dataclass(frozen=True)
class CurvesConfig(Validated):
    """Plot the evaluation curves of one or more `train hpg|vpg` runs on one figure."""

    runs: Positional[tuple[Path, ...]]
    """Run directories (``train equi`` runs: one method's training seeds, drawn as a band)."""
    out: Path = Path("runs/figure3.png")
    """PNG to write."""
    baseline: Annotated[tuple[str, ...], UseAppendAction] = ()
    """``train equi`` runs: METHOD=EVAL_DIR, repeatable: that method's GSR in an `evaluate` of the same rounds
    (its results.json, the mean over its seeds), as a horizontal line; where EVAL_DIR holds METHOD-s0,
    METHOD-s1, ... (a method's training runs), their mean."""
    json: bool = False
    """Print the figures as one JSON object on stdout."""

    def validate(self) -> None:
        if not self.runs:
            raise ValueError("runs must name at least one run directory")


def _rows(run: Path) -> tuple[str, list[dict], tuple[int, str] | None, int]:
    from hybridgrasp.policies.checkpoint import read_config
    from hybridgrasp.train.run import TRAIN_CONFIG, read_metrics

    if not (run / "metrics.jsonl").is_file():
        raise UserError(f"{run} is not a training run (no metrics.jsonl)")
    state = json.loads((run / TRAIN_CONFIG).read_text())
    algo = read_config(run).get("algo", run.name)
    rows, start, switch = read_metrics(run, key="iteration"), first_collected(state), switch_of(state)
    if switch is not None:  # H-PG: the switch; with --pretrain-batches the first phase was offline
        mark = "switch" + (", offline before" if state.get("pretrain_batches") else "")
        return algo, rows, (switch, mark), start
    return algo, rows, None, start


def switch_of(state: dict) -> int | None:
    """The switch iteration of an H-PG run's recorded config (``train.hpg.switch_iteration`` of the config it was
    written from); None for a run without one (Vanilla-PG)."""
    return round(state["switch_fraction"] * state["iterations"]) if "switch_fraction" in state else None


SMOOTHING = 10
"""Iterations per point of the training attempts' curve (a clutter iteration of 8 rounds holds about 40)."""


def first_collected(state: dict) -> int:
    """The first iteration whose grasps a run collected with its own policy (sampled, with epsilon's heuristic
    grasps) rather than read from logs or inherited: the branch point (the source's switch) of a branched run,
    the switch of an H-PG run whose first phase was offline, else 0."""
    from hybridgrasp.train.run import TRAIN_CONFIG

    source = Path(state["branch_from"]) / TRAIN_CONFIG if state.get("branch_from") else None
    if source is not None and source.is_file():
        return switch_of(json.loads(source.read_text())) or 0
    return (switch_of(state) or 0) if state.get("pretrain_batches") else 0


def attempts_curve(rows: list[dict]) -> tuple[list[int], list[float]]:
    """The collected iterations' success, averaged over consecutive blocks of SMOOTHING iterations (at each
    block's last iteration, 1-based)."""
    blocks = [rows[i:i + SMOOTHING] for i in range(0, len(rows) - SMOOTHING + 1, SMOOTHING)]
    return ([b[-1]["iteration"] + 1 for b in blocks],
            [sum(r["train_success"] for r in b) / len(b) for b in blocks])


def interval(row: dict) -> tuple[float, float]:
    """The 95 % Wilson interval of an evaluation's success rate, over its ``eval_attempts`` grasps: the band
    that says how far apart two points of a curve must be before they differ (a clutter evaluation of 16
    rounds, about 80 grasps, spans some 20 points)."""
    from scipy.stats import binomtest

    n = int(row["eval_attempts"])
    ci = binomtest(round(row["eval_success"] * n), n).proportion_ci(confidence_level=0.95, method="wilson")
    return float(ci.low), float(ci.high)


def plot_runs(runs: list[Path], path: Path) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    summary = {}
    loaded = [_rows(Path(run)) for run in runs]  # each run's metrics read once
    algos = [algo for algo, *_ in loaded]
    clutter = any(r.get("eval_dr") is not None for _, rows, *_ in loaded for r in rows)
    for run, (algo, rows, switch, start) in zip(runs, loaded, strict=True):
        evals = [r for r in rows if r.get("eval_success") is not None]
        label = {"hpg": "H-PG", "vpg": "Vanilla-PG"}.get(algo, algo)
        if algos.count(algo) > 1:  # two runs of one method: tell them apart by their directories
            label = f"{label} ({Path(run).name})"
        line, = ax.plot([r["iteration"] + 1 for r in evals], [r["eval_success"] for r in evals], marker=".",
                        label=f"{label} GSR" if clutter else label)
        band = [r for r in evals if r.get("eval_attempts")]  # runs before it was recorded have no band
        if band:
            ax.fill_between([r["iteration"] + 1 for r in band], *zip(*(interval(r) for r in band), strict=True),
                            color=line.get_color(), alpha=0.15, linewidth=0)
        if clutter:  # a clutter run: its declutter rate beside its grasp success rate
            dr = [r for r in evals if r.get("eval_dr") is not None]
            ax.plot([r["iteration"] + 1 for r in dr], [r["eval_dr"] for r in dr], marker=".", linestyle=":",
                    color=line.get_color(), label=f"{label} DR")
        x, y = attempts_curve([r for r in rows if r["iteration"] >= start and r.get("train_success") is not None])
        if x:
            ax.plot(x, y, linewidth=1, alpha=0.6, color=line.get_color(),
                    label=f"{label}: training {'rounds, GSR' if clutter else 'grasps'}, {SMOOTHING}-iteration means")
        summary[str(run)] = {"algo": algo, "evaluations": len(evals),
                             "final": evals[-1]["eval_success"] if evals else None,
                             "switch": switch[0] if switch and algo == "hpg" else None,
                             "training_success": dict(zip(x, y, strict=True))}
    switches = [switch for _, _, switch, _ in loaded]
    for k, switch in enumerate(dict.fromkeys(s for s in switches if s is not None)):  # one mark per switch point
        (at, mark), shared = switch, [Path(r).name for r, s in zip(runs, switches, strict=True) if s == switch]
        ax.axvline(at, linestyle="--", color="grey", alpha=0.7)
        ax.text(at, 0.02 + 0.05 * k, f" {mark} ({', '.join(shared)})" if len(shared) < len(runs) else f" {mark}",
                color="grey", fontsize=8)
    ax.set(xlabel="iteration", ylabel="evaluation GSR and DR (clutter rounds)" if clutter else
           "average evaluation reward", ylim=(0, 1),
           title="Success while training: greedy evaluations (band: 95 % Wilson interval)\n"
                 "and the run's own training attempts (thin: sampled, epsilon-heuristic)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, fontsize=8)  # below: clear of the marks
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return summary


def _baseline(text: str) -> tuple[str, float]:
    """METHOD=EVAL_DIR: the method's clutter GSR in that evaluation, or, where it holds METHOD-s0, METHOD-s1, ...
    (a method's training runs, as the headline tables name them), the mean over those runs."""
    label, _, folder = text.partition("=")
    path = Path(folder) / "results.json"
    if not label or not path.is_file():
        raise UserError(f"baseline {text!r} is not METHOD=EVAL_DIR with an evaluation's results.json in EVAL_DIR")
    cells = {c["method"]: c for c in json.loads(path.read_text())["cells"]}
    pattern = re.compile(rf"{re.escape(label)}-s\d+")
    runs = [cells[label]] if label in cells else [c for m, c in cells.items() if pattern.fullmatch(m)]
    if not runs:
        raise UserError(f"baseline {text!r}: {path} holds no {label!r} (it holds {', '.join(cells)})")
    if any("clutter" not in c for c in runs):
        raise UserError(f"baseline {text!r}: {path} is not a clutter evaluation")
    gsr = sum(float(c["clutter"]["gsr"]["mean"]) for c in runs) / len(runs)
    if label in cells:
        return label, gsr
    return (f"{label}, mean of {len(runs)} runs" if len(runs) > 1 else f"{label}, 1 run"), gsr


def plot_learning_curve(runs: list[Path], baselines: list[tuple[str, float]], path: Path) -> dict:
    """GSR of the greedy policy against the own grasps learnt from: the runs' mean with a band from their lowest to
    their highest, each run thin, and the baselines as horizontal lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from hybridgrasp.train.run import read_metrics

    curves = {}
    for run in runs:
        rows = [r for r in read_metrics(run, key="grasps") if "eval_gsr" in r]
        if not rows:
            raise UserError(f"{run} has no evaluations (train equi --eval-rounds N)")
        curves[str(run)] = {r["grasps"]: r["eval_gsr"] for r in rows}
    shared = sorted(set.intersection(*(set(c) for c in curves.values())))
    table = np.array([[c[g] for g in shared] for c in curves.values()]) * 100
    fig, ax = plt.subplots(figsize=(7, 4))
    for c in curves.values():
        ax.plot(list(c), [100 * v for v in c.values()], color="C0", alpha=0.3, linewidth=0.8)
    ax.plot(shared, table.mean(0), "o-", color="C0", label=f"equivariant learner, mean of {len(runs)} runs")
    ax.fill_between(shared, table.min(0), table.max(0), color="C0", alpha=0.2, linewidth=0)
    for k, (label, gsr) in enumerate(baselines):
        ax.axhline(100 * gsr, color=f"C{k + 1}", linestyle="--", label=f"{label} ({100 * gsr:.1f})")
    ax.set(xlabel="own grasps learnt from", ylabel="greedy GSR on held-out objects (%)", ylim=(0, 102),
           title="Learning from its own grasps in piles of 5 (development seeds)")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return {"grasps": shared, "mean": table.mean(0).tolist(), "low": table.min(0).tolist(),
            "high": table.max(0).tolist(), "baselines": dict(baselines)}


def _is_equi(run: Path) -> bool:
    from hybridgrasp.train.run import STATE

    state = Path(run) / STATE
    return state.is_file() and json.loads(state.read_text()).get("algo") == "equi"


def run(cfg: CurvesConfig) -> tuple[dict, str]:
    if all(_is_equi(r) for r in cfg.runs):
        summary = plot_learning_curve(list(cfg.runs), [_baseline(b) for b in cfg.baseline], cfg.out)
        return {"out": str(cfg.out), **summary}, f"wrote {cfg.out}"
    if cfg.baseline:
        raise UserError("--baseline draws lines beside train equi runs only")
    summary = plot_runs(list(cfg.runs), cfg.out)
    return {"out": str(cfg.out), "runs": summary}, f"wrote {cfg.out}"


EVAL_COLUMNS = ("iteration", "eval_success", "eval_attempts", "eval_dr", "train_success", "epsilon", "sigma", "phase",
                "loss")


def write_eval_curve(run: Path, rows: list[dict]) -> None:
    """``eval.csv`` (the rows that carry an evaluation) and ``curve.png`` (Figure 3) of one run."""
    with open(run / "eval.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(EVAL_COLUMNS)
        for r in rows:
            if r.get("eval_success") is not None:
                w.writerow([r.get(k) for k in EVAL_COLUMNS])
    plot_runs([run], run / "curve.png")
