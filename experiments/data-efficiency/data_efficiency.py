"""``hybridgrasp evaluate data-efficiency``: success against the number of logged attempts learnt from.

The same heuristic log, read to its first n episodes for each n (nested subsets), trains each method:
the actor-critic (`train hac`, every attempt), GGCNN (the successes among them) and H-PG's offline first
phase (our recipe's, no online phase); each is evaluated on the same scenes, and so is the heuristic, the planner
the logs come from, as the figure's reference line. One figure (success against n, a log axis, 95 % intervals),
one table, one JSON; rerunning skips what is finished.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

from tyro.conf import Positional, UseAppendAction

from hybridgrasp.collect.backends import BackendOptions, backend_fields
from hybridgrasp.config import ThreadOptions, Validated, require_choice, require_int, write_config
from hybridgrasp.sim.config import SimConfig

METHODS = ("hac", "ggcnn", "hpg")


@dataclass(frozen=True)
class DataEfficiencyConfig(Validated, BackendOptions, ThreadOptions):
    """Train each method on the first n episodes of the logs for each n, evaluate them on the same scenes, and
    plot success against n."""

    logs: Positional[tuple[str, ...]] = ()
    """Heuristic MCAP logs, read in order (e.g. one `collect --episodes 28000` log)."""
    sizes: Annotated[tuple[int, ...], UseAppendAction] = ()
    """Logged episodes to learn from, repeatable (default 1000, 3000, 10000, 28000)."""
    methods: Annotated[tuple[str, ...], UseAppendAction] = ()
    """hac, ggcnn and/or hpg (H-PG's offline first phase), repeatable (default all three)."""
    out: Path = Path("runs/data-efficiency")
    """Output directory: figure.png, table.md, results.json, and each size's datasets, runs and evaluation."""
    hac_iterations: int = 1000
    """Gradient steps of each actor-critic run."""
    hpg_iterations: int = 600
    """Offline iterations of each H-PG first phase (our recipe's 60 % of 1000)."""
    ggcnn_epochs: int = 10
    """Epochs of each GGCNN run."""
    trials: int = 100
    """Evaluation grasps per seed."""
    seeds: int = 5
    """Evaluation seeds."""
    seed_base: int = 60_000
    """Evaluation seed base (see `evaluate --seed-base`; default: development seeds, not Table 1's)."""
    objects: str = "builtin"
    """Object set of the evaluation (and the training runs' own evaluations)."""
    workers: int = 2
    """Worker processes for the evaluations."""
    seed: int = 0
    """Seed of the training runs."""
    progress: bool = True
    """Show progress bars on stderr."""
    json: bool = False
    """Print the results as one JSON object on stdout."""
    sim: SimConfig = field(default_factory=SimConfig)
    """Simulator parameters."""

    def __post_init__(self) -> None:
        if not self.sizes:
            object.__setattr__(self, "sizes", (1000, 3000, 10000, 28000))
        if not self.methods:
            object.__setattr__(self, "methods", METHODS)
        super().__post_init__()

    def validate(self) -> None:
        if not self.logs:
            raise ValueError("logs must name at least one MCAP file")
        for n in self.sizes:
            require_int("sizes", n, 1)
        for m in self.methods:
            require_choice("methods", m, METHODS)
        for name in ("hac_iterations", "hpg_iterations", "ggcnn_epochs", "trials", "seeds"):
            require_int(name, getattr(self, name), 1)
        require_int("workers", self.workers, 1, 64)
        self.validate_backend()
        self.validate_threads()


def _train(cfg: DataEfficiencyConfig, method: str, n: int, root: Path) -> Path:
    """The run directory of ``method`` trained on the first n episodes (trained here unless finished)."""
    from hybridgrasp.datasets.ggcnn import GGCNNDatasetConfig, build_ggcnn_dataset
    from hybridgrasp.datasets.pg import PGDatasetConfig, build_pg_dataset
    from hybridgrasp.evaluate.reproduce import run_stage

    run = root / method
    if method == "ggcnn":
        from hybridgrasp.train.ggcnn import TrainGGCNNConfig, train_ggcnn

        run_stage(root, "ggcnn-data", lambda: build_ggcnn_dataset(GGCNNDatasetConfig(
            logs=cfg.logs, out=root / "ggcnn-data", max_episodes=n, max_successes=10 ** 9, progress=cfg.progress)))
        run_stage(root, "ggcnn", lambda: train_ggcnn(TrainGGCNNConfig(
            data=root / "ggcnn-data", out=run, epochs=cfg.ggcnn_epochs, seed=cfg.seed, resume=run.exists(),
            progress=cfg.progress, threads=cfg.threads)))
        return run
    run_stage(root, "pg-data", lambda: build_pg_dataset(PGDatasetConfig(
        logs=cfg.logs, out=root / "pg-data", max_episodes=n, progress=cfg.progress)))
    common = dict(out=run, objects=cfg.objects, seed=cfg.seed, resume=run.exists(), progress=cfg.progress,
                  sim=cfg.sim, threads=cfg.threads, **backend_fields(cfg))
    if method == "hac":
        from hybridgrasp.train.hac import TrainHACConfig, train_hac

        iterations = cfg.hac_iterations
        run_stage(root, "hac", lambda: train_hac(TrainHACConfig(
            batches=(str(root / "pg-data"),), iterations=iterations, eval_every=iterations,
            checkpoint_every=max(1, iterations // 10), **common)))
    else:
        from hybridgrasp.train.hpg import train_pg
        from hybridgrasp.train.recipes import RECIPES, TrainHPGConfig

        iterations = cfg.hpg_iterations
        run_stage(root, "hpg", lambda: train_pg(RECIPES["ours"].applied(
            TrainHPGConfig, pretrain_batches=str(root / "pg-data"), iterations=iterations, switch_fraction=1.0,
            eval_every=iterations, checkpoint_every=max(1, iterations // 10), **common), "hpg"))
    return run


def data_efficiency(cfg: DataEfficiencyConfig) -> dict:
    from hybridgrasp.evaluate.reproduce import run_stage
    from hybridgrasp.evaluate.stage import EvaluateConfig, evaluate

    cfg.out.mkdir(parents=True, exist_ok=True)
    write_config(cfg, cfg.out / "data_efficiency_config.json")
    rows = []
    common = dict(trials=(cfg.trials,), seeds=cfg.seeds, seed_base=cfg.seed_base, objects=cfg.objects,
                  allow_seen_objects=True, workers=cfg.workers, progress=cfg.progress, sim=cfg.sim,
                  **backend_fields(cfg))
    for n in cfg.sizes:
        root = cfg.out / f"n{n}"
        root.mkdir(exist_ok=True)
        policies = tuple(f"{m}={_train(cfg, m, n, root)}" for m in cfg.methods)
        result = run_stage(root, "evaluate", lambda root=root, policies=policies: evaluate(EvaluateConfig(
            policy=policies, out=root / "evaluate", **common)))
        rows.extend({"episodes": n, **_cell(c)} for c in result["cells"])
    reference = run_stage(cfg.out, "reference", lambda: evaluate(EvaluateConfig(
        policy=("heuristic",), out=cfg.out / "reference", **common)))
    return _report(cfg, rows, _cell(reference["cells"][0]))


def _cell(cell: dict) -> dict:
    return {"method": cell["method"], "mean": cell["mean"], "std": cell["std"], "successes": cell["successes"],
            "trials": cell["trials"], "ci95": list(cell["ci95"])}


def _report(cfg: DataEfficiencyConfig, rows: list[dict], reference: dict) -> dict:
    from hybridgrasp.viz.png import _matplotlib

    plt = _matplotlib()
    budget = {"hac": f"actor-critic, {cfg.hac_iterations} steps", "ggcnn": f"GGCNN, {cfg.ggcnn_epochs} epochs",
              "hpg": f"H-PG first phase, {cfg.hpg_iterations} iterations"}
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for method in cfg.methods:
        mine = [r for r in rows if r["method"] == method]
        xs, ys = [r["episodes"] for r in mine], [100 * r["successes"] / r["trials"] for r in mine]
        lo = [max(0.0, y - 100 * r["ci95"][0]) for y, r in zip(ys, mine, strict=True)]
        hi = [max(0.0, 100 * r["ci95"][1] - y) for y, r in zip(ys, mine, strict=True)]
        ax.errorbar(xs, ys, yerr=[lo, hi], marker="o", capsize=3, label=budget[method])
    ax.axhline(100 * reference["successes"] / reference["trials"], color="grey", linestyle="--",
               label="heuristic (the logs' planner)")
    ax.axhspan(100 * reference["ci95"][0], 100 * reference["ci95"][1], color="grey", alpha=0.15, linewidth=0)
    ax.set_xscale("log")
    ax.set_xlabel("logged heuristic episodes learnt from")
    ax.set_ylabel(f"success % ({cfg.seeds} x {cfg.trials} grasps, 95 % CI)")
    ax.set_title(f"success against data ({cfg.objects})")
    ax.legend()
    fig.tight_layout()
    fig.savefig(cfg.out / "figure.png", dpi=110)
    plt.close(fig)
    lines = ["| episodes | " + " | ".join(cfg.methods) + " |", "|" + " --- |" * (len(cfg.methods) + 1)]
    for n in cfg.sizes:
        cells = {r["method"]: r for r in rows if r["episodes"] == n}
        lines.append(f"| {n} | " + " | ".join(f"{100 * cells[m]['mean']:.1f} ± {100 * cells[m]['std']:.1f}"
                                             for m in cfg.methods) + " |")
    table = "\n".join(lines)
    heuristic = (f"The heuristic, whose logs they learn from: {100 * reference['mean']:.1f} ± "
                 f"{100 * reference['std']:.1f}.")
    (cfg.out / "table.md").write_text(f"# Success against data\n\nObjects: {cfg.objects}; success %, mean ± std over "
                                      f"{cfg.seeds} seeds of {cfg.trials} grasps.\n\n{table}\n\n{heuristic}\n\n"
                                      "![](figure.png)\n")
    results = {"rows": rows, "reference": reference, "table_markdown": f"{table}\n\n{heuristic}",
               "figure": str(cfg.out / "figure.png")}
    (cfg.out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    return results


def run(cfg: DataEfficiencyConfig) -> tuple[dict, str]:
    results = data_efficiency(cfg)
    return results, results["table_markdown"] + f"\n(figure in {results['figure']})"


if __name__ == "__main__":
    import sys

    from hybridgrasp.cli import script

    sys.exit(script(DataEfficiencyConfig, run))
