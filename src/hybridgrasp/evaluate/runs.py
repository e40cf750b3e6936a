"""``hybridgrasp evaluate runs``: one method's training runs, each evaluated on the same scenes, as one result.

A learned method's number depends on its training seed as much as on the evaluation's: a published
comparison reports the mean ± std over at least three training runs beside each run's own figures (the
spread between runs is part of the result). The runs may come from several ``evaluate --out`` directories;
they must have been evaluated on the same seeds, so that only the training differs.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tyro.conf import Positional

from hybridgrasp.config import Validated, require_int
from hybridgrasp.errors import UserError
from hybridgrasp.evaluate.paired import one_method


@dataclass(frozen=True)
class RunsConfig(Validated):
    """Several training runs of one method (each evaluated on the same seeds): mean ± std over the runs."""

    runs: Positional[tuple[str, ...]]
    """The runs' evaluations: each an `evaluate --out` directory, DIR:LABEL where it holds several methods."""
    trials: int = 100
    """The table column (grasps per seed; for clutter, rounds per seed) to read."""
    name: str = "runs"
    """What the summary row is called (the method's name)."""
    json: bool = False
    """Print the results as one JSON object on stdout."""

    def validate(self) -> None:
        require_int("trials", self.trials, 1, 999)
        if len(self.runs) < 2:
            raise ValueError("give at least two runs' evaluations (DIR or DIR:LABEL each)")


def read_cell(spec: str, trials: int) -> dict:
    """One method's cell at ``trials`` from an `evaluate --out` directory's results.json."""
    directory, _, label = spec.partition(":")
    path = Path(directory) / "results.json"
    try:
        cells = json.loads(path.read_text())["cells"]
    except FileNotFoundError:
        raise UserError(f"{directory} is not an `evaluate --out` directory (no results.json inside)") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise UserError(f"cannot read {path}: {str(exc).splitlines()[0]}") from None
    cells = [c for c in cells if c.get("n") == trials and (not label or c.get("method") == label)]
    one_method(spec, trials, {c.get("method") for c in cells}, "results")
    return {"spec": spec, **cells[0]}


def metrics_of(cell: dict) -> dict[str, float]:
    """A cell's figures, each the mean over its seeds: success on single objects, GSR and DR in clutter."""
    if "clutter" in cell:
        return {"gsr": cell["clutter"]["gsr"]["mean"], "dr": cell["clutter"]["dr"]["mean"]}
    return {"success": cell["mean"]}


def summarise(cells: list[dict]) -> dict:
    """Each run's figures and, per figure, the mean ± sample std over the runs (of their means over seeds)."""
    seeds = {tuple(c["seeds"]) for c in cells}
    if len(seeds) > 1:
        raise UserError("the runs were evaluated on different seeds: evaluate them all with the same --seeds "
                        "and --seed-base, so that only their training differs")
    kinds = {"clutter" in c for c in cells}
    if len(kinds) > 1:
        raise UserError("some evaluations are of clutter rounds and others of single-object grasps")
    runs = [{"spec": c["spec"], "method": c["method"], "checkpoint": c.get("checkpoint", ""), **metrics_of(c)}
            for c in cells]
    keys = list(metrics_of(cells[0]))
    over = {}
    for key in keys:  # the sample std (ddof 1): a handful of runs estimates the spread of training runs
        values = np.array([r[key] for r in runs])
        over[key] = {"mean": float(values.mean()), "std": float(values.std(ddof=1)), "min": float(values.min()),
                     "max": float(values.max())}
    return {"runs": runs, "over_runs": over, "seeds": list(next(iter(seeds))), "trials": cells[0]["n"]}


NAMES = {"success": "success %", "gsr": "GSR %", "dr": "DR %"}


def markdown(result: dict, name: str) -> str:
    """The summary row (mean ± std over runs) above one row per run, in Markdown."""
    keys = list(result["over_runs"])
    lines = ["| run | " + " | ".join(NAMES[k] for k in keys) + " |", "| --- |" + " --- |" * len(keys)]
    over = result["over_runs"]
    lines.append(f"| **{name}, {len(result['runs'])} training runs: mean ± std over runs** | "
                 + " | ".join(f"**{100 * over[k]['mean']:.1f} ± {100 * over[k]['std']:.1f}**" for k in keys) + " |")
    for r in result["runs"]:
        lines.append(f"| {r['method']} (`{r['checkpoint'] or r['spec']}`) | "
                     + " | ".join(f"{100 * r[k]:.1f}" for k in keys) + " |")
    return "\n".join(lines)


def run(cfg: RunsConfig) -> tuple[dict, str]:
    result = summarise([read_cell(spec, cfg.trials) for spec in cfg.runs])
    seeds = result["seeds"]
    text = (f"{cfg.name}: {len(result['runs'])} training runs, each evaluated on the same {len(seeds)} seeds x "
            f"{result['trials']} (base seeds {seeds[0]}-{seeds[-1]}); each run's figure is its mean over the "
            f"seeds\n\n{markdown(result, cfg.name)}")
    return result, text
