"""``hybridgrasp evaluate confidence``: does a learned planner know which of its grasps will fail?

Each learned planner ranks the pixels of an image by a score of its own (H-PG's pi(p|s), the actor-critic's
Q(s, p, x_p(s)), GGCNN's smoothed quality) and grasps at the best. Whether that score also tells, across
images, the grasps that will succeed from those that will fail is what its learning signal taught it: a
critic whose target hardly differs between a success and a failure ranks by noise. This command reads an
`evaluate` run's logs, computes the planner's score again at every grasp it made there (from the logged depth,
with the checkpoint the evaluation named), and reports the AUC, the chance that a random success scored above
a random failure (0.5: the score cannot tell them apart; Mann-Whitney U / (n_success n_failure)), with the
two-sided Mann-Whitney p, and a figure: the two score distributions and the ROC curve.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tyro.conf import Positional

from hybridgrasp.config import Validated, require_int
from hybridgrasp.errors import UserError


@dataclass(frozen=True)
class ConfidenceConfig(Validated):
    """A learned planner's own score at each grasp of an `evaluate` run, against the grasp's outcome: the AUC
    and a figure (the score distributions of successes and failures, the ROC curve)."""

    method: Positional[str]
    """An `evaluate --out` directory, DIR:LABEL where it holds several methods."""
    trials: int = 100
    """The table column (grasps per seed; for clutter, rounds per seed) to read."""
    out: Path | None = None
    """The figure (PNG); default DIR/confidence-LABEL.png."""
    json: bool = False
    """Print the results as one JSON object on stdout."""

    def validate(self) -> None:
        require_int("trials", self.trials, 1, 999)


def checkpoint_of(directory: Path, label: str):
    """The evaluated method ``label`` of an `evaluate --out` directory, as its evaluate_config.json names it."""
    from hybridgrasp.evaluate.stage import parse_method

    path = directory / "evaluate_config.json"
    if not path.is_file():
        raise UserError(f"{directory} has no evaluate_config.json: which checkpoint {label!r} was is not recorded")
    methods = {m.label: m for m in map(parse_method, json.loads(path.read_text()).get("policy") or ["heuristic"])}
    if label not in methods:
        raise UserError(f"{path} names no method {label!r} (it names {', '.join(sorted(methods))})")
    return methods[label]


def auc(successes: np.ndarray, failures: np.ndarray) -> tuple[float, float]:
    """P(a success's score > a failure's), ties counting one half, and the two-sided Mann-Whitney p."""
    from scipy.stats import mannwhitneyu

    if not len(successes) or not len(failures):
        raise UserError(f"{len(successes)} successes and {len(failures)} failures: an AUC needs both")
    test = mannwhitneyu(successes, failures, alternative="two-sided")
    return float(test.statistic) / (len(successes) * len(failures)), float(test.pvalue)


def scores_at_grasps(method, files: list[Path]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The planner's score at each grasp it chose in the logs (exploration grasps left out), each grasp's
    success, and its attempt number within its round."""
    from hybridgrasp.logs.format import DEPTH
    from hybridgrasp.logs.reader import read_episodes
    from hybridgrasp.policies.base import PlannerContext, make_planner
    from hybridgrasp.sim.config import sim_config_from_dict
    from hybridgrasp.sim.world import make_camera

    planner, score, success, step = None, [], [], []
    for episode in read_episodes(files, images=(DEPTH,)):
        if planner is None:
            sim = sim_config_from_dict(episode.env)
            planner = make_planner(method.policy, PlannerContext(make_camera(sim), sim.gripper, method.checkpoint))
            if not callable(getattr(planner, "score", None)):
                raise UserError(f"the {method.policy} planner has no score of its own grasps (a learned planner "
                                "has: hpg, vpg, hac, ggcnn)")
        for s in episode.steps:
            if s.source != "policy":
                continue
            score.append(float(planner.score(s.depth).reshape(-1)[s.grasp.index(s.depth.shape[1])]))
            success.append(bool(s.success))
            step.append(s.step)
    if planner is None:
        raise UserError(f"{', '.join(map(str, files))} hold no episode")
    return np.asarray(score), np.asarray(success), np.asarray(step)


def confidence(cfg: ConfidenceConfig) -> dict:
    from hybridgrasp.evaluate.paired import method_logs

    directory = Path(cfg.method.partition(":")[0])
    label, files = method_logs(cfg.method, cfg.trials)
    method = checkpoint_of(directory, label)
    score, success, step = scores_at_grasps(method, files)
    area, p = auc(score[success], score[~success])
    first = step == 0
    later = {}
    if len(set(success[first])) == 2 == len(set(success[~first])):  # each holds a success and a failure
        later = {"first_attempt_auc": auc(score[first & success], score[first & ~success])[0],
                 "later_attempts_auc": auc(score[~first & success], score[~first & ~success])[0]}
    out = cfg.out or directory / f"confidence-{label}.png"
    _figure(out, label, method.policy, score, success, area)
    return {"method": label, "policy": method.policy, "checkpoint": str(method.checkpoint), "attempts": len(score),
            "successes": int(success.sum()), "auc": area, "p": p, "median_success": float(np.median(score[success])),
            "median_failure": float(np.median(score[~success])), **later, "figure": str(out)}


def _figure(out: Path, label: str, policy: str, score: np.ndarray, success: np.ndarray, area: float) -> None:
    from hybridgrasp.viz.png import _matplotlib

    plt = _matplotlib()
    fig, (hist, roc) = plt.subplots(1, 2, figsize=(10, 4))
    bins = np.linspace(score.min(), score.max(), 41) if score.max() > score.min() else 10
    hist.hist(score[success], bins=bins, alpha=0.6, label=f"successes ({success.sum()})", color="tab:green")
    hist.hist(score[~success], bins=bins, alpha=0.6, label=f"failures ({(~success).sum()})", color="tab:red")
    hist.set_xlabel({"hac": "Q(s, p, x_p(s)) at the grasp", "ggcnn": "smoothed quality at the grasp"}.get(
        policy, "pi(p | s) at the grasp"))
    hist.set_ylabel("grasps")
    hist.legend()
    order = np.argsort(-score, kind="stable")
    tpr = np.r_[0.0, np.cumsum(success[order]) / max(1, success.sum())]
    fpr = np.r_[0.0, np.cumsum(~success[order]) / max(1, (~success).sum())]
    roc.plot(fpr, tpr, label=f"AUC {area:.3f}")
    roc.plot([0, 1], [0, 1], color="grey", linestyle="--", linewidth=1)
    roc.set_xlabel("failures scored above the threshold")
    roc.set_ylabel("successes scored above the threshold")
    roc.legend(loc="lower right")
    fig.suptitle(f"{label}: does its own score tell its successes from its failures?")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)


def _text(r: dict) -> str:
    split = (f"; first attempts {r['first_attempt_auc']:.3f}, later ones {r['later_attempts_auc']:.3f}"
             if "first_attempt_auc" in r else "")
    return (f"{r['method']} ({r['policy']}={r['checkpoint']}): {r['attempts']} grasps, {r['successes']} succeeded; "
            f"its score at the grasp, median {r['median_success']:.4g} at successes and {r['median_failure']:.4g} "
            f"at failures; AUC {r['auc']:.3f} (Mann-Whitney p = {r['p']:.2g}){split}\n  figure: {r['figure']}")


def run(cfg: ConfidenceConfig) -> tuple[dict, str]:
    result = confidence(cfg)
    return result, _text(result)


if __name__ == "__main__":
    import sys

    from hybridgrasp.cli import script

    sys.exit(script(ConfidenceConfig, run))
